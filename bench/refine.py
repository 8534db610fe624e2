"""Keypoint refinement on the synthetic test sets: network only vs refined with gt keypoints.

For every view count n, each sample contributes the first n views of the fixed random order
`uhmr eval` uses (`model.evaluation.evaluate.eval_plans`, nested across n); the network runs
on them, then `model.refine.KeypointRefiner` fits the shared body and the n cameras to the
projected true H36M-17 joints with Gaussian noise (sigma ``--noise-px`` at a 256 px crop, so
``sigma * box / 256`` full-image pixels) and random dropout (``--dropout``); joints outside the
crop are missing too. The noise and dropout of a sample are drawn once for all its views
(seeded by the sample index), so the n-view input contains the (n-1)-view one.

Metrics are `uhmr eval`'s (`model.evaluation.metrics.MetricAccumulator`: MPJPE and PA-MPJPE
on H36M-17 in each view's camera frame) and the median root-orientation error. The camera
(`model.evaluation.refinement.full_image_camera`, ``--focal``): CLIFF's full-image focal
(5000/256 * max(W, H)), the image diagonal (what the Predictor and `uhmr eval --refine` fit
through) or, as a diagnostic, the rendering camera's; principal point at the image centre,
translation from `cam_crop_to_full`. The keypoints, their draws and the root error are
`model.evaluation.refinement`'s, so `uhmr eval --refine gt` gives the diagonal rows.

Timing: refinements of single requests (batch 1) of ``--timing-views`` views, median and
90th percentile over ``--timing-requests`` requests, and the iterations trade-off.

    nice .venv/bin/python bench/refine.py --data test=data/synth/easy_test \\
        --data unseen-rig=data/synth/easy_unseen --out bench/results/refinement.md
"""

import argparse
import dataclasses
import json
import logging
import math
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import cpu_name  # noqa: E402
from model.data.collate import MultiViewBatch, collate_multiview  # noqa: E402
from model.evaluation.evaluate import eval_plans  # noqa: E402
from model.evaluation.metrics import MetricAccumulator  # noqa: E402
from model.evaluation.refinement import (  # noqa: E402
    FocalKind,
    crop_boxes,
    full_image_camera,
    gt_keypoints,
    keypoint_draws,
    root_error_vectors_deg,
)
from model.losses import pose_views  # noqa: E402
from model.refine import KeypointRefiner, RefineConfig  # noqa: E402
from model.training.builders import build_body, load_model, open_dataset  # noqa: E402
from model.training.sampling import load_views, view_counts_of  # noqa: E402

logger = logging.getLogger("bench.refine")


def full_image_inputs(batch: MultiViewBatch, out: Any, noise_px: float, dropout: float,
                      noise: torch.Tensor, drop: torch.Tensor, focal_kind: FocalKind = "cliff",
                      true_k: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """The refiner's inputs of a batch: the network's full-image cameras and noisy gt points.

    `noise` (B, V, 17, 2) standard normal and `drop` (B, V, 17) uniform draws of its views
    (`model.evaluation.refinement.keypoint_draws`); `focal_kind` as
    `model.evaluation.refinement.full_image_camera` ("true": the rendering camera's K
    (B, V, 3, 3), `true_k`, which an uncalibrated request does not have).
    """
    camera = full_image_camera(out.cam, batch, focal_kind, true_k)
    kp, conf = gt_keypoints(batch, noise, drop, noise_px, dropout)
    _, size = crop_boxes(batch)
    return {"betas": out.betas, "body_pose": out.body_pose, "global_orient": out.global_orient,
            "translation": camera.translation, "focal": camera.focal,
            "principal_point": camera.principal_point, "view_mask": batch.view_mask,
            "keypoints_2d": kp, "confidence": conf, "box_size": size}


def collate_k(k: torch.Tensor, batch: MultiViewBatch) -> torch.Tensor:
    """Stacked (B, n, 3, 3) intrinsics (every plan has n views: no padding needed)."""
    return k.reshape(*batch.view_mask.shape, 3, 3)


def root_errors_deg(pred: torch.Tensor, batch: MultiViewBatch) -> torch.Tensor:
    """Angles (N,) between predicted and true root orientations of the real views, degrees."""
    return root_error_vectors_deg(pred, batch).norm(dim=-1)


def evaluate(model: Any, body: Any, dataset: Any, views: list[int], refiners: dict[str, Any],
             args: argparse.Namespace) -> dict[int, dict[str, dict[str, float]]]:
    """{n: {"network" | refiner name: metrics}} for every view count n."""
    counts = view_counts_of(dataset)[: args.max_samples or None]
    results: dict[int, dict[str, dict[str, float]]] = {}
    for n in views:
        plans = eval_plans(counts, n, args.seed)
        if not plans:
            continue
        accs = {name: MetricAccumulator() for name in ["network", *refiners]}
        roots: dict[str, list[torch.Tensor]] = {name: [] for name in accs}
        applied: dict[str, list[float]] = {name: [] for name in refiners}
        err_px: dict[str, list[torch.Tensor]] = {name: [] for name in refiners}
        times: dict[str, float] = dict.fromkeys(refiners, 0.0)
        for start in range(0, len(plans), args.batch_size):
            chunk = plans[start:start + args.batch_size]
            batch = collate_multiview([load_views(dataset, p.index, p.views) for p in chunk])
            noise, drop = keypoint_draws(chunk, counts, args.noise_seed)
            with torch.inference_mode():
                out = model(batch.images, batch.view_mask)
            inputs_by_focal = {}
            for focal_kind in {spec[0] for spec in refiners.values()}:
                true_k = None
                if focal_kind == "true":
                    true_k = collate_k(torch.stack([torch.from_numpy(dataset.reader.load(
                        p.index, list(p.views)).arrays["k"]).float() for p in chunk]), batch)
                inputs_by_focal[focal_kind] = full_image_inputs(
                    batch, out, args.noise_px, args.dropout, noise, drop, focal_kind, true_k)
            keep = batch.view_mask & batch.has_joints3d[:, None]
            estimates = {"network": (out.body_pose, out.betas, out.global_orient)}
            for name, (focal_kind, refiner) in refiners.items():
                ref = refiner.refine(**inputs_by_focal[focal_kind])
                times[name] += ref.time_ms
                estimates[name] = (ref.body_pose, ref.betas, ref.global_orient)
                applied[name].append(float(ref.view_applied[batch.view_mask].float().mean()))
                err_px[name].append(torch.stack([ref.error_before_px[batch.view_mask],
                                                 ref.error_after_px[batch.view_mask]], -1))
            for name, (pose, betas, orient) in estimates.items():
                with torch.inference_mode():
                    joints = pose_views(body, pose.float(), betas.float(), orient.float(),
                                        out.cam_t, batch.view_mask)
                accs[name].update(joints.joints3d[keep], batch.gt_joints3d[keep],
                                  batch.joints_vis[keep])
                roots[name].append(root_errors_deg(orient.float(), batch))
        results[n] = {}
        for name, acc in accs.items():
            row = {**acc.summary(), "samples": float(len(plans)),
                   "root_error_deg_median": float(torch.cat(roots[name]).median())}
            if name in refiners:
                errs = torch.cat(err_px[name]).nan_to_num(float("nan"))
                row["applied"] = float(np.mean(applied[name]))
                row["reproj_before_px"] = float(errs[:, 0].nanmedian())
                row["reproj_after_px"] = float(errs[:, 1].nanmedian())
                row["refine_ms_per_request"] = times[name] / len(plans)
            results[n][name] = row
        logger.info("%s views=%d %s", args.current, n, {
            k: round(v["mpjpe_mm"], 1) for k, v in results[n].items()})
    return results


def timing(model: Any, dataset: Any, refiners: dict[str, Any], args: argparse.Namespace
           ) -> dict[str, dict[str, float]]:
    """Wall time of single-request refinements (batch 1) of ``--timing-views`` views."""
    counts = view_counts_of(dataset)
    plans = eval_plans(counts, args.timing_views, args.seed)[: args.timing_requests]
    out_times: dict[str, list[float]] = {name: [] for name in refiners}
    cpu_times: dict[str, list[float]] = {name: [] for name in refiners}
    for p in plans:
        batch = collate_multiview([load_views(dataset, p.index, p.views)])
        noise, drop = keypoint_draws([p], counts, args.noise_seed)
        with torch.inference_mode():
            out = model(batch.images, batch.view_mask)
        for name, (focal_kind, refiner) in refiners.items():
            if focal_kind == "true":
                continue
            inputs = full_image_inputs(batch, out, args.noise_px, args.dropout, noise, drop,
                                       focal_kind)
            start, start_cpu = time.perf_counter(), time.thread_time()
            refiner.refine(**inputs)
            cpu_times[name].append(1000.0 * (time.thread_time() - start_cpu))
            out_times[name].append(1000.0 * (time.perf_counter() - start))
    return {name: {"median_ms": statistics.median(t),
                   "p90_ms": float(np.percentile(t, 90)),
                   "cpu_median_ms": statistics.median(cpu_times[name]),
                   "min_ms": min(t), "requests": float(len(t))}
            for name, t in out_times.items() if t}


def markdown(results: dict[str, Any], meta: dict[str, Any]) -> str:
    lines = [f"# Keypoint refinement ({meta['checkpoint']})", "",
             f"Machine: {meta['cpu']}, torch {meta['torch']}, {meta['threads']} thread(s), "
             f"`nice`, shared with other jobs. Date: {meta['date']}.", "",
             f"Command: `{meta['command']}`", "",
             f"Keypoints: projected true H36M-17 joints, Gaussian noise sigma {meta['noise_px']}"
             f" px at a 256 px crop, {100 * meta['dropout']:.0f}% dropout, joints outside the "
             "crop missing.", ""]
    for data, per_views in results["accuracy"].items():
        first = per_views[min(per_views)]["network"]
        lines += [f"## {data}", "", f"{first['samples']:.0f} samples, each with every view count "
                  "(nested views).", "",
                  "| views | estimate | MPJPE (mm) | PA-MPJPE (mm) | root error (deg, median) "
                  "| vs network 1-view MPJPE | reproj. before / after (px, median) "
                  "| views refined | ms / request (batched) |",
                  "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
        base = per_views[min(per_views)]["network"]["mpjpe_mm"]
        for n, rows in sorted(per_views.items()):
            for name, m in rows.items():
                extra = ("| | | |" if name == "network" else
                         f"| {m['reproj_before_px']:.1f} / {m['reproj_after_px']:.1f} "
                         f"| {100 * m['applied']:.0f}% | {m['refine_ms_per_request']:.1f} |")
                lines.append(f"| {n} | {name} | {m['mpjpe_mm']:.1f} | {m['pa_mpjpe_mm']:.1f} "
                             f"| {m['root_error_deg_median']:.1f} | "
                             f"{m['mpjpe_mm'] / base:.3f} {extra}")
        lines.append("")
    lines += [f"## Time of one {meta['timing_views']}-view request (batch 1)", "",
              "Wall time of `KeypointRefiner.refine` (median, 90th percentile, fastest) and the "
              "thread's CPU time (median), one intra-op thread; the machine's 1-minute load "
              "average (2 cores, other jobs running) before and after.", "",
              "| refiner | iterations | wall median (ms) | wall p90 (ms) | wall min (ms) "
              "| CPU median (ms) | requests | load |",
              "|---|---:|---:|---:|---:|---:|---:|---|"]
    for name, t in results["timing"].items():
        lines.append(f"| {name} | {meta['iterations'][name]} | {t['median_ms']:.1f} | "
                     f"{t['p90_ms']:.1f} | {t.get('min_ms', math.nan):.1f} | "
                     f"{t.get('cpu_median_ms', math.nan):.1f} | {t['requests']:.0f} | "
                     f"{t.get('load_before', math.nan):.1f} / "
                     f"{t.get('load_after', math.nan):.1f} |")
    return "\n".join(lines) + "\n"


def combine(paths: list[Path], out: Path | None) -> int:
    """One report from the JSON files of several runs (their datasets and timings merged)."""
    runs = [json.loads(p.read_text()) for p in paths]
    meta = dict(runs[0]["meta"])
    meta["command"] = "`, `".join(r["meta"]["command"] for r in runs)
    meta["iterations"] = {k: v for r in runs for k, v in r["meta"]["iterations"].items()}
    results: dict[str, Any] = {"accuracy": {}, "timing": {}}
    for r in runs:
        for data, per_views in r["accuracy"].items():
            merged = results["accuracy"].setdefault(data, {})
            for n, rows in per_views.items():
                merged.setdefault(int(n), {}).update(rows)
        results["timing"].update(r["timing"])
    report = markdown(results, meta)
    print(report)  # noqa: T201
    if out is not None:
        out.write_text(report)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", default=str(ROOT / "model/assets/uhmr_demo.safetensors"))
    parser.add_argument("--data", action="append", required=True, metavar="NAME=DIR")
    parser.add_argument("--views", type=int, nargs="+", default=[1, 2, 3, 4, 6, 8])
    parser.add_argument("--max-samples", type=int, default=0, help="first N samples; 0 = all")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--iterations", type=int, nargs="+", default=[RefineConfig.iterations],
                        help="one refiner per count (the first is the shipped setting)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="RefineConfig overrides (floats/ints), for tuning")
    parser.add_argument("--focal", choices=("cliff", "diagonal", "true"), nargs="+",
                        default=["cliff"],
                        help="full-image focal(s): the Predictor's (cliff), the image "
                             "diagonal, or (diagnostic) the rendering camera's")
    parser.add_argument("--combine", type=Path, nargs="+", default=None, metavar="JSON",
                        help="only write --out from the .json files of earlier runs")
    parser.add_argument("--noise-px", type=float, default=2.0)
    parser.add_argument("--dropout", type=float, default=0.1)
    parser.add_argument("--seed", type=int, default=0, help="view order (EvalConfig.seed)")
    parser.add_argument("--noise-seed", type=int, default=7)
    parser.add_argument("--timing-views", type=int, default=4)
    parser.add_argument("--timing-requests", type=int, default=50)
    parser.add_argument("--timing-only", action="store_true",
                        help="skip the accuracy tables (time the first --data set only)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="Markdown report (+ .json)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    torch.set_num_threads(args.threads)
    if args.combine:
        return combine(args.combine, args.out)

    overrides: dict[str, Any] = {}
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key] = type(getattr(RefineConfig(), key))(value)
    model, _ = load_model(args.checkpoint)
    model.eval()
    body = build_body("")
    refiners = {f"refined, {focal} focal, {n} it.": (focal, KeypointRefiner(
        body, body.h36m_regressor, dataclasses.replace(RefineConfig(), iterations=n,
                                                       **overrides)))
        for focal in args.focal for n in args.iterations}
    accuracy: dict[str, Any] = {}
    first = None
    for spec in args.data:
        name, _, path = spec.partition("=")
        dataset = open_dataset(path, model.config.image_size)
        first = first or dataset
        args.current = name
        if not args.timing_only:
            accuracy[name] = evaluate(model, body, dataset, args.views, refiners, args)
    load_before = os.getloadavg()[0]
    timed = timing(model, first, refiners, args) if args.timing_requests else {}
    for row in timed.values():
        row["load_before"], row["load_after"] = load_before, os.getloadavg()[0]
    meta = {"checkpoint": Path(args.checkpoint).name, "cpu": cpu_name(),
            "torch": torch.__version__, "threads": args.threads,
            "date": time.strftime("%Y-%m-%d"), "command": " ".join(["python", *sys.argv]),
            "noise_px": args.noise_px, "dropout": args.dropout, "max_samples": args.max_samples,
            "timing_views": args.timing_views,
            "iterations": {name: r.config.iterations for name, (_, r) in refiners.items()},
            "config": {name: dataclasses.asdict(r.config) for name, (_, r) in refiners.items()}}
    results = {"accuracy": accuracy, "timing": timed}
    report = markdown(results, meta)
    print(report)  # noqa: T201
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(report)
        args.out.with_suffix(".json").write_text(json.dumps({"meta": meta, **results},
                                                            indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
