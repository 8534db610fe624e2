"""Signals for `refinement.views[].consistent`: which view of a request shows another person.

For each data set and view count n (2, 3, 4 by default), every sample gives two requests of its
first n views (`model.evaluation.evaluate.eval_plans`, seed 0): one of that person alone and
one whose last view is replaced by the same view of sample ``i + offset`` (another person in
another pose: the image, so the network sees him, and BlazePose's keypoints, so the fit does;
as `bench/refine_detector.py --other-person`). BlazePose reads every view once, cached on disk
(``--cache``, the pickle of `bench/refine_detector.py`). Each request then runs the network and
the Predictor's refinement (`DetectorKeypointRefiner`, `detector_refine_config`), and for every
view the fit judged (fitted views of requests with at least 2 of them) these signals are kept:

- ``joint_*``: the shared fit's residuals of the view (before anything is left out);
- ``loo*_*``: leave-one-out (`model.refine.consistency.leave_one_out`), variants named by
  their body / camera steps (``loo22``: the Predictor's);
- ``self4_*``: the view fitted alone, body and camera, 4 steps from the shared fit
  (`fit_alone`): how well any body explains its keypoints;
- ``sv_*``: the network's single-view estimate of the view (a forward of the view alone)
  against the fused body (``fused``), the view's held-out body (``loo``) and the other views'
  single-view estimates (``others``, the median): PA-MPJPE (mm) of the H36M-17 joints, and
  the betas' distance;
- ``flag``: the Predictor's `consistent` as it stands;
- ``kp_score`` / ``kp_detector_score``: BlazePose's pose and person scores of the view (the
  check's evidence with ``sv_fused_pa``, `model.refine.consistency.threshold_scale`);
- ``gt_other_pa``: PA-MPJPE (mm) of the true pose seen in the view against the request's
  first view's (0 for the same person); ``kp_error`` / ``kp_swapped``: BlazePose's points
  against the true joints (px at 256) and whether they swap sides (`DetectorKeypointRefiner`).

Residual statistics are over the view's confident points, in units of the view's size:
``q50``, ``q75``, ``q90`` quantiles and ``capmean`` (the mean of min(e, 0.2)); ``*_e`` keep
every point's residual (None: not weighted).
`bench/consistency_report.py` turns the rows into the tables of
`bench/results/consistency.md`.

    nice .venv/bin/python bench/consistency.py --data a=data/synth/cons_a \\
        --out bench/results/consistency/rows_a.json
"""

import argparse
import dataclasses
import json
import logging
import math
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
from model.data.collate import collate_multiview  # noqa: E402
from model.evaluation.evaluate import eval_plans  # noqa: E402
from model.evaluation.metrics import pa_joint_errors_mm  # noqa: E402
from model.evaluation.refinement import DetectorKeypointRefiner  # noqa: E402
from model.refine.consistency import HeldOut, leave_one_out, one_view, problem_rows  # noqa: E402
from model.refine.objective import Objective  # noqa: E402
from model.refine.residuals import NUM_BODY_PARAMS, NUM_VIEW_PARAMS, State  # noqa: E402
from model.refine.so3 import rotvec_to_matrix  # noqa: E402
from model.refine.solver import levenberg_marquardt  # noqa: E402
from model.training.builders import build_body, load_model, open_dataset  # noqa: E402
from model.training.sampling import ViewPlan, load_views, view_counts_of  # noqa: E402

logger = logging.getLogger("bench.consistency")
CHECKPOINT = ROOT / "model" / "assets" / "uhmr_demo.safetensors"
PER_VIEW = ("images", "boxes", "crop_matrix", "image_size", "gt_global_orient", "gt_joints3d",
            "gt_joints2d", "joints_vis")
# leave-one-out variants: name -> (body sigmas, camera sigmas); loo22 is the Predictor's
VARIANTS: dict[str, tuple[list[float], list[float]]] = {
    "loo22": ([0.03] * 2, [0.03] * 2),
    "loo24": ([0.03] * 2, [0.03] * 4),
    "loo44": ([0.03] * 4, [0.03] * 4),
}
CAPTURED: list[dict[str, Any]] = []


def fit_alone(objective: Objective, state: State, judged: torch.Tensor,
              sigmas: Sequence[float], damping: float, max_step_rad: float) -> HeldOut:
    """Each `judged` (B, V) view fitted on its own: the body and the view's camera to that
    view's points alone, from `state`, one step per robust scale of `sigmas`: how well any
    body explains the view's keypoints (the floor its held-out residual is compared with)."""
    request, view = judged.nonzero(as_tuple=True)  # (R,), (R,)
    rows = request.shape[0]
    r = torch.arange(rows)
    one = one_view(problem_rows(objective.problem, request), view)
    start = State(state.d_pose[request], state.betas[request],
                  state.d_rot[request, view][:, None], state.d_t[request, view][:, None])
    weight = objective.weight[request, view][:, None]  # (R, 1, K)
    alone = Objective(objective.points, objective.config, one, weight,
                      objective.betas0[request], (objective.limit_lo, objective.limit_hi))
    free = torch.ones(rows, NUM_BODY_PARAMS + NUM_VIEW_PARAMS, dtype=torch.bool)
    end = levenberg_marquardt(alone, start, free, list(sigmas),
                              torch.full((rows,), damping, dtype=torch.float64), max_step_rad)
    return HeldOut(request, view, end.e2[:, 0], weight[r, 0] if rows else weight[:, 0],
                   end.state)


def stats(e2: torch.Tensor, weighted: torch.Tensor) -> dict[str, float]:
    """Residual statistics of one view's points (K,) over its `weighted` ones."""
    e = e2[weighted].sqrt()
    if e.numel() == 0:
        return {}
    return {"q50": float(e.quantile(0.5)), "q75": float(e.quantile(0.75)),
            "q90": float(e.quantile(0.9)), "capmean": float(e.clamp_max(0.2).mean())}


def capture(sides: Any) -> Any:
    """A stand-in for `model.refine.fit.leave_out_inconsistent` that keeps, per call, the
    shared fit's residuals and every leave-one-out variant, then runs the original."""
    import model.refine.fit as fit
    from model.refine import consistency

    original = consistency.leave_out_inconsistent

    def wrapped(objective: Any, steps: Any, fitted: torch.Tensor, free: torch.Tensor,
                cfg: Any, sides: Any = None, scale: Any = None) -> Any:
        b, v = fitted.shape
        judged = fitted & (fitted.sum(dim=1, keepdim=True) >= 2)
        got: dict[str, Any] = {"fit": fitted.clone(), "judged": judged,
                               "joint_e2": steps.e2, "weight": objective.weight > 0}
        for name, (body_s, cam_s) in VARIANTS.items():
            start = time.perf_counter()
            held = leave_one_out(objective, steps.state, judged, free, body_s, cam_s,
                                 cfg.damping, cfg.max_step_rad, sides)
            pose = objective.problem.pose0[held.request] @ rotvec_to_matrix(held.state.d_pose)
            got[name] = {"request": held.request, "view": held.view, "e2": held.e2,
                         "weight": held.weight > 0, "betas": held.state.betas, "pose": pose,
                         "ms": 1000 * (time.perf_counter() - start)}
        for name, its in (("self4", 4),):
            start = time.perf_counter()
            held = fit_alone(objective, steps.state, judged, [0.03] * its, cfg.damping,
                             cfg.max_step_rad)
            got[name] = {"request": held.request, "view": held.view, "e2": held.e2,
                         "weight": held.weight > 0, "ms": 1000 * (time.perf_counter() - start)}
        CAPTURED.append(got)
        return original(objective, steps, fitted, free, cfg, sides, scale)

    fit.leave_out_inconsistent = wrapped  # type: ignore[assignment]


def body_joints(body: Any, betas: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """(N, 17, 3) H36M joints of bodies (N, 10), (N, 23, 3, 3) with no root turn."""
    eye = torch.eye(3, dtype=betas.dtype).expand(betas.shape[0], 3, 3)
    return body.joints(betas.float(), pose.float(), eye.float()).h36m_joints


def pa_mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return pa_joint_errors_mm(a, b).mean(dim=-1)


def single_views(model: Any, body: Any, dataset: Any, order: dict[int, list[int]]
                 ) -> dict[tuple[int, int], tuple[torch.Tensor, torch.Tensor]]:
    """The network's single-view estimate (betas (10,), H36M joints (17, 3)) of every view."""
    keys = [(i, v) for i, views in order.items() for v in views]
    out: dict[tuple[int, int], tuple[torch.Tensor, torch.Tensor]] = {}
    for s in range(0, len(keys), 64):
        chunk = keys[s:s + 64]
        batch = collate_multiview([load_views(dataset, i, [v]) for i, v in chunk])
        with torch.no_grad():
            est = model(batch.images, batch.view_mask)
            joints = body_joints(body, est.betas, est.body_pose)
        for n, key in enumerate(chunk):
            out[key] = (est.betas[n], joints[n])
    return out


def swapped_sample(dataset: Any, index: int, views: Sequence[int], other: tuple[int, int] | None
                   ) -> Any:
    sample = load_views(dataset, index, views)
    if other is None:
        return sample
    theirs = load_views(dataset, other[0], [other[1]])
    return dataclasses.replace(sample, **{
        f: torch.cat([getattr(sample, f)[:-1], getattr(theirs, f)]) for f in PER_VIEW})


def true_keypoints(path: str, body: Any, noise_px: float, seed: int = 0) -> dict[Any, Any]:
    """An oracle in place of BlazePose: every view's joint-map points projected from the
    true mesh (`model.keypoints.joint_map`, full-image pixels), Gaussian noise of `noise_px`
    at a 256 px crop, each point confident (presence 0 outside the image)."""
    import numpy as np

    from model.data.shards import ShardReader
    from model.inference.outputs import ViewKeypoints
    from model.keypoints.build_joint_map import project
    from model.keypoints.joint_map import load_joint_map

    jm = load_joint_map(num_vertices=int(body.num_vertices))
    rows, points = jm.regressor.double().numpy(), list(jm.indices)
    rng = np.random.default_rng(seed)
    reader = ShardReader(path)
    found: dict[Any, Any] = {}
    for i in range(len(reader)):
        a = reader.load(i, None).arrays
        for v in range(a["cam_t"].shape[0]):
            with torch.inference_mode():
                mesh = body(torch.from_numpy(a["betas"])[None],
                            torch.from_numpy(a["body_pose"])[None],
                            torch.from_numpy(a["global_orient"][v])[None], None).vertices[0]
            uv = project(a["k"][v].astype(np.float64),
                         rows @ (mesh.double().numpy() + a["cam_t"][v].astype(np.float64)))
            uv = uv + rng.normal(0.0, noise_px * float(a["crop_side"][v]) / 256, uv.shape)
            w, h = (int(x) for x in a["image_size"][v])
            xy, vis, inside = np.zeros((33, 2)), np.zeros(33), np.zeros(33)
            xy[points], vis[points] = uv, 0.99
            inside[points] = 0.99 * ((uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0)
                                     & (uv[:, 1] < h))
            found[(i, v)] = ViewKeypoints(points=xy, visibility=vis, presence=inside, score=1.0,
                                          detector_score=None)
    return found


def run_set(name: str, path: str, views: Sequence[int], offset: int, cache: Path,
            max_samples: int, truth_px: float | None = None) -> list[dict[str, Any]]:
    """Every request of the set, two per sample and view count; one row per judged view.
    `truth_px`: the true keypoints with that noise instead of BlazePose's (`true_keypoints`;
    the pitch correction, made for BlazePose's bias, off)."""
    from model.inference.detection import build_detectors
    from model.inference.refinement import detector_refine_config

    model, _ = load_model(CHECKPOINT)
    model.eval()
    body = build_body("")
    dataset = open_dataset(path, model.config.image_size)
    images = open_dataset(path)
    _, detector = build_detectors("blazepose")
    assert detector is not None
    config = detector_refine_config()
    if truth_px is not None:
        config = dataclasses.replace(config, keypoint_correction=0.0)
    refiner = DetectorKeypointRefiner(body, detector, dataset, images, config, network=model)
    if truth_px is not None:
        refiner.cache = true_keypoints(path, body, truth_px)
    else:
        refiner.cache = pickle.loads(cache.read_bytes()) if cache.is_file() else {}
    capture(refiner.stage.refiner.sides)
    counts = view_counts_of(dataset)[:max_samples or None]
    order = {p.index: list(p.views) for p in eval_plans(counts, max(views), 0)}
    n_samples = len(counts)
    single = single_views(model, body, dataset, order)
    detect = refiner.detect
    rows: list[dict[str, Any]] = []
    for n in views:
        for kind in ("clean", "mixed"):
            reqs = []
            for i, vs in order.items():
                o = (i + offset) % n_samples
                other = (o, order[o][n - 1]) if kind == "mixed" else None
                reqs.append((i, vs[:n], other))
            for s in range(0, len(reqs), 16):
                rows += _chunk(name, n, kind, reqs[s:s + 16], model, body, dataset, refiner,
                               detect, single, counts)
            logger.info("%s %d views %s: %d rows", name, n, kind, len(rows))
    if truth_px is None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_bytes(pickle.dumps(refiner.cache))
    return rows


def _chunk(name: str, n: int, kind: str, reqs: list[Any], model: Any, body: Any, dataset: Any,
           refiner: Any, detect: Any, single: Any, counts: Sequence[int]
           ) -> list[dict[str, Any]]:
    swaps = {i: other for i, _, other in reqs if other is not None}

    def swapped(index: int, vs: Sequence[int]) -> list[Any]:
        found = detect(index, vs)
        if index in swaps:
            found[-1] = detect(*swaps[index][:1], [swaps[index][1]])[0]
        return found

    batch = collate_multiview([swapped_sample(dataset, i, vs, o) for i, vs, o in reqs])
    with torch.no_grad():
        out = model(batch.images, batch.view_mask)
    refiner.detect = swapped
    seen = [swapped(i, vs) for i, vs, _ in reqs]
    plans = [ViewPlan(index=i, views=tuple(vs)) for i, vs, _ in reqs]
    ref = refiner(plans, counts, batch, out)
    got = CAPTURED.pop()
    fused = body_joints(body, out.betas, out.body_pose)
    refined = body_joints(body, ref.betas, ref.body_pose)
    held = {name_: {(int(r), int(j)): k for k, (r, j) in
                    enumerate(zip(got[name_]["request"], got[name_]["view"], strict=True))}
            for name_ in (*VARIANTS, "self4")}
    loo_joints = body_joints(body, got["loo44"]["betas"], got["loo44"]["pose"])
    rows = []
    for b, (i, vs, other) in enumerate(reqs):
        keys = [(i, v) for v in vs]
        if other is not None:
            keys[-1] = other
        for j in range(n):
            if not bool(got["judged"][b, j]):
                continue
            betas_j, joints_j = single[keys[j]]
            row: dict[str, Any] = {"set": name, "n": n, "kind": kind, "sample": i, "view": j,
                                   "other": other is not None and j == n - 1,
                                   "flag": bool(ref.consistent[b, j] == 1.0)}
            for k, val in stats(got["joint_e2"][b, j], got["weight"][b, j]).items():
                row[f"joint_{k}"] = val
            for vname in (*VARIANTS, "self4"):
                r = held[vname][(b, j)]
                g = got[vname]
                for k, val in stats(g["e2"][r], g["weight"][r]).items():
                    row[f"{vname}_{k}"] = val
                row[f"{vname}_ms"] = g["ms"]
                row[f"{vname}_e"] = _points(g["e2"][r], g["weight"][r])
            row["joint_e"] = _points(got["joint_e2"][b, j], got["weight"][b, j])
            r = held["loo44"][(b, j)]
            others = [single[keys[k]] for k in range(n) if k != j]
            row["sv_fused_pa"] = float(pa_mm(joints_j[None], fused[b][None])[0])
            row["sv_refined_pa"] = float(pa_mm(joints_j[None], refined[b][None])[0])
            row["sv_loo_pa"] = float(pa_mm(joints_j[None], loo_joints[r][None])[0])
            row["sv_others_pa"] = float(torch.stack(
                [pa_mm(joints_j[None], o[1][None])[0] for o in others]).median())
            row["sv_fused_betas"] = float((betas_j - out.betas[b]).norm())
            row["sv_loo_betas"] = float((betas_j - got["loo44"]["betas"][r].float()).norm())
            row["sv_others_betas"] = float(torch.stack(
                [(betas_j - o[0]).norm() for o in others]).median())
            kp = seen[b][j]  # BlazePose's scores, the check's evidence beside sv_fused_pa
            row["kp_score"] = math.nan if kp is None else float(kp.score)
            row["kp_detector_score"] = (math.nan if kp is None or kp.detector_score is None
                                        else float(kp.detector_score))
            row["gt_other_pa"] = float(pa_mm(batch.gt_joints3d[b, j][None],
                                             batch.gt_joints3d[b, 0][None])[0])
            for key, field in (("kp_error", "keypoint_error_px"), ("kp_swapped",
                                                                  "keypoint_swapped")):
                val = getattr(ref, field)
                row[key] = float(val[b, j]) if val is not None else math.nan
            rows.append(row)
    return rows


def _points(e2: torch.Tensor, weighted: torch.Tensor) -> list[float | None]:
    """A view's residuals (K,) as a list, None at the points not weighted."""
    return [float(x) if bool(w) else None for x, w in zip(e2.sqrt(), weighted, strict=True)]


def time_single_views(path: str, requests: int, views: int) -> dict[str, float]:
    """Median ms of the network on `requests` requests of `views` views, one at a time: the
    whole forward, its head alone (the backbone's features given), the head on each view
    alone (the single-view estimates, batched as `views` requests of one view), and, side by
    side on each request, the plain forward against the Predictor's forward with each view's
    disagreement (`model.inference.disagreement`: the single-view heads, the bodies' joints
    and their Procrustes)."""
    import statistics

    from model.inference.disagreement import forward_with_disagreement

    model, _ = load_model(CHECKPOINT)
    model.eval()
    body = build_body("")
    dataset = open_dataset(path, model.config.image_size)
    times: dict[str, list[float]] = {"forward_ms": [], "head_ms": [], "single_heads_ms": [],
                                     "plain_forward_ms": [], "with_disagreement_ms": []}
    with torch.no_grad():
        for i in range(requests):
            batch = collate_multiview([load_views(dataset, i, list(range(views)))])
            start = time.perf_counter()
            model(batch.images, batch.view_mask)
            times["plain_forward_ms"].append(1000 * (time.perf_counter() - start))
            start = time.perf_counter()
            forward_with_disagreement(model, batch.images, batch.view_mask, body)
            times["with_disagreement_ms"].append(1000 * (time.perf_counter() - start))
            start = time.perf_counter()
            feats = model.features(batch.images, batch.view_mask)
            model.decode(feats, batch.view_mask)
            mid = time.perf_counter()
            model.decode(feats, batch.view_mask)
            head = time.perf_counter()
            model.decode(feats[0][:, None], batch.view_mask[0][:, None])
            end = time.perf_counter()
            times["forward_ms"].append(1000 * (mid - start))
            times["head_ms"].append(1000 * (head - mid))
            times["single_heads_ms"].append(1000 * (end - head))
    return {k: statistics.median(v) for k, v in times.items()}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", action="append", required=True, metavar="NAME=DIR")
    parser.add_argument("--views", type=int, nargs="+", default=[2, 3, 4])
    parser.add_argument("--offset", type=int, default=7, help="the other person: sample i + P")
    parser.add_argument("--cache", type=Path, default=ROOT / "data" / "keypoint_cache")
    parser.add_argument("--max-samples", type=int, default=0)
    parser.add_argument("--true-keypoints", type=float, default=None, metavar="PX",
                        help="an oracle: the true keypoints with Gaussian noise of PX at a 256 "
                             "px crop instead of BlazePose's")
    parser.add_argument("--timing", type=int, default=0, metavar="N",
                        help="only time the network's forward and single-view heads on N "
                             "requests of --timing-views views of the first --data")
    parser.add_argument("--timing-views", type=int, default=4)
    parser.add_argument("--out", type=Path, required=True, help="rows .json")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    torch.set_num_threads(1)
    if args.timing:
        timing = time_single_views(args.data[0].partition("=")[2], args.timing,
                                   args.timing_views)
        meta = {"cpu": cpu_name(), "torch": torch.__version__, "threads": 1,
                "argv": list(argv or sys.argv[1:])}
        args.out.write_text(json.dumps({"meta": meta, "timing": timing}, indent=1) + "\n")
        print(json.dumps(timing, indent=1))
        return 0
    rows = []
    for spec in args.data:
        name, _, path = spec.partition("=")
        rows += run_set(name, path, args.views, args.offset, args.cache / f"{name}.pkl",
                        args.max_samples, args.true_keypoints)
    meta = {"cpu": cpu_name(), "torch": torch.__version__, "argv": list(argv or sys.argv[1:])}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "rows": rows}) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
