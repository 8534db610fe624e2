"""Bodies cut by the frame: close-up views against the same samples seen whole.

Two sets rendered with full images from the same seed (the same bodies, poses and camera
azimuths): one with a close-up rig (`RigConfig.visible_height`, e.g.
`configs/rig_closeup.json`: the image's bottom edge cuts the body 0.45-0.75 of its standing
height below the crown), one with the same rig whole. For every view count n, each sample
contributes the first n views of `uhmr eval`'s fixed random order
(`model.evaluation.evaluate.eval_plans`), and those full images go through the service's
default path: `Predictor.prepare` with no box (BlazePose finds the person; the crop follows its
whole-body box, grey beyond the image) and refinement to BlazePose's keypoints (points outside
the image not fitted), then `Predictor.run`.

Per set, view count and estimate (the network's own, kept in `network_estimate`, and the
refined one): MPJPE over all 17 H36M joints and over the visible ones (inside the image:
``joints_vis``), pelvis-aligned, in each view's camera frame; the body's standing height (the
estimated betas in the rest pose) against the same sample's estimate on the whole set and
against the truth; how often a view is flagged ``truncated`` where the body is cut (a joint
outside the image) and where it is not; and how many people the detector reported.

``--no-complete-legs`` starts the fit from the network's legs where no keypoint sees them
(what the Predictor did before; now: the prior's mean legs, `KeypointStage.complete_legs`).
``--crop clipped`` crops the clipped person box instead (what the Predictor did before), and
``--fill`` pads the crop beyond the image with another grey level (0: black, as before) than
the Predictor's `model.data.crop.PAD_VALUE`: inference-side levers.

    nice .venv/bin/python bench/truncation.py --cut data/cut_full \
        --whole data/whole_full --out bench/results/truncation.md
"""

import argparse
import dataclasses
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import cpu_name  # noqa: E402
from model.config import EvalConfig  # noqa: E402
from model.data.shards import ShardReader  # noqa: E402
from model.evaluation.evaluate import eval_plans  # noqa: E402
from model.evaluation.metrics import joint_errors_mm  # noqa: E402
from model.geometry.rotation import axis_angle_to_matrix  # noqa: E402
from model.inference import ModelSpec, Predictor  # noqa: E402
from model.inference import predictor as predictor_module  # noqa: E402

logger = logging.getLogger("bench.truncation")
ESTIMATES = ("network", "refined")
# what --save keeps per view instance: the estimates (axis-angle) and the truth
SAVED = [f"{e}_{k}" for e in ESTIMATES for k in ("betas", "pose_aa", "orient_aa")] + [
    "request", "joints3d", "gt_global_orient", "gt_betas", "gt_body_pose"]
PARTS = {"legs": [1, 2, 3, 4, 5, 6], "trunk, head": [0, 7, 8, 9, 10],
         "arms": [11, 12, 13, 14, 15, 16]}  # H36M-17 indices


def standing_height(body: Any, betas: torch.Tensor) -> torch.Tensor:
    """(B,) the rest-pose height (top vertex - bottom vertex) of bodies with `betas` (B, 10)."""
    b = betas.shape[0]
    eye = torch.eye(3, dtype=torch.float32)
    with torch.inference_mode():
        out = body(betas.float(), eye.expand(b, 23, 3, 3), eye.expand(b, 3, 3), None)
    y = out.vertices[..., 1]
    return y.amax(dim=-1) - y.amin(dim=-1)


def joints_in_views(body: Any, betas: np.ndarray, body_pose_aa: np.ndarray,
                    orient_aa: np.ndarray) -> torch.Tensor:
    """(V, 17, 3) H36M joints of one body posed with each view's root orientation."""
    v = orient_aa.shape[0]
    pose = axis_angle_to_matrix(torch.as_tensor(body_pose_aa, dtype=torch.float32))
    orient = axis_angle_to_matrix(torch.as_tensor(orient_aa, dtype=torch.float32))
    with torch.inference_mode():
        out = body(torch.as_tensor(betas, dtype=torch.float32).expand(v, -1),
                   pose.expand(v, 23, 3, 3), orient, None)
    return out.h36m_joints.double()


def run_set(predictor: Predictor, path: str, views: list[int], seed: int,
            max_samples: int | None) -> dict[int, dict[str, Any]]:
    """Per view count: per-view-instance errors (N, 17), visibility, heights, flags."""
    reader = ShardReader(path)
    counts = reader.view_counts[:max_samples]
    body = predictor.body
    results: dict[int, dict[str, Any]] = {}
    for n in views:
        rows: dict[str, Any] = {f"{e}_{k}": [] for e in ESTIMATES for k in ("err", "height")}
        rows |= {"vis": [], "gt_height": [], "truncated": [], "cut": [], "people": [],
                 "reason": []}
        saved: dict[str, list[np.ndarray]] = {k: [] for k in SAVED}
        for plan in eval_plans(counts, n, seed):
            stored = reader.load(plan.index, list(plan.views), full_images=True)
            rec = predictor.run([predictor.prepare(stored.full_images, refine=True)])[0]
            net = rec.network_estimate
            assert net is not None and rec.refinement is not None
            estimates = {
                "network": (net.betas, net.body_pose_aa, net.global_orient_aa),
                "refined": (rec.betas, rec.body_pose_aa,
                            np.stack([v.global_orient_aa for v in rec.views]))}
            gt = torch.as_tensor(stored.arrays["joints3d"], dtype=torch.float64)
            for name, (betas, pose, orient) in estimates.items():
                joints = joints_in_views(body, betas, pose, orient)
                rows[f"{name}_err"].append(joint_errors_mm(joints, gt))
                rows[f"{name}_height"].append(standing_height(body, torch.as_tensor(
                    betas, dtype=torch.float32)[None]))
            vis = torch.as_tensor(stored.arrays["joints_vis"])
            rows["vis"].append(vis)
            rows["gt_height"].append(standing_height(body, torch.as_tensor(
                stored.arrays["betas"])[None]))
            rows["truncated"] += [v.truncated for v in rec.views]
            rows["cut"] += [bool((vis[j] < 0.5).any()) for j in range(n)]
            rows["people"] += [v.people_detected for v in rec.views]
            rows["reason"] += [v.reason for v in rec.refinement.views]
            for name, (betas, pose, orient) in estimates.items():
                saved[f"{name}_betas"].append(np.repeat(np.asarray(betas)[None], n, axis=0))
                saved[f"{name}_pose_aa"].append(np.repeat(np.asarray(pose)[None], n, axis=0))
                saved[f"{name}_orient_aa"].append(np.asarray(orient).reshape(n, 3))
            saved["request"].append(np.full(n, plan.index))
            saved["joints3d"].append(stored.arrays["joints3d"])
            saved["gt_global_orient"].append(stored.arrays["global_orient"])
            for k in ("betas", "body_pose"):
                saved[f"gt_{k}"].append(np.repeat(stored.arrays[k][None], n, axis=0))
        results[n] = {k: torch.cat(v) if isinstance(v[0], torch.Tensor) else np.asarray(v)
                      for k, v in rows.items()}
        results[n]["saved"] = {k: np.concatenate(v) for k, v in saved.items()}
        logger.info("%s, %d views: %d samples", path, n, len(results[n]["gt_height"]))
    return results


def root_error_deg(saved: dict[str, np.ndarray], estimate: str) -> torch.Tensor:
    """(N, 3) the estimate's root orientation error per view instance, degrees: the
    axis-angle of R_est R_gt^T in the camera's axes (x right: pitch, y down: yaw, z forwards:
    roll)."""
    from model.geometry.rotation import matrix_to_axis_angle

    est = axis_angle_to_matrix(torch.as_tensor(saved[f"{estimate}_orient_aa"],
                                               dtype=torch.float64))
    gt = torch.as_tensor(saved["gt_global_orient"], dtype=torch.float64)
    return torch.rad2deg(matrix_to_axis_angle(est @ gt.transpose(-1, -2)))


def root_rows(cut: dict[int, dict[str, Any]], whole: dict[int, dict[str, Any]],
              views: list[int]) -> list[str]:
    """The root orientation's error by set, view count and estimate."""
    lines = ["", "Root orientation error per view instance (degrees; R_est R_gt^T as axis-angle "
             "in the camera's axes: x pitch, y yaw, z roll):", "",
             "| views | set | estimate | angle, median | pitch: mean (signed) / median abs "
             "| yaw: median abs | roll: median abs |", "|---:|---|---|---:|---:|---:|---:|"]
    for n in views:
        for name, res in (("whole", whole[n]), ("cut", cut[n])):
            for e in ESTIMATES:
                d = root_error_deg(res["saved"], e)
                lines.append(
                    f"| {n} | {name} | {e} | {float(d.norm(dim=-1).median()):.1f} | "
                    f"{float(d[:, 0].mean()):+.1f} / {float(d[:, 0].abs().median()):.1f} | "
                    f"{float(d[:, 1].abs().median()):.1f} | {float(d[:, 2].abs().median()):.1f} |")
    return lines


def mpjpe(err: torch.Tensor, weight: torch.Tensor | None = None) -> float:
    w = torch.ones_like(err) if weight is None else weight.double()
    return float((err * w).sum() / w.sum())


def report(cut: dict[int, dict[str, Any]], whole: dict[int, dict[str, Any]],
           args: argparse.Namespace, seconds: float) -> str:
    network = ("The demo network (`model/assets/uhmr_demo.safetensors`)"
               if args.checkpoint is None else f"`{args.checkpoint}`")
    lines = [
        "# Bodies cut by the frame (close-ups) against the same samples whole",
        "",
        f"Machine: {cpu_name()}, torch {torch.__version__}, {torch.get_num_threads()} "
        f"thread(s), under `nice`, shared with other jobs (load average "
        f"{args.load[0]:.1f} / {args.load[1]:.1f} / {args.load[2]:.1f} at the start); "
        f"{seconds:.0f} s in all.",
        "",
        f"Command: `python bench/truncation.py --cut {args.cut} --whole {args.whole} "
        f"--views {' '.join(map(str, args.views))} --crop {args.crop}"
        f"{'' if args.fill is None else f' --fill {args.fill}'}"
        f"{'' if args.max_samples is None else f' --max-samples {args.max_samples}'}"
        f"{'' if args.checkpoint is None else f' --checkpoint {args.checkpoint}'}"
        f"{' --no-complete-legs' if args.no_complete_legs else ''}"
        f"{'' if args.refine_config is None else f' --refine-config {args.refine_config!r}'} "
        f"--out {args.out}`",
        "",
        f"{network} through the service's default path on the full images (BlazePose, no "
        "box, `refine=keypoints`).",
        "",
        "| views | set | estimate | MPJPE all 17 (mm) | MPJPE visible (mm) | visible joints "
        "| all 17 vs whole | legs / trunk, head / arms (mm) "
        "| height vs whole: median / within 10% | height vs truth: median |",
        "|---:|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for n in args.views:
        for name, res in (("whole", whole[n]), ("cut", cut[n])):
            for e in ESTIMATES:
                err, vis = res[f"{e}_err"], res["vis"]
                ratio = mpjpe(err) / mpjpe(whole[n][f"{e}_err"])
                h = res[f"{e}_height"]
                rel = (h / whole[n][f"{e}_height"] - 1.0).abs()
                truth = (h / res["gt_height"] - 1.0).abs()
                within = 100 * float((rel <= 0.1).double().mean())
                parts = " / ".join(f"{mpjpe(err[:, j]):.0f}" for j in PARTS.values())
                lines.append(
                    f"| {n} | {name} | {e} | {mpjpe(err):.1f} | {mpjpe(err, vis):.1f} | "
                    f"{100 * float(vis.mean()):.0f}% | {ratio:.2f} | {parts} | "
                    f"{100 * float(rel.median()):.1f}% / {within:.0f}% | "
                    f"{100 * float(truth.median()):.1f}% |")
    lines += root_rows(cut, whole, args.views)
    lines += ["", "`truncated` flag (per view instance, 1 view; cut = a joint outside the image):",
              "", "| set | views cut | flagged where cut | flagged where not cut |",
              "|---|---:|---:|---:|"]
    n = min(args.views)
    for name, res in (("whole", whole[n]), ("cut", cut[n])):
        flag, truth = res["truncated"], res["cut"]

        def pct(mask: np.ndarray, flag: np.ndarray = flag) -> str:
            return f"{100 * flag[mask].mean():.0f}% of {mask.sum()}" if mask.any() else "-"

        lines.append(f"| {name} | {100 * truth.mean():.0f}% | {pct(truth)} | {pct(~truth)} |")
    lines += ["", "People detected per view (1 view) and the refinement's view reasons:", ""]
    for name, res in (("whole", whole[n]), ("cut", cut[n])):
        people = {str(k): int(v) for k, v in zip(*np.unique(
            [str(p) for p in res["people"]], return_counts=True), strict=True)}
        reasons = {str(k): int(v) for k, v in zip(*np.unique(
            res["reason"], return_counts=True), strict=True)}
        lines.append(f"- {name}: people {people}; reasons {reasons}")
    return "\n".join(lines) + "\n"


def save(path: Path, sets: dict[str, dict[int, dict[str, Any]]]) -> None:
    """Write every set's per-view estimates, truth, errors and visibility to `path` (.npz):
    keys ``{set}_{views}_{name}``."""
    arrays: dict[str, np.ndarray] = {}
    for name, results in sets.items():
        for n, res in results.items():
            prefix = f"{name}_{n}_"
            arrays |= {prefix + k: v for k, v in res["saved"].items()}
            arrays |= {prefix + k: np.asarray(res[k]) for k in (
                "network_err", "refined_err", "vis")}
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


def levers(crop: str, fill: int | None) -> None:
    """Swap the Predictor's crop box or padding for this process (inference-side levers)."""
    if crop == "clipped":
        locate = predictor_module.locate_person

        def clipped(*args: Any, **kwargs: Any) -> Any:
            found = locate(*args, **kwargs)
            return dataclasses.replace(found, crop_box=found.box)

        predictor_module.locate_person = clipped
    if fill is not None:  # crop_view passes its padding as the third argument
        crop = predictor_module.crop_image
        predictor_module.crop_image = lambda image, transform, _pad=0: crop(image, transform, fill)


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cut", required=True, help="the close-up set (with full images)")
    parser.add_argument("--whole", required=True, help="the same rig and seed, whole bodies")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="our checkpoint (.safetensors); default: the demo network")
    parser.add_argument("--views", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--max-samples", type=int, default=None)
    parser.add_argument("--crop", choices=("whole", "clipped"), default="whole",
                        help="the crop box of a detected person: its whole body (the "
                             "Predictor's) or the box clipped to the image")
    parser.add_argument("--fill", type=int, default=None,
                        help="grey level beyond the image (default: the Predictor's PAD_VALUE)")
    parser.add_argument("--no-complete-legs", action="store_true",
                        help="start the fit from the network's legs where no keypoint sees them "
                             "(before the prior's mean legs)")
    parser.add_argument("--refine-config", default=None, metavar="JSON",
                        help="overrides of the Predictor's fit settings (`RefineConfig` fields "
                             "over `detector_refine_config`), e.g. '{\"world_weight\": 0.01}'")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--save", type=Path, default=None,
                        help="also write the per-view estimates and errors here (.npz), for "
                             "bench/truncation_bounds.py")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    levers(args.crop, args.fill)
    if args.refine_config is not None:  # the Predictor reads its fit's settings from here
        import json

        import model.inference.refinement as refinement
        from model.config import from_dict
        from model.refine import RefineConfig

        chosen = from_dict(RefineConfig, {**dataclasses.asdict(refinement.detector_refine_config()),
                                          **json.loads(args.refine_config)})
        refinement.detector_refine_config = lambda: chosen
    args.load = os.getloadavg()
    started = time.perf_counter()
    predictor = Predictor.from_spec(ModelSpec(checkpoint=args.checkpoint, detector="blazepose"))
    if args.no_complete_legs and predictor.refiner is not None:
        predictor.refiner.complete_legs = False
    seed = EvalConfig().seed
    whole = run_set(predictor, args.whole, args.views, seed, args.max_samples)
    cut = run_set(predictor, args.cut, args.views, seed, args.max_samples)
    text = report(cut, whole, args, time.perf_counter() - started)
    if args.save is not None:
        save(args.save, {"cut": cut, "whole": whole})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    logger.info("wrote %s\n%s", args.out, text)


if __name__ == "__main__":
    main()
