"""Refinement with BlazePose's own keypoints: the levers of issue 29, measured on the same samples.

For each data set, BlazePose reads every view once (`DetectorKeypointRefiner.detect`, the
crops of `uhmr eval --refine detector`); its points are cached on disk (``--cache``, a pickle
per set) and reused by every lever, so a lever costs only the network's forward pass and the
fit. Each lever is a set of `RefineConfig` overrides (``--lever NAME='{"field": value}'``);
each runs `model.evaluation.evaluate.evaluate_views` with the detector refiner, exactly as
`uhmr eval --refine detector` does, and the table gives, per set and view count, the network's
and each lever's MPJPE, its ratio to the network's 1-view MPJPE, the keypoints' error and
swap rate (per view, from `DetectorKeypointRefiner`) and the views judged inconsistent.

``--other-person P``: a diagnostic for `refinement.views[].consistent`: in each request with
at least 3 views, the keypoints of its last view are replaced by those of the same view of
another sample (index + P) before the fit: the table then gives the share of those views caught
(``consistent = false``) and the false alarms on the other views. `bench/consistency.py`
measures the signals behind that flag.

    nice .venv/bin/python bench/refine_detector.py --data test=data/synth/easy_test \\
        --views 1 2 4 8 --lever default='{}' --out runs/levers.json
"""

import argparse
import dataclasses
import json
import logging
import os
import pickle
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import cpu_name  # noqa: E402
from model.config import EvalConfig, from_dict  # noqa: E402
from model.evaluation.evaluate import evaluate_views  # noqa: E402
from model.evaluation.refinement import DetectorKeypointRefiner  # noqa: E402
from model.refine import RefineConfig  # noqa: E402
from model.training.builders import build_body, load_model, open_dataset  # noqa: E402

logger = logging.getLogger("bench.refine_detector")
POINTS: list[tuple[torch.Tensor, torch.Tensor]] = []  # the last fit's residuals, confident
RESIDUALS: dict[str, dict[str, Any]] = {}  # --other-person: set -> lever -> residuals
CHECKPOINT = ROOT / "model" / "assets" / "uhmr_demo.safetensors"


PER_VIEW = ("images", "boxes", "crop_matrix", "image_size", "gt_global_orient", "gt_joints3d",
            "gt_joints2d", "joints_vis")


class OtherPersonViews:
    """A dataset whose samples of >= 3 views have their last view replaced by the same camera's
    view of sample ``index + offset``: the network and the fit see another person there."""

    def __init__(self, dataset: Any, offset: int) -> None:
        self.dataset, self.offset = dataset, offset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> Any:
        return self.dataset[index]

    def num_views(self, index: int) -> int:
        return int(self.dataset.num_views(index))

    def load_views(self, index: int, views: Sequence[int]) -> Any:
        from model.training.sampling import load_views

        sample = load_views(self.dataset, index, views)
        if len(views) < 3:
            return sample
        other = load_views(self.dataset, (index + self.offset) % len(self.dataset),
                           [views[-1]])
        return dataclasses.replace(sample, **{
            f: torch.cat([getattr(sample, f)[:-1], getattr(other, f)]) for f in PER_VIEW})


class OtherPerson(DetectorKeypointRefiner):
    """The detector refiner with the last view of every request of >= 3 views replaced by the
    same view of sample ``index + offset`` (another person, another pose), as
    `OtherPersonViews` gives the network."""

    offset = 1
    residuals: list[tuple[int, bool, float, list[float]]] = []  # views, last view (the other
    # person's), judged consistent, the fit's residuals of its confident points (view sizes)

    def __call__(self, plans: Sequence[Any], counts: Sequence[int], batch: Any,
                 out: Any) -> Any:

        detect = self.detect

        def swapped(index: int, views: Sequence[int]) -> list[Any]:
            found = detect(index, views)
            if len(views) >= 3 and self.offset:
                other = (index + self.offset) % len(counts)
                found[-1] = detect(other, [views[-1] % counts[other]])[0]
            return found

        self.detect = swapped  # type: ignore[method-assign]
        try:
            ref = super().__call__(plans, counts, batch, out)
        finally:
            del self.detect
        err, confident = POINTS.pop()  # (B, V, K) the fit's residuals, view sizes
        for i, p in enumerate(plans):
            n = len(p.views)
            for j in range(n):
                e = err[i, j][confident[i, j]]
                if e.numel() >= 6:
                    judged = ref.consistent[i, j] if ref.consistent is not None else 1.0
                    self.residuals.append((n, n >= 3 and j == n - 1, float(judged), e.tolist()))
        return ref


class Timed(DetectorKeypointRefiner):
    """The detector refiner, keeping each call's refinement wall time (ms)."""

    times: list[float] = []

    def __call__(self, plans: Sequence[Any], counts: Sequence[int], batch: Any,
                 out: Any) -> Any:
        ref = super().__call__(plans, counts, batch, out)
        self.times.append(ref.time_ms)
        return ref


def time_levers(path: str, levers: dict[str, dict[str, Any]], cache: Path, requests: int,
                views: int) -> dict[str, dict[str, float]]:
    """Median and 90th percentile wall time of `requests` refinements of `views` views, one
    request at a time (batch 1), the keypoints from `cache`."""
    import statistics

    from model.inference.detection import build_detectors

    model, _ = load_model(CHECKPOINT)
    body = build_body("")
    dataset = open_dataset(path, model.config.image_size)
    _, detector = build_detectors("blazepose")
    assert detector is not None
    store = pickle.loads(cache.read_bytes()) if cache.is_file() else {}
    config = from_dict(EvalConfig, {"max_samples": requests, "batch_size": 1})
    out = {}
    for lever, overrides in levers.items():
        refiner = Timed(body, detector, dataset, open_dataset(path),
                        from_dict(RefineConfig, overrides), network=model)
        refiner.cache, refiner.times = store, []
        evaluate_views(model, body, dataset, [views], config, progress=False, refiner=refiner)
        t = sorted(refiner.times)
        out[lever] = {"median_ms": statistics.median(t), "p90_ms": t[int(0.9 * (len(t) - 1))],
                      "requests": float(len(t))}
        logger.info("timing %s: %s", lever, out[lever])
    return out


def run_set(name: str, path: str, views: Sequence[int], levers: dict[str, dict[str, Any]],
            cache: Path, max_samples: int, other_person: int | None) -> dict[str, Any]:
    """Every lever on one data set; the keypoints read once (from `cache` where it exists)."""
    from model.inference.detection import build_detectors

    model, _ = load_model(CHECKPOINT)
    body = build_body("")
    dataset = open_dataset(path, model.config.image_size)
    images = open_dataset(path)
    _, detector = build_detectors("blazepose")
    assert detector is not None
    store: dict[Any, Any] = {}
    if cache.is_file():
        store = pickle.loads(cache.read_bytes())
    config = from_dict(EvalConfig, {"max_samples": max_samples, "batch_size": 16})
    rows: dict[str, Any] = {}
    for lever, overrides in levers.items():
        cls = OtherPerson if other_person is not None else DetectorKeypointRefiner
        refiner = cls(body, detector, dataset, images, from_dict(RefineConfig, overrides),
                      network=model)
        if other_person is not None:
            refiner.offset = other_person  # type: ignore[attr-defined]
            refiner.residuals = []  # type: ignore[attr-defined]
        refiner.cache = store
        start = time.perf_counter()
        seen = OtherPersonViews(dataset, other_person) if other_person else dataset
        rows[lever] = {str(n): m for n, m in evaluate_views(
            model, body, seen, views, config, progress=False, refiner=refiner).items()}
        if other_person is not None:
            RESIDUALS.setdefault(name, {})[lever] = refiner.residuals  # type: ignore
        logger.info("%s %s: %.1f s, %s", name, lever, time.perf_counter() - start,
                    " ".join(f"{n}v {m['refined_mpjpe_mm']:.1f}" for n, m in rows[lever].items()))
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_bytes(pickle.dumps(store))
    return rows


def markdown(results: dict[str, Any], levers: dict[str, dict[str, Any]]) -> str:
    """One table per set: network and every lever per view count."""
    lines = []
    for name, rows in results.items():
        first = next(iter(rows.values()))
        net1 = first["1"]["mpjpe_mm"] if "1" in first else float("nan")
        lines += [f"### {name}", "",
                  "| views | estimate | MPJPE (mm) | PA-MPJPE (mm) | vs network 1-view | "
                  "keypoint error (px at 256, median) | swapped views | inconsistent views |",
                  "|---:|---|---:|---:|---:|---:|---:|---:|"]
        for n, m in first.items():
            lines.append(f"| {n} | network | {m['mpjpe_mm']:.1f} | {m['pa_mpjpe_mm']:.1f} | "
                         f"{m['mpjpe_mm'] / net1:.3f} | | | |")
            for lever in levers:
                r = rows[lever][n]
                lines.append(
                    f"| {n} | {lever} | {r['refined_mpjpe_mm']:.1f} | "
                    f"{r['refined_pa_mpjpe_mm']:.1f} | {r['refined_mpjpe_mm'] / net1:.3f} | "
                    f"{r.get('keypoint_error_px_median', float('nan')):.1f} | "
                    f"{r.get('keypoint_swapped_views', float('nan')):.1f}% | "
                    f"{r.get('inconsistent_views', float('nan')):.1f}% |")
        lines.append("")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", action="append", required=True, metavar="NAME=DIR")
    parser.add_argument("--views", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--lever", action="append", default=[], metavar="NAME=JSON",
                        help="RefineConfig overrides (repeatable); none: the defaults only")
    parser.add_argument("--base", choices=("defaults", "detector"), default="defaults",
                        help="what the levers' overrides apply to: RefineConfig's defaults, or "
                             "the Predictor's detector settings (detector_refine_config)")
    parser.add_argument("--cache", type=Path, default=ROOT / "data" / "keypoint_cache",
                        help="folder of the per-set keypoint caches")
    parser.add_argument("--max-samples", type=int, default=0)
    parser.add_argument("--other-person", type=int, default=None, metavar="P",
                        help="replace the last view of requests of >= 3 views by sample i + P's")
    parser.add_argument("--timing", type=int, default=0, metavar="N",
                        help="only time N refinements of --timing-views views of the first "
                             "--data, batch 1, per lever")
    parser.add_argument("--timing-views", type=int, default=4)
    parser.add_argument("--out", type=Path, required=True, help="results .json (and .md)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    torch.set_num_threads(1)
    if args.other_person is not None:
        import model.refine.fit as fit

        result = fit.KeypointRefiner._result

        def keep(self: Any, setup: Any, solved: Any, *rest: Any) -> Any:
            POINTS.append((solved.e2.sqrt(), solved.confident & setup.fit[..., None]))
            return result(self, setup, solved, *rest)

        fit.KeypointRefiner._result = keep  # type: ignore[method-assign,assignment]
    levers = {"default": {}} if not args.lever else {
        k: json.loads(v) for k, _, v in (s.partition("=") for s in args.lever)}
    if args.base == "detector":
        from model.inference.refinement import detector_refine_config

        base = dataclasses.asdict(detector_refine_config())
        levers = {k: {**base, **v} for k, v in levers.items()}
    if args.timing:
        name, _, path = args.data[0].partition("=")
        timing = time_levers(path, levers, args.cache / f"{name}.pkl", args.timing,
                             args.timing_views)
        meta = {"cpu": cpu_name(), "torch": torch.__version__, "load": os.getloadavg(),
                "argv": list(argv or sys.argv[1:]), "levers": levers}
        args.out.write_text(json.dumps({"meta": meta, "timing": timing}, indent=1) + "\n")
        print(json.dumps(timing, indent=1))
        return 0
    results = {}
    for spec in args.data:
        name, _, path = spec.partition("=")
        results[name] = run_set(name, path, args.views, levers, args.cache / f"{name}.pkl",
                                args.max_samples, args.other_person)
    meta = {"cpu": cpu_name(), "torch": torch.__version__, "argv": list(argv or sys.argv[1:]),
            "levers": levers}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "results": results}, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(markdown(results, levers))
    if RESIDUALS:
        args.out.with_suffix(".residuals.json").write_text(json.dumps(RESIDUALS) + "\n")
    print(markdown(results, levers))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
