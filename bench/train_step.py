"""Training-step time of the demo network, float32 against a bfloat16-autocast backbone.

Two trainers with the same initial weights take turns on the same pre-loaded batches (the
step plan of `configs/demo.yaml`: batch 8, 1..8 views per sample), so both see the same load;
the table gives the median and mean milliseconds of `Trainer.train_step` (forward, losses,
backward, optimiser) after a warm-up. Data loading is not timed.

    nice .venv/bin/python bench/train_step.py --data data/synth/easy_val --threads 2 \
        --out bench/results/train_step.md
"""

import argparse
import dataclasses
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.data.collate import MultiViewBatch, collate_multiview  # noqa: E402
from model.training import support  # noqa: E402
from model.training.experiment import load_experiment  # noqa: E402
from model.training.sampling import PlannedViews  # noqa: E402
from model.training.trainer import Trainer  # noqa: E402

PRECISIONS = ("float32", "bfloat16")


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return platform.processor() or "unknown CPU"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown CPU"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "demo.yaml")
    parser.add_argument("--data", default="data/synth/easy_val", help="a `uhmr synth` directory")
    parser.add_argument("--steps", type=int, default=40, help="timed steps per precision")
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    base = load_experiment(args.config)
    data = support.open_dataset(args.data, base.model.image_size)
    with tempfile.TemporaryDirectory() as tmp:
        trainers = {}
        for precision in PRECISIONS:
            train = dataclasses.replace(base.train, backbone_precision=precision, val_data="")
            config = dataclasses.replace(base, train=train)
            trainers[precision] = Trainer(config, Path(tmp) / precision, data, progress=False)
        planner = trainers["float32"].planner
        planned = PlannedViews(data)
        batches: list[MultiViewBatch] = [
            collate_multiview([planned[p] for p in planner.plan(step)])
            for step in range(args.warmup + args.steps)]
        times: dict[str, list[float]] = {p: [] for p in PRECISIONS}
        for i, batch in enumerate(batches):
            for precision, trainer in trainers.items():
                tick = time.perf_counter()
                trainer.train_step(batch)
                if i >= args.warmup:
                    times[precision].append(1000 * (time.perf_counter() - tick))

    images = sum(int(b.view_mask.sum()) for b in batches[args.warmup:]) / args.steps
    base_ms = statistics.median(times["float32"])
    lines = [
        f"Machine: {cpu_name()}, {args.threads} torch threads, torch {torch.__version__}; "
        f"{args.config.name}, {args.steps} steps of {base.train.batch_size} samples "
        f"({images:.1f} views per step on average), alternating precisions.",
        "",
        "| backbone precision | median ms / step | mean ms / step | vs float32 |",
        "|---|---:|---:|---:|",
    ]
    for precision in PRECISIONS:
        median = statistics.median(times[precision])
        lines.append(f"| {precision} | {median:.1f} | {statistics.mean(times[precision]):.1f} "
                     f"| {median / base_ms:.2f}x |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.write_text(f"# Training step, float32 vs bfloat16 backbone\n\n{text}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
