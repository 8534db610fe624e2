"""`uhmr eval`: MPJPE, PA-MPJPE, PCK@150 and AUC per number of views.

    uhmr eval --checkpoint model/assets/uhmr_demo.safetensors \\
        --data test=data/synth/test --data unseen-rig=data/synth/unseen --out runs/eval

For every view count n, each sample that has at least n views contributes the first n views of
a fixed random order of its views (seeded by ``EvalConfig.seed`` and the sample index), so the
n-view subsets are nested: the 4-view input contains the 2-view input. Every view-instance is
scored against its own camera's ground truth (reference §7). Writes ``metrics.json``,
``report.md`` (one Markdown table per dataset) and ``views.png`` (error vs number of views).

``--official`` reads ``--checkpoint`` as an official U-HMR release file, and
``--official-config`` names the official experiment YAML it was trained with:

    uhmr eval --official --checkpoint model_best.pth.tar \\
        --official-config experiments/h36m/resnet50_pos.yaml \\
        --data test=data/synth/test --out runs/eval

Without the YAML the released ResNet-50 / ViT-H sizes are assumed (`model.networks.official`).

``--oracle root`` replaces each view's predicted root orientation by the ground truth, and
``--oracle body`` the shared body pose and shape: a diagnostic that splits the error between
the per-view camera head (CPE) and the fused body (AVF). Oracle reports are not results.
"""

import argparse
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from model.config import EvalConfig, from_dict, to_dict
from model.data.collate import MultiViewBatch, collate_multiview
from model.evaluation.metrics import MetricAccumulator
from model.evaluation.refinement import (
    REFINE_MODES,
    REFINED_LABELS,
    DetectorKeypointRefiner,
    EvalRefiner,
    GtKeypointRefiner,
    KeypointNoise,
    RefinedBatch,
    refine_settings,
    refines,
    root_error_vectors_deg,
)
from model.losses import pose_views
from model.training.sampling import MultiViewDataset, ViewPlan, load_views, view_counts_of

if TYPE_CHECKING:
    from model.body.smpl import SMPL
    from model.networks.uhmr import UHMROutput

logger = logging.getLogger(__name__)


ORACLES = ("root", "body")


class EvaluationError(ValueError):
    """Nothing to evaluate, or bad arguments; the message says what to change."""


def eval_plans(view_counts: Sequence[int], n: int, seed: int) -> list[ViewPlan]:
    """The n-view input of every sample with at least n views (nested across n)."""
    plans = []
    for index, available in enumerate(view_counts):
        if available >= n:
            order = np.random.default_rng([seed, index]).permutation(available)
            plans.append(ViewPlan(index=index, views=tuple(int(v) for v in order[:n])))
    return plans


def _root_errors(errors: torch.Tensor, prefix: str = "") -> dict[str, float]:
    """Median angle and per-axis sizes of (N, 3) error rotation vectors, degrees."""
    if not errors.numel():
        return {}
    out = {f"{prefix}root_error_deg_median": float(errors.norm(dim=-1).median())}
    for axis, name in enumerate("xyz"):
        out[f"{prefix}root_error_{name}_deg_median"] = float(errors[:, axis].abs().median())
    return out


@dataclass
class _RefinedRows:
    """What the refined estimates of one view count gather, batch by batch."""

    acc: MetricAccumulator
    root_deg: list[torch.Tensor] = field(default_factory=list)
    has_keypoints: list[torch.Tensor] = field(default_factory=list)
    applied: list[torch.Tensor] = field(default_factory=list)
    body_applied: list[torch.Tensor] = field(default_factory=list)
    before: list[torch.Tensor] = field(default_factory=list)
    after: list[torch.Tensor] = field(default_factory=list)
    keypoint_error: list[torch.Tensor] = field(default_factory=list)
    keypoint_swapped: list[torch.Tensor] = field(default_factory=list)
    consistent: list[torch.Tensor] = field(default_factory=list)
    time_ms: float = 0.0

    def add(self, ref: RefinedBatch, batch: MultiViewBatch) -> None:
        mask = batch.view_mask.cpu()
        self.root_deg.append(root_error_vectors_deg(ref.global_orient, batch))
        self.has_keypoints.append(ref.has_keypoints.cpu()[mask].float())
        self.applied.append(ref.view_applied.cpu()[mask].float())
        self.body_applied.append(ref.body_applied.cpu().float())
        self.before.append(ref.error_before_px.cpu()[mask].float())
        self.after.append(ref.error_after_px.cpu()[mask].float())
        self.time_ms += ref.time_ms
        if ref.keypoint_error_px is not None:
            self.keypoint_error.append(ref.keypoint_error_px.cpu()[mask].float())
        for parts, value in ((self.keypoint_swapped, ref.keypoint_swapped),
                             (self.consistent, ref.consistent)):
            if value is not None:
                parts.append(value.cpu()[mask].float())

    def summary(self, samples: int) -> dict[str, float]:
        out = {f"refined_{k}": v for k, v in self.acc.summary().items()}
        out |= _root_errors(torch.cat(self.root_deg), "refined_")
        out["keypoint_views"] = 100.0 * float(torch.cat(self.has_keypoints).mean())
        out["refined_views"] = 100.0 * float(torch.cat(self.applied).mean())
        out["refined_requests"] = 100.0 * float(torch.cat(self.body_applied).mean())
        out["reproj_before_px"] = float(torch.cat(self.before).nanmedian())
        out["reproj_after_px"] = float(torch.cat(self.after).nanmedian())
        out["refine_ms_per_request"] = self.time_ms / max(samples, 1)
        if self.keypoint_error:
            error = torch.cat(self.keypoint_error)
            error = error[~error.isnan()]
            if error.numel():
                out["keypoint_error_px_median"] = float(error.median())
                out["keypoint_error_over_20px"] = 100.0 * float((error > 20.0).float().mean())
        for name, parts, sign in (("keypoint_swapped_views", self.keypoint_swapped, 1.0),
                                  ("inconsistent_views", self.consistent, -1.0)):
            judged = torch.cat(parts) if parts else torch.zeros(0)
            if (judged := judged[~judged.isnan()]).numel():  # share of 1s (sign 1) or 0s
                out[name] = 100.0 * float((sign * (judged - 0.5)).add(0.5).mean())
        return out


@torch.inference_mode()
def evaluate_views(
    model: nn.Module,
    body: "SMPL",
    dataset: MultiViewDataset,
    views: Sequence[int],
    config: EvalConfig,
    device: torch.device | str = "cpu",
    progress: bool = True,
    desc: str = "eval",
    oracle: str = "",
    refiner: EvalRefiner | None = None,
) -> dict[int, dict[str, float]]:
    """Metrics per view count.

    Args:
        model: a `UHMR` (put in eval mode here; its mode is restored on return).
        body: the body model that poses the predictions.
        dataset: samples with ground-truth 3D joints.
        views: the view counts to evaluate.
        config: metric conventions, batch size, sample limit, seed.
        device: where to run.
        progress: show a tqdm bar.
        desc: the bar's label.
        oracle: "" (the prediction), "root" (ground-truth root orientation per view) or
            "body" (ground-truth body pose and betas); samples without SMPL ground truth keep
            the prediction.
        refiner: also refine every batch's estimate to 2D keypoints and score the result
            (`model.evaluation.refinement`: `GtKeypointRefiner`, `DetectorKeypointRefiner`);
            not with an oracle.

    Returns:
        ``{n: {"mpjpe_mm", "pa_mpjpe_mm", "pck", "auc", "instances", "samples"}}`` for every
        n that at least one sample can provide, plus ``root_error_deg_median`` (the median
        angle between each view's predicted and true root orientation) and
        ``root_error_{x,y,z}_deg_median`` (the median size of that error rotation's component
        about the camera's x (right), y (down) and z (optical) axis) where samples have SMPL
        ground truth. With a refiner, the refined estimate's metrics under the same names
        prefixed ``refined_``, and ``keypoint_views`` (% of views with keypoints: for the
        detector, where it found a person), ``refined_views`` (% of views whose camera was
        refined), ``refined_requests`` (% of samples whose estimate changed),
        ``reproj_before_px`` / ``reproj_after_px`` (median reprojection error of the
        keypoints, full-image px) and ``refine_ms_per_request`` (batched wall time); for the
        detector also ``keypoint_error_px_median`` (over the views with keypoints, each view's
        median distance of its points to the true H36M joints they name, px at a 256 px crop)
        and ``keypoint_error_over_20px`` (% above 20 px), ``keypoint_swapped_views`` (% whose
        arms' or legs' points swap sides), ``inconsistent_views`` (% judged inconsistent).
    """
    if oracle and oracle not in ORACLES:
        raise EvaluationError(f"oracle must be one of {ORACLES}, got {oracle!r}")
    if oracle and refiner is not None:
        raise EvaluationError("an oracle and refinement do not combine: choose one")
    counts = view_counts_of(dataset)
    if config.max_samples:
        counts = counts[: config.max_samples]
    jobs = {n: eval_plans(counts, n, config.seed) for n in views}
    jobs = {n: p for n, p in jobs.items() if p}
    if not jobs:
        raise EvaluationError(f"no sample has {min(views)} or more views")
    bs = config.batch_size
    total = sum((len(p) + bs - 1) // bs for p in jobs.values())
    was_training = model.training
    model.eval()
    run = _CountRun(model, body, dataset, counts, config, torch.device(device), oracle, refiner)
    results: dict[int, dict[str, float]] = {}
    with tqdm(total=total, desc=desc, disable=not progress, dynamic_ncols=True) as bar:
        for n, plans in jobs.items():
            results[n] = run.evaluate(plans, bar)
            postfix = {"views": n, "mpjpe": f"{results[n]['mpjpe_mm']:.1f}"}
            if refiner is not None:
                postfix["refined"] = f"{results[n]['refined_mpjpe_mm']:.1f}"
            bar.set_postfix(postfix)
    model.train(was_training)
    return results


@dataclass(frozen=True)
class _CountRun:
    """What `evaluate_views` scores one view count with (its arguments, fixed for the run)."""

    model: nn.Module
    body: "SMPL"
    dataset: MultiViewDataset
    counts: list[int]
    config: EvalConfig
    device: torch.device
    oracle: str
    refiner: EvalRefiner | None

    def accumulator(self) -> MetricAccumulator:
        cfg = self.config
        return MetricAccumulator(cfg.pck_threshold_mm, cfg.auc_max_mm, cfg.auc_step_mm)

    def evaluate(self, plans: Sequence[ViewPlan], bar: tqdm) -> dict[str, float]:
        """The metrics of one view count over its sample plans, batch by batch."""
        acc = self.accumulator()
        refined = _RefinedRows(self.accumulator()) if self.refiner is not None else None
        root_deg: list[torch.Tensor] = []
        bs = self.config.batch_size
        for start in range(0, len(plans), bs):
            chunk = plans[start:start + bs]
            batch = collate_multiview(
                [load_views(self.dataset, p.index, p.views) for p in chunk]).to(self.device)
            out = self.model(batch.images, batch.view_mask)
            # the prediction's root error, whatever the oracle
            root_deg.append(root_error_vectors_deg(out.global_orient, batch))
            keep = batch.view_mask & batch.has_joints3d[:, None]  # (B, V)
            body_pose, betas, orient = self._with_oracle(out, batch)
            joints = pose_views(self.body, body_pose, betas, orient, out.cam_t, batch.view_mask)
            acc.update(joints.joints3d[keep], batch.gt_joints3d[keep], batch.joints_vis[keep])
            if self.refiner is not None and refined is not None:
                ref = self.refiner(chunk, self.counts, batch, out)
                joints = pose_views(self.body, ref.body_pose.to(self.device),
                                    ref.betas.to(self.device),
                                    ref.global_orient.to(self.device), out.cam_t,
                                    batch.view_mask)
                refined.acc.update(joints.joints3d[keep], batch.gt_joints3d[keep],
                                   batch.joints_vis[keep])
                refined.add(ref, batch)
            bar.update(1)
        result = {**acc.summary(), "samples": float(len(plans))}
        result |= _root_errors(torch.cat(root_deg))
        if refined is not None:
            result |= refined.summary(len(plans))
        return result

    def _with_oracle(self, out: "UHMROutput", batch: MultiViewBatch
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(body_pose, betas, global_orient): the prediction's, with the oracle's ground truth
        swapped in where a sample has SMPL ground truth."""
        body_pose, betas, orient = out.body_pose, out.betas, out.global_orient
        has = batch.has_smpl  # (B,)
        if self.oracle == "root":
            orient = torch.where(has[:, None, None, None], batch.gt_global_orient, orient)
        elif self.oracle == "body":
            body_pose = torch.where(has[:, None, None, None], batch.gt_body_pose, body_pose)
            betas = torch.where(has[:, None], batch.gt_betas, betas)
        return body_pose, betas, orient


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, required=True,
                        help="a checkpoint in our format (or --official for release files)")
    parser.add_argument("--official", action="store_true",
                        help="read --checkpoint as an official U-HMR release file")
    parser.add_argument("--official-config", type=Path, default=None, metavar="YAML",
                        help="with --official: the official experiment YAML the release was "
                             "trained with (experiments/<dataset>/<name>.yaml); default: the "
                             "released ResNet-50 or ViT-H sizes, picked from the file's keys")
    parser.add_argument("--data", action="append", required=True, metavar="[NAME=]DIR",
                        help="a dataset directory (repeatable), optionally named")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--views", type=int, nargs="+", default=None,
                        help="view counts (default: EvalConfig.views, 1..8)")
    parser.add_argument("--config", type=Path, default=None,
                        help="YAML/JSON with EvalConfig fields")
    parser.add_argument("--max-samples", type=int, default=None, help="first N samples only")
    parser.add_argument("--body-model", default="", help="SMPL file; default: embedded body")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    parser.add_argument("--threads", type=int, default=0,
                        help="torch intra-op threads (0 = torch's default)")
    parser.add_argument("--title", default="", help="heading of the report and the plot")
    parser.add_argument("--oracle", choices=ORACLES, default="",
                        help="diagnostic: substitute the ground-truth root orientation or body")
    parser.add_argument("--refine", choices=REFINE_MODES, default="none",
                        help="also refine the estimate to 2D keypoints and report both: gt = "
                             "the projected true joints with --keypoint-noise and "
                             "--keypoint-dropout, detector = BlazePose on each view's crop")
    parser.add_argument("--keypoint-noise", type=float, default=KeypointNoise.noise_px,
                        metavar="PX", help="--refine gt: Gaussian sigma, px at a 256 px crop")
    parser.add_argument("--keypoint-dropout", type=float, default=KeypointNoise.dropout,
                        metavar="P", help="--refine gt: probability that a joint is missing")
    parser.add_argument("--no-progress", action="store_true")


def _eval_config(args: argparse.Namespace) -> EvalConfig:
    data: dict[str, Any] = {}
    if args.config is not None:
        from model.training.experiment import parse_yaml

        data = parse_yaml(args.config.read_text()) or {}
    if args.views:
        data["views"] = args.views
    if args.max_samples is not None:
        data["max_samples"] = args.max_samples
    return from_dict(EvalConfig, data)


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except (EvaluationError, FileNotFoundError, ValueError) as err:
        logger.error("%s", err)
        return 1


def _run(args: argparse.Namespace) -> int:
    from model.evaluation.report import markdown_report, plot_views
    from model.training.builders import build_body, load_model, open_dataset

    config = _eval_config(args)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device("cuda" if args.device == "cuda" or (
        args.device == "auto" and torch.cuda.is_available()) else "cpu")
    model, meta = load_model(args.checkpoint, args.official, args.official_config)
    model, body = model.to(device), build_body(args.body_model).to(device)
    refine = refines(args.refine)
    if refine and args.oracle:
        raise EvaluationError("--refine and --oracle do not combine: choose one")
    if not 0.0 <= args.keypoint_dropout <= 1.0 or args.keypoint_noise < 0.0:
        raise EvaluationError("--keypoint-noise must be >= 0 and --keypoint-dropout in [0, 1]")
    noise = KeypointNoise(args.keypoint_noise, args.keypoint_dropout)
    detector = None
    if refine and args.refine == "detector":
        from model.inference.detection import build_detectors

        _, detector = build_detectors("blazepose")
    results: dict[str, dict[int, dict[str, float]]] = {}
    paths: dict[str, str] = {}
    for spec in args.data:
        name, sep, path = spec.partition("=")
        name, path = (name, path) if sep else (Path(spec).name, spec)
        paths[name] = path
        dataset = open_dataset(path, model.config.image_size)
        refiner: EvalRefiner | None = None
        if refine and args.refine == "gt":
            refiner = GtKeypointRefiner(body, noise)
        elif detector is not None:  # BlazePose reads the stored crops, sharper than the input
            refiner = DetectorKeypointRefiner(body, detector, dataset, open_dataset(path),
                                              network=model)
        results[name] = evaluate_views(model, body, dataset, config.views, config,
                                       device, progress=not args.no_progress, desc=name,
                                       oracle=args.oracle, refiner=refiner)
    args.out.mkdir(parents=True, exist_ok=True)
    summary = {
        "checkpoint": str(args.checkpoint),
        "eval_config": to_dict(config),
        "oracle": args.oracle,
        "refine": args.refine,
        "keypoints": refine_settings(args.refine, noise),
        "data": paths,
        "results": {k: {str(n): m for n, m in v.items()} for k, v in results.items()},
        "checkpoint_metadata": meta,
    }
    (args.out / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
    title = args.title or f"U-HMR evaluation of {args.checkpoint.name}"
    if args.oracle:
        title += f" (diagnostic: ground-truth {args.oracle} substituted)"
    label = REFINED_LABELS.get(args.refine, "")
    report = markdown_report(results, title, label)
    (args.out / "report.md").write_text(report)
    plot_views(results, args.out / "views.png", title, label)
    logger.info("wrote %s, metrics.json and views.png\n%s", args.out / "report.md", report)
    return 0
