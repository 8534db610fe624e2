"""Training-step time of the demo network: activation layout and backbone precision.

Variants: float32 as `UHMR` runs (NCHW, PyTorch's default layout), float32 with the
backbone's input converted to NHWC (channels_last) by a forward pre-hook, and bfloat16
autocast of the backbone (`train.backbone_precision`). Trainers with
the same initial weights take turns on the same pre-loaded batches (the step plan of
`configs/demo.yaml`: batch 8, 1..8 views per sample), so all see the same load; the table
gives the median and mean milliseconds of `Trainer.train_step` (forward, losses, backward,
optimiser) after a warm-up. Data loading is not timed.

    nice .venv/bin/python bench/train_step.py --data data/synth/easy_val --threads 2 \
        --out bench/results/train_step.md
"""

import argparse
import dataclasses
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import cpu_name  # noqa: E402
from model.data.collate import MultiViewBatch, collate_multiview  # noqa: E402
from model.training import builders  # noqa: E402
from model.training.experiment import load_experiment  # noqa: E402
from model.training.sampling import PlannedViews  # noqa: E402
from model.training.trainer import Trainer  # noqa: E402

VARIANTS = {  # name: (train.backbone_precision, NHWC backbone input)
    "float32 (default)": ("float32", False),
    "float32, NHWC input": ("float32", True),
    "bfloat16 autocast": ("bfloat16", False),
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "demo.yaml")
    parser.add_argument("--data", default="data/synth/easy_val", help="a `uhmr synth` directory")
    parser.add_argument("--steps", type=int, default=30, help="timed steps per variant")
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    base = load_experiment(args.config)
    data = builders.open_dataset(args.data, base.model.image_size)
    with tempfile.TemporaryDirectory() as tmp:
        trainers = {}
        for i, (name, (precision, nhwc)) in enumerate(VARIANTS.items()):
            train = dataclasses.replace(base.train, backbone_precision=precision, val_data="")
            config = dataclasses.replace(base, train=train)
            trainer = Trainer(config, Path(tmp) / str(i), data, progress=False)
            if nhwc:
                trainer.model.backbone.register_forward_pre_hook(
                    lambda _module, args: (args[0].contiguous(memory_format=torch.channels_last),))
            trainers[name] = trainer
        planner = next(iter(trainers.values())).planner
        planned = PlannedViews(data)
        batches: list[MultiViewBatch] = [
            collate_multiview([planned[p] for p in planner.plan(step)])
            for step in range(args.warmup + args.steps)]
        times: dict[str, list[float]] = {name: [] for name in VARIANTS}
        for i, batch in enumerate(batches):
            for name, trainer in trainers.items():
                tick = time.perf_counter()
                trainer.train_step(batch)
                if i >= args.warmup:
                    times[name].append(1000 * (time.perf_counter() - tick))

    images = sum(int(b.view_mask.sum()) for b in batches[args.warmup:]) / args.steps
    base_ms = statistics.median(next(iter(times.values())))
    lines = [
        f"Machine: {cpu_name()} (PyTorch CPU capability "
        f"{torch.backends.cpu.get_cpu_capability()}), {args.threads} torch threads, "
        f"torch {torch.__version__}; "
        f"{args.config.name}, {args.steps} steps of {base.train.batch_size} samples "
        f"({images:.1f} views per step on average), variants taking turns.",
        "",
        "| variant | median ms / step | mean ms / step | vs first row |",
        "|---|---:|---:|---:|",
    ]
    for name, values in times.items():
        median = statistics.median(values)
        lines.append(f"| {name} | {median:.1f} | {statistics.mean(values):.1f} "
                     f"| {median / base_ms:.2f}x |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.write_text(f"# Training step: layout and backbone precision\n\n{text}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
