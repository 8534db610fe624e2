"""Parameters, MACs and CPU latency of the networks, like the paper's appendix table.

For each configuration (the demo preset, the official ResNet-50 and ViT-H U-HMR networks) it
reports the parameters of backbone and head, the backbone's MACs per view, the head's MACs for
1..8 views, and CPU latency of backbone and head at batch 1 and 8 for 1..8 views. A last table
compares the Table 1 heads (a)-(d) on ViT-H-sized features at 4 views.

- MACs come from `torch.utils.flop_counter` (FLOPs / 2) on one forward pass, position-embedding
  cache cold. The embedding is computed once per view count in a batch, so batch 8 costs less
  than 8 x batch 1 in the head (the official code computes it for every sample).
- Head latency is measured on random features with the eval-mode embedding cache warm (what a
  server sees after its first request of each view count); median of `--repeats` runs.
- Backbone latency is measured directly up to `--max-images` images per forward; larger image
  counts are extrapolated linearly from the per-image time of the largest measured batch and
  marked with `*` (ViT-H: one image, ~120 GMAC, is several seconds on one core).

    nice .venv/bin/python bench/model_cost.py --out bench/results/model_cost.md
"""

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import cpu_name  # noqa: E402
from model.config import (  # noqa: E402
    UHMRConfig,
    demo_config,
    official_resnet50_config,
    official_vit_huge_config,
)
from model.networks.backbones import vit_crop_columns  # noqa: E402
from model.networks.uhmr import UHMR  # noqa: E402

CONFIGS: dict[str, Callable[[], UHMRConfig]] = {
    "demo": demo_config,
    "resnet50": official_resnet50_config,
    "vit_huge": official_vit_huge_config,
}
VIEWS = range(1, 9)
BATCHES = (1, 8)


@dataclass
class Cost:
    name: str
    backbone_params: int
    head_params: int
    backbone_macs: float  # per view
    head_macs: dict[tuple[int, int], float]  # (B, V) -> MACs, cache cold
    backbone_ms: dict[int, tuple[float, bool]]  # images -> (ms, extrapolated)
    head_ms: dict[tuple[int, int], float]


def _machine() -> str:
    return f"{cpu_name()}, {torch.get_num_threads()} torch thread(s), torch {torch.__version__}"


def random_model(config: UHMRConfig, device: torch.device | str = "cpu") -> UHMR:
    """A model with random weights (normal, std 0.02; BatchNorm statistics as initialised),
    without slow initialisers (ViT-H has 630M parameters), in eval mode on `device`."""
    with torch.device("meta"):
        model = UHMR(config)
    model = model.to_empty(device=device)
    with torch.no_grad():
        for name, value in model.state_dict().items():
            if not value.is_floating_point():
                value.zero_()
            elif name.endswith("running_var"):
                value.fill_(1.0)
            elif name.endswith("running_mean"):
                value.zero_()
            else:
                value.normal_(0.0, 0.02)
    return model.eval()


def _macs(fn: Callable[[], object]) -> float:
    counter = FlopCounterMode(display=False)
    with counter, torch.no_grad():
        fn()
    return counter.get_total_flops() / 2.0


def _median_ms(fn: Callable[[], object], repeats: int) -> float:
    times = []
    with torch.no_grad():
        fn()  # warm-up (allocator, embedding cache)
        for _ in range(repeats):
            start = time.perf_counter()
            fn()
            times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def measure(name: str, config: UHMRConfig, repeats: int, max_images: int) -> Cost:
    model = random_model(config)
    s = config.image_size
    start, stop = vit_crop_columns(s) if config.backbone.kind == "vit" else (0, s)
    with torch.device("meta"):
        meta_backbone = UHMR(config).backbone.eval()
    backbone_macs = _macs(lambda: meta_backbone(torch.empty(1, 3, s, stop - start,
                                                             device="meta")))
    h, w = model.backbone.feature_size(s, stop - start)
    c = model.backbone.out_channels

    def head_call(b: int, v: int) -> Callable[[], object]:
        feats = torch.randn(b, v, c, h, w)
        mask = torch.ones(b, v, dtype=torch.bool)
        return lambda: model.decode(feats, mask)

    head_macs: dict[tuple[int, int], float] = {}
    head_ms: dict[tuple[int, int], float] = {}
    position = getattr(model.head, "position", None)
    for b in BATCHES:
        for v in VIEWS:
            if position is not None:
                position._cache.clear()
            head_macs[b, v] = _macs(head_call(b, v))
            head_ms[b, v] = _median_ms(head_call(b, v), repeats)
    backbone_ms: dict[int, tuple[float, bool]] = {}
    needed = sorted({b * v for b in BATCHES for v in VIEWS})
    measured = [n for n in needed if n <= max_images] or [1]
    for n in measured:
        x = torch.randn(n, 3, s, stop - start)
        backbone_ms[n] = (_median_ms(lambda x=x: model.backbone(x), repeats), False)
    per_image = backbone_ms[measured[-1]][0] / measured[-1]
    for n in needed:
        if n not in backbone_ms:
            backbone_ms[n] = (per_image * n, True)
    return Cost(name, sum(p.numel() for p in model.backbone.parameters()),
                sum(p.numel() for p in model.head.parameters()), backbone_macs, head_macs,
                backbone_ms, head_ms)


def ablation_rows(repeats: int) -> list[str]:
    """Heads (a)-(d) on ViT-H-sized features (1280 x 16 x 12), 4 views, batch 1."""
    base = official_vit_huge_config()
    feats = torch.randn(1, 4, 1280, 16, 12)
    mask = torch.ones(1, 4, dtype=torch.bool)
    rows = []
    for label, head, views in (("(a) concat_mlp", "concat_mlp", 4),
                               ("(b) camera_tokens", "camera_tokens", 4),
                               ("(c) attention_mlp", "attention_mlp", 0),
                               ("(d) uhmr", "uhmr", 0)):
        config = replace(base, head=head, num_views=views)
        with torch.device("meta"):
            model = UHMR(config)
        model.backbone = torch.nn.Identity()  # type: ignore[assignment]
        model.head = model.head.to_empty(device="cpu")
        with torch.no_grad():
            for p in model.head.state_dict().values():
                p.normal_(0.0, 0.02)
        model.eval()
        macs = _macs(lambda m=model: m.decode(feats, mask))
        ms = _median_ms(lambda m=model: m.decode(feats, mask), repeats)
        params = sum(p.numel() for p in model.head.parameters())
        rows.append(f"| {label} | {params / 1e6:.2f} | {macs / 1e9:.3g} | {ms:.1f} |")
    return rows


def report(costs: list[Cost], ablation: list[str], machine: str, seconds: float,
           load: tuple[float, float]) -> str:
    lines = ["# Model cost: parameters, MACs, CPU latency", "",
             f"Machine: {machine}. Generated by `bench/model_cost.py` in {seconds:.0f} s. "
             f"1-minute load average {load[0]:.1f} at the start and {load[1]:.1f} at the end "
             f"on {os.cpu_count()} cores: other jobs shared the CPU, so latencies are upper "
             "bounds and noisy; MACs and parameters are exact.", "",
             "## Parameters and MACs", "",
             "MACs per forward pass with batch 1; the backbone's are per view (one image). "
             "Head MACs include CPE, the position-embedding adapter (computed once per view "
             "count) and the decoder.", "",
             "| config | backbone params (M) | head params (M) | backbone GMACs / view | "
             + " | ".join(f"head GMACs {v}v" for v in VIEWS) + " |",
             "|---|---|---|---|" + "---|" * len(VIEWS)]
    for c in costs:
        lines.append(f"| {c.name} | {c.backbone_params / 1e6:.2f} | {c.head_params / 1e6:.2f} | "
                     f"{c.backbone_macs / 1e9:.3g} | "
                     + " | ".join(f"{c.head_macs[1, v] / 1e9:.3g}" for v in VIEWS) + " |")
    lines += ["", "Head GMACs at batch 8 (the embedding is shared by the batch's samples): "
              + "; ".join(f"{c.name} " + ", ".join(f"{v}v {c.head_macs[8, v] / 1e9:.3g}"
                                                    for v in VIEWS) for c in costs), ""]
    lines += ["## CPU latency (ms per forward pass)", "",
              "backbone = all B x V images in one batch; head = CPE + AVF with the embedding "
              "cache warm; `*` = extrapolated from the measured per-image time.", ""]
    for c in costs:
        lines += [f"### {c.name}", "",
                  "| B | part | " + " | ".join(f"{v}v" for v in VIEWS) + " |",
                  "|---|---|" + "---|" * len(VIEWS)]
        for b in BATCHES:
            bb = [c.backbone_ms[b * v] for v in VIEWS]
            lines.append(f"| {b} | backbone | " + " | ".join(
                f"{ms:.0f}{'*' if ext else ''}" for ms, ext in bb) + " |")
            lines.append(f"| {b} | head | " + " | ".join(
                f"{c.head_ms[b, v]:.1f}" for v in VIEWS) + " |")
            lines.append(f"| {b} | total | " + " | ".join(
                f"{ms + c.head_ms[b, v]:.0f}{'*' if ext else ''}"
                for (ms, ext), v in zip(bb, VIEWS, strict=True)) + " |")
        lines.append("")
    lines += ["## Table 1 heads on ViT-H features, 4 views, batch 1", "",
              "(a) and (b) are built for exactly 4 views. Cache cold for MACs, warm for time.", "",
              "| head | params (M) | GMACs | ms |", "|---|---|---|---|", *ablation, ""]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/model_cost.md")
    parser.add_argument("--configs", default=",".join(CONFIGS))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--max-images", default="demo=64,resnet50=8,vit_huge=1",
                        help="largest directly timed backbone batch per config")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    limits = dict(item.split("=") for item in args.max_images.split(","))
    start = time.perf_counter()
    load_start = os.getloadavg()[0]
    costs = []
    for name in args.configs.split(","):
        repeats = args.repeats if name != "vit_huge" else 1
        costs.append(measure(name, CONFIGS[name](), repeats, int(limits.get(name, 8))))
        print(f"{name}: done after {time.perf_counter() - start:.0f} s", flush=True)
    ablation = ablation_rows(args.repeats)
    text = report(costs, ablation, _machine(), time.perf_counter() - start,
                  (load_start, os.getloadavg()[0]))
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
