"""Pilot: fine-tune the demo network on close-ups mixed with whole views (not shipped).

Starts from `model/assets/uhmr_demo.safetensors` with `configs/demo.yaml`'s network and losses,
and trains on the datasets named by ``--data`` (comma-separated `uhmr synth` directories) with a
small learning rate; ``--resume`` continues from OUT/state.pt (the trainer's exact resume).
Writes OUT/final.safetensors at the last step. Its result and why it was not shipped:
bench/results/truncation.md.

    uhmr synth --config configs/synth_demo.json --rig <rig: num_views [8, 8],
        visible_height [0.4, 1.0]> --out data/ft_cut --num-samples 400 --seed 401 --workers 2
    uhmr synth --config configs/synth_demo.json --views 8 8 --out data/ft_whole \\
        --num-samples 400 --seed 402 --workers 2
    nice .venv/bin/python bench/finetune_closeups.py --out runs/ft_pilot --steps 1500
"""

import argparse
import logging
import sys
import time
import types
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.training import builders  # noqa: E402
from model.training.experiment import load_experiment  # noqa: E402
from model.training.trainer import Trainer  # noqa: E402


def train_with_frozen_bn(module: nn.Module, mode: bool = True) -> nn.Module:
    """`nn.Module.train` that leaves every BatchNorm layer in eval mode."""
    nn.Module.train(module, mode)
    for m in module.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.eval()
    return module


def blend(out: Path, alpha: float) -> Path:
    """Interpolate the demo network and the fine-tuned one in weight space (float32)."""
    demo_path = ROOT / "model" / "assets" / "uhmr_demo.safetensors"
    with safe_open(str(out / "final.safetensors"), "pt") as tuned:
        metadata = dict(tuned.metadata())
        weights = {k: tuned.get_tensor(k) for k in tuned.keys()}  # noqa: SIM118
    with safe_open(str(demo_path), "pt") as demo:
        for k, w in weights.items():
            base = demo.get_tensor(k).to(w.dtype)
            weights[k] = torch.lerp(base, w, alpha) if w.is_floating_point() else w
    metadata["blend"] = f"(1 - {alpha}) x the demo network + {alpha} x this fine-tune"
    path = out / f"blend_{alpha:g}.safetensors"
    save_file(weights, str(path), metadata=metadata)
    logging.info("wrote %s", path)
    return path


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--data", default="data/ft_cut,data/ft_whole")
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--lr", type=float, default=2e-4)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--freeze-bn", action="store_true",
                        help="keep the BatchNorm layers' running statistics (eval mode): the "
                             "close-ups' grey padding does not shift them for whole bodies")
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--blend", type=float, default=None,
                        help="no training: write OUT/blend_<a>.safetensors, the weights "
                             "(1 - a) x the demo network's + a x OUT/final.safetensors'")
    args = parser.parse_args()
    if args.blend is not None:
        blend(args.out, args.blend)
        return
    torch.set_num_threads(args.threads)
    config = load_experiment(ROOT / "configs" / "demo.yaml", [
        f"train.train_data={args.data}", "train.val_data=", f"train.lr={args.lr}",
        f"train.warmup_steps={args.warmup}", f"train.max_steps={args.steps}",
        "train.checkpoint_every=100", "train.log_every=50"])
    model, _ = builders.load_model(ROOT / "model" / "assets" / "uhmr_demo.safetensors")
    train_set = builders.open_dataset(config.train.train_data, config.model.image_size)
    if args.freeze_bn:
        model.train = types.MethodType(train_with_frozen_bn, model)  # type: ignore[method-assign]
    trainer = Trainer(config, args.out, train_set, None, model=model, resume=args.resume,
                      progress=False)
    started = time.perf_counter()
    trainer.fit()
    logging.info("wall %.0f s, train clock %.0f s", time.perf_counter() - started,
                 trainer.train_time_s)


if __name__ == "__main__":
    main()
