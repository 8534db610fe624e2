"""Fit `assets/pitch_correction.npz`: BlazePose's shift from the body's points, by camera pitch.

    uhmr synth --config configs/synth_demo.json --num-samples 240 --views 6 6 --seed 2911 \\
        --rig bench/results/refinement/rigs/pitchfit.json --out data/synth/pitchfit
    python -m model.keypoints.build_pitch_correction data/synth/pitchfit \\
        --cache data/keypoint_cache/pitchfit.pkl

BlazePose reads every view as `uhmr eval --refine detector` does (the stored crop, upscaled to
256 px, no box: `DetectorKeypointRefiner.detect`; its points cached in ``--cache``). The target
of each joint-map point is its row of the joint map applied to the true mesh in the view's
camera, projected with the view's K. The residual (target - BlazePose), in units of the view's
crop side and in the body-aligned image frame of the TRUE root orientation
(`pitch_correction.image_frame`), is regressed per point and component on
`pitch_correction.features` by ridge regression, in two rounds (residuals above
max(3 x median, 0.05) dropped: swaps and misses). Only confident points (visibility x presence
>= 0.3) count. 5-fold cross-validation over samples gives each point's held-out error before and
after, per band of the camera's height ``t``; the final coefficients are refitted on all.
"""

from __future__ import annotations

import argparse
import logging
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.keypoints.pitch_correction import (
    PITCH_CORRECTION_PATH,
    image_frame,
    point_features,
    relative_points,
    torso_rows,
)

logger = logging.getLogger(__name__)
RIDGE = 1e-3  # ridge penalty per sample on the (centred) coefficients, not the intercept
MIN_CONFIDENCE = 0.3
CROP_PX = 256.0
BANDS = (-1.0, 0.2, 0.45, 0.7, 1.01)  # bands of t for the report


def collect(root: str | Path, cache: Path | None) -> dict[str, np.ndarray]:
    """Per view: BlazePose's joint-map points, confidences, targets (full-image px), the crop
    side, the true root orientation in the camera and the sample index."""
    from model.body.smpl import load_default_body
    from model.data.shards import ShardReader
    from model.evaluation.refinement import DetectorKeypointRefiner
    from model.keypoints.blazepose import BlazePose
    from model.keypoints.joint_map import load_joint_map
    from model.training.builders import open_dataset

    body = load_default_body()
    jm = load_joint_map(num_vertices=int(body.v_template.shape[0]))
    reg = jm.regressor.double().numpy()
    idx = np.asarray(jm.indices)
    reader = ShardReader(root)
    images = open_dataset(str(root))
    reader_detect = DetectorKeypointRefiner(body, BlazePose(), images, images)
    if cache is not None and cache.is_file():
        reader_detect.cache = pickle.loads(cache.read_bytes())
    out: dict[str, list[Any]] = {k: [] for k in ("sample", "points", "confidence", "target",
                                                 "size", "orient")}
    for i in range(len(reader)):
        a = reader.load(i, None).arrays
        seen = reader_detect.detect(i, list(range(len(a["k"]))))
        for v, kp in enumerate(seen):
            if kp is None:
                continue
            with torch.inference_mode():
                verts = body(torch.from_numpy(a["betas"])[None],
                             torch.from_numpy(a["body_pose"])[None],
                             torch.from_numpy(a["global_orient"][v])[None], None).vertices[0]
            cam = verts.double().numpy() + a["cam_t"][v].astype(np.float64)
            uvw = (reg @ cam) @ a["k"][v].astype(np.float64).T
            out["sample"].append(i)
            out["points"].append(kp.points[idx])
            out["confidence"].append(kp.visibility[idx] * kp.presence[idx])
            out["target"].append(uvw[:, :2] / uvw[:, 2:])
            out["size"].append(float(a["crop_side"][v]))
            out["orient"].append(a["global_orient"][v].astype(np.float64))
    out["indices"] = list(idx)
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_bytes(pickle.dumps(reader_detect.cache))
    return {k: np.asarray(v) for k, v in out.items()}


def frame_residuals(data: dict[str, np.ndarray], relative: bool
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(N, K, 2) residuals (target - point) in (side, up) view sizes; (N, K, F) features."""
    go = torch.from_numpy(data["orient"])
    side_t, up_t = image_frame(go)
    side, up = side_t.numpy(), up_t.numpy()
    r = (data["target"] - data["points"]) / data["size"][:, None, None]
    y = np.stack([np.einsum("nkc,nc->nk", r, side), np.einsum("nkc,nc->nk", r, up)], axis=-1)
    rel = None
    if relative:
        rel = relative_points(torch.from_numpy(data["points"]),
                              torch.from_numpy(data["confidence"]), side_t, up_t,
                              torch.from_numpy(data["size"]),
                              torso_rows(tuple(int(i) for i in data["indices"])))
    phi = point_features(go, rel).numpy()
    return y, np.broadcast_to(phi, (*y.shape[:2], phi.shape[-1]))


def ridge(phi: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(F,) coefficients of y (n,) on phi (n, F), the intercept (column 0) not penalised."""
    mu, ym = phi[:, 1:].mean(axis=0), y.mean()
    x = phi[:, 1:] - mu
    w = np.linalg.solve(x.T @ x + RIDGE * len(y) * np.eye(x.shape[1]), x.T @ (y - ym))
    return np.concatenate([[ym - mu @ w], w])


def fit(y: np.ndarray, phi: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(K, 2, F) coefficients from residuals y (N, K, 2), features (N, K, F), usable ok (N, K)."""
    k = y.shape[1]
    coef = np.zeros((k, 2, phi.shape[-1]))
    for p in range(k):
        rows = ok[:, p]
        x = phi[rows, p]
        w = np.stack([ridge(x, y[rows, p, c]) for c in range(2)])
        res = np.linalg.norm(x @ w.T - y[rows, p], axis=1)
        keep = np.where(rows)[0][res <= max(3.0 * float(np.median(res)), 0.05)]
        coef[p] = np.stack([ridge(phi[keep, p], y[keep, p, c]) for c in range(2)])
    return coef


def build(data: dict[str, np.ndarray], relative: bool = False, folds: int = 5, seed: int = 0
          ) -> tuple[np.ndarray, str]:
    """Cross-validate and fit; returns (K, 2, F) coefficients and a Markdown report."""
    y, phi = frame_residuals(data, relative)
    ok = data["confidence"] >= MIN_CONFIDENCE
    samples = np.unique(data["sample"])
    fold_of = dict(zip(np.random.default_rng(seed).permutation(samples),
                       np.arange(len(samples)) % folds, strict=True))
    fold = np.array([fold_of[s] for s in data["sample"]])
    after = np.full(y.shape[:2], np.nan)
    for f in range(folds):
        coef = fit(y[fold != f], phi[fold != f], ok[fold != f])
        test = fold == f
        pred = np.einsum("kcf,nkf->nkc", coef, phi[test])
        after[test] = np.linalg.norm(y[test] - pred, axis=-1)
    before = np.linalg.norm(y, axis=-1)
    t = phi[:, 0, 1]
    lines = [f"{len(samples)} samples, {len(y)} views with BlazePose's points; median error "
             f"of the confident points to their targets, px at a {CROP_PX:.0f} px crop, "
             f"{folds}-fold cross-validated over samples:", "",
             "| camera height t = -u_z | views | before | after |", "|---|---:|---:|---:|"]
    for lo, hi in zip(BANDS[:-1], BANDS[1:], strict=True):
        band = (t >= lo) & (t < hi)
        m = ok & band[:, None]
        lines.append(f"| {lo:.2f} to {hi:.2f} | {int(band.sum())} | "
                     f"{CROP_PX * np.median(before[m]):.2f} | "
                     f"{CROP_PX * np.median(after[m]):.2f} |")
    lines.append(f"| all | {len(y)} | {CROP_PX * np.median(before[ok]):.2f} | "
                 f"{CROP_PX * np.median(after[ok]):.2f} |")
    return fit(y, phi, ok), "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("root", help="a synthetic dataset (uhmr synth)")
    parser.add_argument("--cache", type=Path, default=None, help="BlazePose's points (pickle)")
    parser.add_argument("--out", type=Path, default=PITCH_CORRECTION_PATH)
    parser.add_argument("--relative", action="store_true",
                        help="the shift also linear in each point's place from the centre")
    parser.add_argument("--data", type=Path, default=None,
                        help="an .npz of the collected views: read where it exists, else written")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    torch.set_num_threads(1)
    from model.body import fitting
    from model.keypoints.joint_map import load_joint_map

    if args.data is not None and args.data.is_file():
        with np.load(args.data) as f:
            data = {k: f[k] for k in f.files}
    else:
        data = collect(args.root, args.cache)
        if args.data is not None:
            np.savez(args.data, **data)  # type: ignore[arg-type]
    coef, report = build(data, args.relative)
    fitting.write_npz_deterministic(args.out, {
        "coefficients": coef.astype(np.float64),
        "indices": np.asarray(load_joint_map().indices, np.int64)})
    logger.info("%s", report)


if __name__ == "__main__":
    main()
