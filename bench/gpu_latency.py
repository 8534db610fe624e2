"""Forward-pass latency of the official U-HMR networks per precision, on a GPU (or the CPU).

For each configuration (the official ResNet-50 and ViT-H/16 networks, random weights), each
precision (float32 without autocast; float16 and bfloat16 under `torch.autocast`, as
`Predictor(precision=...)` / ``UHMR_PRECISION`` run them) and each view count (one request of
V views, batch 1) it times the whole forward pass, the backbone alone (`UHMR.features`) and
the head alone (`UHMR.decode` on those features, the position-embedding cache warm as in a
server), after `--warmup` unmeasured runs, synchronising CUDA around every run; it reports
the median and p90 in ms and the forward and backbone per view. Conv weights are stored
channels-last as the Predictor stores them. The paper's appendix measured the ViT-H backbone
at 55 ms per view and the head at 10 ms (1 view) and 14 ms (4 views) on an A100.

    nice .venv/bin/python bench/gpu_latency.py --device cuda:0 --out bench/results/gpu.md
    # CPU smoke run: one config, few views
    nice .venv/bin/python bench/gpu_latency.py --device cpu --configs resnet50 --views 1,2 \
        --warmup 1 --repeats 3

`--serve` then runs the serving benchmark (bench/serve_load.py, unchanged) against a server on
the same device, passing ``UHMR_DEVICE`` and ``UHMR_PRECISION`` (the first of --precisions)
through the environment; `--serve-args` are appended to its command line. The same by hand:

    UHMR_DEVICE=cuda:0 UHMR_PRECISION=bfloat16 .venv/bin/python bench/serve_load.py \
        --torch-threads 4 --out bench/results/serving_gpu.md
"""

import argparse
import contextlib
import os
import platform
import shlex
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import cpu_name  # noqa: E402
from bench.model_cost import random_model  # noqa: E402
from model.config import UHMRConfig, official_resnet50_config, official_vit_huge_config  # noqa: E402
from model.networks.uhmr import UHMR  # noqa: E402

CONFIGS: dict[str, Callable[[], UHMRConfig]] = {
    "resnet50": official_resnet50_config,
    "vit_huge": official_vit_huge_config,
}
DTYPES: dict[str, torch.dtype | None] = {
    "float32": None, "float16": torch.float16, "bfloat16": torch.bfloat16}


@dataclass
class Timing:
    config: str
    precision: str
    views: int
    forward: list[float]  # ms per run
    backbone: list[float]
    head: list[float]


def build(config: UHMRConfig, device: torch.device, channels_last: bool) -> UHMR:
    """`bench.model_cost.random_model` on `device`, conv weights channels-last if asked."""
    model = random_model(config, device)
    if channels_last:  # as the Predictor stores them
        with torch.no_grad():
            for param in model.parameters():
                if param.dim() == 4:
                    param.data = param.data.contiguous(memory_format=torch.channels_last)
    return model


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _times(fn: Callable[[], object], device: torch.device, warmup: int, repeats: int
           ) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        _sync(device)
        start = time.perf_counter()
        fn()
        _sync(device)
        out.append((time.perf_counter() - start) * 1e3)
    return out


def measure(name: str, model: UHMR, precision: str, views: int, device: torch.device,
            warmup: int, repeats: int) -> Timing:
    s = model.config.image_size
    images = torch.randn(1, views, 3, s, s, device=device)
    mask = torch.ones(1, views, dtype=torch.bool, device=device)
    dtype = DTYPES[precision]
    autocast = (contextlib.nullcontext if dtype is None
                else lambda: torch.autocast(device.type, dtype=dtype))

    with torch.inference_mode():
        with autocast():
            feats = model.features(images, mask)

        def forward() -> object:
            with autocast():
                return model(images, mask)

        def backbone() -> object:
            with autocast():
                return model.features(images, mask)

        def head() -> object:
            with autocast():
                return model.decode(feats, mask)

        return Timing(name, precision, views, _times(forward, device, warmup, repeats),
                      _times(backbone, device, warmup, repeats),
                      _times(head, device, warmup, repeats))


def _p90(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(0.9 * (len(ordered) - 1)))]


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return (f"{torch.cuda.get_device_name(device)} (CUDA {torch.version.cuda}, cuDNN "
                f"{torch.backends.cudnn.version()})")
    return f"{cpu_name()}, {torch.get_num_threads()} torch thread(s)"


def report(timings: list[Timing], device: torch.device, command: str, seconds: float,
           warmup: int, repeats: int, channels_last: bool) -> str:
    lines = [
        "## Forward-pass latency per precision (bench/gpu_latency.py)",
        "",
        f"Device: {device} = {device_name(device)}; torch {torch.__version__}, Python "
        f"{platform.python_version()}.",
        f"Command: `{command}` ({seconds:.0f} s).",
        f"Random weights, one request of V views (batch 1), {warmup} warm-up and {repeats} "
        f"timed runs each, CUDA synchronised around every run; conv weights "
        f"{'channels-last' if channels_last else 'contiguous'}. float32 is no autocast; "
        "float16 / bfloat16 are `torch.autocast` (the Predictor's `precision`).",
    ]
    if device.type == "cuda":
        lines.append(f"TF32: cuDNN {torch.backends.cudnn.allow_tf32}, matmul "
                     f"{torch.backends.cuda.matmul.allow_tf32}; cudnn.benchmark "
                     f"{torch.backends.cudnn.benchmark}.")
    lines += [
        "",
        "| network | precision | V | forward p50 ms | forward p90 ms | forward / view ms | "
        "backbone p50 ms | backbone p90 ms | backbone / view ms | head p50 ms | head p90 ms |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for t in timings:
        fwd, bb, hd = (statistics.median(x) for x in (t.forward, t.backbone, t.head))
        lines.append(
            f"| {t.config} | {t.precision} | {t.views} | {fwd:.1f} | {_p90(t.forward):.1f} | "
            f"{fwd / t.views:.1f} | {bb:.1f} | {_p90(t.backbone):.1f} | {bb / t.views:.1f} | "
            f"{hd:.1f} | {_p90(t.head):.1f} |")
    lines += ["", "Paper (appendix, A100): ViT-H backbone 55 ms per view; head 10 ms at 1 "
              "view, 14 ms at 4 views.", ""]
    return "\n".join(lines)


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def _names(text: str, known: dict[str, object], what: str) -> list[str]:
    names = [x.strip() for x in text.split(",") if x.strip()]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise SystemExit(f"unknown {what} {unknown}; choose from {sorted(known)}")
    return names


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--configs", default="resnet50,vit_huge",
                        help=f"comma-separated, of {sorted(CONFIGS)}")
    parser.add_argument("--views", default="1,2,4,8")
    parser.add_argument("--precisions", default="float32,float16,bfloat16")
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--no-channels-last", action="store_true")
    parser.add_argument("--torch-threads", type=int, default=None, help="CPU intra-op threads")
    parser.add_argument("--out", type=Path, default=None, help="write the Markdown here")
    parser.add_argument("--serve", action="store_true",
                        help="then run bench/serve_load.py with UHMR_DEVICE=--device and "
                             "UHMR_PRECISION=the first of --precisions")
    parser.add_argument("--serve-args", default="",
                        help="extra arguments for serve_load.py, e.g. '--clients 1,16 "
                             "--duration 10 --out bench/results/serving_gpu.md'")
    args = parser.parse_args()

    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"--device {device}: CUDA is not available here (torch "
                         f"{torch.__version__}); use --device cpu")
    if args.torch_threads is not None:
        torch.set_num_threads(args.torch_threads)
    configs = _names(args.configs, CONFIGS, "config")
    precisions = _names(args.precisions, DTYPES, "precision")
    channels_last = not args.no_channels_last
    command = " ".join(shlex.quote(a) for a in [Path(sys.argv[0]).as_posix(), *sys.argv[1:]])
    print(f"{device}: {device_name(device)}", flush=True)
    start = time.perf_counter()
    timings = []
    for name in configs:
        model = build(CONFIGS[name](), device, channels_last)
        for precision in precisions:
            for views in _ints(args.views):
                t = measure(name, model, precision, views, device, args.warmup, args.repeats)
                print(f"{name} {precision} V={views}: forward "
                      f"{statistics.median(t.forward):.1f} ms, backbone "
                      f"{statistics.median(t.backbone):.1f} ms, head "
                      f"{statistics.median(t.head):.1f} ms", flush=True)
                timings.append(t)
        del model
        if device.type == "cuda":
            torch.cuda.empty_cache()
    text = report(timings, device, command, time.perf_counter() - start, args.warmup,
                  args.repeats, channels_last)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    if args.serve:
        env = os.environ | {"UHMR_DEVICE": str(device), "UHMR_PRECISION": precisions[0]}
        serve = [sys.executable, str(ROOT / "bench" / "serve_load.py"),
                 *shlex.split(args.serve_args)]
        print(f"UHMR_DEVICE={device} UHMR_PRECISION={precisions[0]} {shlex.join(serve)}",
              flush=True)
        return subprocess.run(serve, env=env, cwd=ROOT, check=False).returncode
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
