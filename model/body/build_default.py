"""Build the embedded default body (`model/body/assets/default_body.npz`) from anny's CC0 data.

    ANNY_CACHE_DIR=/somewhere/outside/the/repo python -m model.body.build_default

Needs the `assets` extra (`anny==0.6.2`; warp-lang is not needed). The run time never imports
anny. Steps (see docs/body_model.md for the measured figures):

1. Sample adult phenotypes (gender, age, muscle, weight, height, proportions) with a seeded
   generator; anny's one-component topology ``anny-noeyes-notongue`` (13,348 vertices).
2. Put each shape into SMPL's T-pose with anny's ``world-orient`` pose: hand in line with the
   forearm, elbow straight, upper arm along +-x, legs straight down (slightly abducted) with
   the feet kept flat. Map anny's frame (z up, facing -y) to SMPL's: (x, y, z) -> (x, z, -y).
3. PCA over the T-posed meshes gives ``v_template`` and 10 ``shapedirs`` scaled so that
   betas ~ N(0, 1) spread like the sampled adults.
4. SMPL-24 joints are anny bone heads (table `JOINTS`); the skinning weights sum anny's 104
   bone columns into the 24 groups and are smoothed around the joints; ``J_regressor`` and the
   H36M-17 regressor are non-negative vertex weights fitted so the joints follow shape.
"""

import argparse
import json
import logging
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.body import fitting
from model.body.joints import SMPL_JOINT_NAMES, SMPL_PARENTS
from model.body.regressors import fit_joint_regressor, h36m_definitions
from model.body.smpl import DEFAULT_BODY_PATH

logger = logging.getLogger(__name__)

# Anny frame (metres, z up, facing -y, left on +x) -> SMPL frame (y up, facing +z).
ANNY_TO_SMPL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
TOPOLOGY = "anny-noeyes-notongue"
PHENOTYPES = ("gender", "age", "muscle", "weight", "height", "proportions")

# SMPL joint -> (anny bones whose rest heads, averaged, give its location,
#                anny bone-name prefixes whose skinning weights it takes).
# "{s}" is the side suffix (L for SMPL's left_*, R for right_*).
JOINTS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "pelvis": (("spine04",), ("root", "pelvis.", "spine05", "spine04")),
    "hip": (("upperleg01.{s}",), ("upperleg01.{s}", "upperleg02.{s}")),
    "spine1": (("spine03",), ("spine03",)),
    "knee": (("lowerleg01.{s}",), ("lowerleg01.{s}", "lowerleg02.{s}")),
    "spine2": (("spine02",), ("spine02",)),
    "ankle": (("foot.{s}",), ("foot.{s}",)),
    "spine3": (("spine01",), ("spine01",)),
    "foot": (tuple(f"toe{i}-1.{{s}}" for i in range(1, 6)), ("toe",)),
    "neck": (("neck01",), ("neck0",)),
    "collar": (("clavicle.{s}",), ("clavicle.{s}", "shoulder01.{s}")),
    "head": (("head",), ("head", "eye.")),
    "shoulder": (("upperarm01.{s}",), ("upperarm01.{s}", "upperarm02.{s}")),
    "elbow": (("lowerarm01.{s}",), ("lowerarm01.{s}", "lowerarm02.{s}")),
    "wrist": (("wrist.{s}",), ("wrist.{s}", "metacarpal", "finger1-")),
    "hand": (tuple(f"finger{i}-1.{{s}}" for i in range(2, 6)), ("finger2-", "finger3-",
             "finger4-", "finger5-")),
}  # fmt: skip


@dataclass(frozen=True)
class BuildConfig:
    """How the default body is sampled and fitted; stored in the asset's ``build_info``."""

    num_shapes: int = 1000  # phenotype samples the PCA and the regressors are fitted on
    num_holdout: int = 200  # further samples, only to report the fit errors
    seed: int = 0  # NumPy generator seed for the phenotype samples
    num_betas: int = 10  # shape components kept
    age: tuple[float, float] = (2 / 3, 1.0)  # uniform; anny's anchors: 2/3 young adult, 1 old
    gender: tuple[float, float] = (0.0, 1.0)  # uniform; 0 male, 1 female
    height: tuple[float, float] = (0.365, 0.065)  # normal (mean, std), clipped to [0, 1]
    weight: tuple[float, float] = (0.5, 0.15)  # normal, clipped; 0 min, 0.5 average, 1 max
    muscle: tuple[float, float] = (0.5, 0.15)  # normal, clipped
    proportions: tuple[float, float] = (0.0, 1.0)  # uniform
    leg_abduction_deg: float = 2.0  # hip -> ankle angle from vertical in the T-pose
    batch_size: int = 100  # shapes per anny forward pass
    weight_smoothing: int = 3  # Laplacian rounds on the skinning weights
    max_influences: int = 6  # skinning weights kept per vertex
    min_weight: float = 1e-3  # smaller skinning weights are dropped


def _side_names(name: str) -> list[tuple[str, str]]:
    """SMPL joint names of a table row with their anny side suffix."""
    if name in SMPL_JOINT_NAMES:
        return [(name, "")]
    return [(f"left_{name}", "L"), (f"right_{name}", "R")]


def joint_table(labels: list[str]) -> tuple[list[list[int]], np.ndarray]:
    """Anny bone indices locating each SMPL joint, and the (104, 24) 0/1 weight-merge matrix."""
    index = {label: i for i, label in enumerate(labels)}
    locate: list[list[int]] = [[] for _ in SMPL_JOINT_NAMES]
    merge = np.zeros((len(labels), len(SMPL_JOINT_NAMES)))
    for row, (heads, prefixes) in JOINTS.items():
        for smpl_name, side in _side_names(row):
            j = SMPL_JOINT_NAMES.index(smpl_name)
            locate[j] = [index[h.format(s=side)] for h in heads]
            for b, label in enumerate(labels):
                on_side = not side or label.endswith(f".{side}")
                if on_side and any(label.startswith(p.format(s=side)) for p in prefixes):
                    merge[b, j] = 1.0
    if not np.array_equal(merge.sum(axis=1), np.ones(len(labels))):
        bad = [labels[b] for b in np.where(merge.sum(axis=1) != 1)[0]]
        raise RuntimeError(f"anny bones not merged exactly once: {bad}")
    return locate, merge


def _min_rotation(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B, 3), (B, 3) -> (B, 3, 3): the smallest rotation taking direction a onto b."""
    import roma

    a = a / a.norm(dim=-1, keepdim=True)
    b = b / b.norm(dim=-1, keepdim=True)
    axis = torch.linalg.cross(a, b, dim=-1)
    sin, cos = axis.norm(dim=-1, keepdim=True), (a * b).sum(dim=-1, keepdim=True)
    rotvec = axis / sin.clamp_min(1e-12) * torch.atan2(sin, cos)
    out: torch.Tensor = roma.rotvec_to_rotmat(rotvec)
    return out


def tpose_rotations(
    heads: torch.Tensor, labels: list[str], parents: list[int], leg_abduction_deg: float
) -> torch.Tensor:
    """World rotations (B, 104, 3, 3) that bring anny's A-pose into SMPL's T-pose.

    Innermost first, each step rotates a bone and its subtree about its head, with directions
    read on the rest skeleton ``heads`` (B, 104, 3, anny frame).
    """
    index = {label: i for i, label in enumerate(labels)}
    n = len(labels)
    subtree = np.eye(n, dtype=bool)
    for b in range(1, n):  # parents come first, so one pass fills each bone's ancestors' rows
        subtree[:, b] |= subtree[:, parents[b]]
    rot = torch.eye(3, dtype=heads.dtype).expand(heads.shape[0], n, 3, 3).clone()

    def apply(bone: str, r: torch.Tensor) -> None:
        mask = torch.from_numpy(subtree[index[bone]])
        rot[:, mask] = r[:, None] @ rot[:, mask]

    def h(name: str) -> torch.Tensor:
        return heads[:, index[name]]

    tilt = np.radians(leg_abduction_deg)
    for side, sign in (("L", 1.0), ("R", -1.0)):
        wrist, elbow, shoulder = f"wrist.{side}", f"lowerarm01.{side}", f"upperarm01.{side}"
        knuckle = f"finger3-1.{side}"
        apply(wrist, _min_rotation(h(knuckle) - h(wrist), h(wrist) - h(elbow)))
        apply(elbow, _min_rotation(h(wrist) - h(elbow), h(elbow) - h(shoulder)))
        along_x = torch.tensor([sign, 0.0, 0.0], dtype=heads.dtype).expand(heads.shape[0], 3)
        apply(shoulder, _min_rotation(h(elbow) - h(shoulder), along_x))
        hip, ankle = f"upperleg01.{side}", f"foot.{side}"
        down = torch.tensor([sign * np.sin(tilt), 0.0, -np.cos(tilt)], dtype=heads.dtype)
        r_leg = _min_rotation(h(ankle) - h(hip), down.expand(heads.shape[0], 3))
        apply(hip, r_leg)
        apply(ankle, r_leg.transpose(-1, -2))  # the foot keeps its rest orientation
    return rot


def _anny_model() -> Any:
    import anny  # the `assets` extra; ANNY_CACHE_DIR is read at this import

    return anny.Anny(topology=TOPOLOGY, skinning_method="lbs").to(torch.float64)


def sample_phenotypes(config: BuildConfig, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 6) phenotypes in anny's order (gender, age, muscle, weight, height, proportions)."""

    def uniform(lo_hi: tuple[float, float]) -> np.ndarray:
        return rng.uniform(lo_hi[0], lo_hi[1], count)

    def normal(mean_std: tuple[float, float]) -> np.ndarray:
        return np.clip(rng.normal(mean_std[0], mean_std[1], count), 0.0, 1.0)

    cols = {
        "gender": uniform(config.gender),
        "age": uniform(config.age),
        "muscle": normal(config.muscle),
        "weight": normal(config.weight),
        "height": normal(config.height),
        "proportions": uniform(config.proportions),
    }
    return np.stack([cols[p] for p in PHENOTYPES], axis=1)


def tposed_shapes(
    model: Any, phenotypes: np.ndarray, config: BuildConfig
) -> tuple[np.ndarray, np.ndarray]:
    """T-posed meshes (N, M, 3) and bone heads (N, 104, 3), SMPL frame, metres, float64."""
    labels, parents = list(model.bone_labels), [int(p) for p in model.bone_parents]
    to_smpl = torch.tensor(ANNY_TO_SMPL)
    verts, heads = [], []
    for start in range(0, len(phenotypes), config.batch_size):
        ph = torch.tensor(phenotypes[start : start + config.batch_size])
        with torch.no_grad():
            rest = model(phenotype_kwargs=ph)["rest_bone_poses"]  # (B, 104, 4, 4)
            g = tpose_rotations(rest[..., :3, 3], labels, parents, config.leg_abduction_deg)
            delta = rest.clone()
            delta[..., :3, :3] = g @ rest[..., :3, :3]
            delta[:, 1:, :3, 3] = 0.0  # world-orient reads only the root's translation
            out = model(pose_parameters=delta, phenotype_kwargs=ph,
                        pose_parameterization="world-orient")  # fmt: skip
        verts.append((out["vertices"] @ to_smpl.T).numpy())
        heads.append((out["bone_poses"][..., :3, 3] @ to_smpl.T).numpy())
    return np.concatenate(verts), np.concatenate(heads)


def build(config: BuildConfig) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """All arrays of the default body, and a report of what was measured on the way."""
    start = time.perf_counter()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one thread: the same floating-point sums on every run
    try:
        return _build(config, start)
    finally:
        torch.set_num_threads(threads)


def _build(config: BuildConfig, start: float) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    model = _anny_model()
    labels = list(model.bone_labels)
    faces = model.faces.numpy().astype(np.int64)
    locate, merge = joint_table(labels)
    rng = np.random.default_rng(config.seed)
    phenotypes = sample_phenotypes(config, config.num_shapes + config.num_holdout, rng)
    verts, bone_heads = tposed_shapes(model, phenotypes, config)
    logger.info("T-posed %d shapes in %.1f s", len(verts), time.perf_counter() - start)
    joints = np.stack([bone_heads[:, idx].mean(axis=1) for idx in locate], axis=1)  # (N, 24, 3)
    fit, held = slice(0, config.num_shapes), slice(config.num_shapes, None)

    mean, shapedirs, explained = fitting.shape_pca(verts[fit], config.num_betas)
    # origin at the mean shape's pelvis joint
    origin = joints[fit, 0].mean(axis=0)
    verts, joints, mean = verts - origin, joints - origin[None, None], mean - origin
    betas = _project(verts, mean, shapedirs)
    recon = mean + np.einsum("ns,mks->nmk", betas, shapedirs)

    weights = np.asarray(model.dense_vertex_bone_weights.numpy()) @ merge  # (M, 24)
    weights = fitting.smooth_weights(weights, faces, config.weight_smoothing)
    weights = fitting.sparsify_rows(weights, config.min_weight, config.max_influences)

    logger.info("shape space and weights done at %.1f s", time.perf_counter() - start)
    j_regressor = fit_joint_regressor(recon[fit], joints[fit], mean, weights)
    h36m = h36m_definitions(mean, j_regressor, faces)
    report = _report(config, verts, recon, joints, j_regressor, mean, shapedirs, explained, held)
    report["build_seconds"] = round(time.perf_counter() - start, 1)
    arrays: dict[str, np.ndarray] = {
        "v_template": mean.astype(np.float32),
        "shapedirs": shapedirs.astype(np.float32),
        "kintree_table": np.stack([np.array(SMPL_PARENTS), np.arange(24)]).astype(np.int32),
        "f": faces.astype(np.int32),
        **fitting.to_csr(weights, "weights"),
        **fitting.to_csr(j_regressor, "J_regressor"),
        **fitting.to_csr(h36m, "J_regressor_h36m"),
        "build_info": np.array(json.dumps({"config": asdict(config), "topology": TOPOLOGY},
                                          sort_keys=True)),
    }  # fmt: skip
    return arrays, report


def _project(verts: np.ndarray, mean: np.ndarray, shapedirs: np.ndarray) -> np.ndarray:
    """Least-squares betas (N, S) of meshes (N, M, 3) in the shape space."""
    basis = shapedirs.reshape(-1, shapedirs.shape[-1])  # (M*3, S)
    centred = (verts - mean).reshape(len(verts), -1)
    return np.asarray(np.linalg.lstsq(basis, centred.T, rcond=None)[0].T)


def _report(
    config: BuildConfig, verts: np.ndarray, recon: np.ndarray, joints: np.ndarray,
    j_regressor: np.ndarray, mean: np.ndarray, shapedirs: np.ndarray, explained: np.ndarray,
    held: slice,
) -> dict[str, Any]:  # fmt: skip
    """Fit errors on the held-out shapes and the heights reached by betas in [-2, 2]."""
    regressed = np.einsum("jm,nmk->njk", j_regressor, recon[held])
    heights = {}
    for value in (-2.0, 2.0):
        b = np.zeros(config.num_betas)
        b[0] = value
        shape = mean + shapedirs @ b
        heights[f"beta0={value:+.0f}"] = round(float(np.ptp(shape[:, 1])), 3)
    rng = np.random.default_rng(config.seed + 1)
    b = np.clip(rng.standard_normal((2000, config.num_betas)), -2.0, 2.0)
    random_heights = np.ptp(mean[None, :, 1] + np.einsum("ns,ms->nm", b, shapedirs[:, 1]), axis=1)
    return {
        "vertices": int(mean.shape[0]),
        "explained_variance": [round(float(e), 6) for e in explained],
        "pca_vertex_rmse_m": float(np.sqrt(np.mean((recon[held] - verts[held]) ** 2))),
        "pca_vertex_max_m": float(np.abs(recon[held] - verts[held]).max()),
        "joint_regressor_mean_m": float(np.linalg.norm(regressed - joints[held], axis=-1).mean()),
        "joint_regressor_max_m": float(np.linalg.norm(regressed - joints[held], axis=-1).max()),
        "mean_height_m": round(float(np.ptp(mean[:, 1])), 3),
        "sample_heights_m": [round(float(q), 3) for q in np.percentile(
            np.ptp(verts[:, :, 1], axis=1), [0, 2.5, 50, 97.5, 100])],
        "beta0_heights_m": heights,
        "random_betas_clipped2_heights_m": [round(float(random_heights.min()), 3),
                                            round(float(random_heights.max()), 3)],
    }  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    """Command line: build and write the default body asset."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_BODY_PATH)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if "ANNY_CACHE_DIR" not in os.environ:
        logger.warning("ANNY_CACHE_DIR is not set: anny writes ~1 GB to its default cache")
    arrays, report = build(BuildConfig())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fitting.write_npz_deterministic(args.out, arrays)
    report["file_bytes"] = args.out.stat().st_size
    logger.info("wrote %s\n%s", args.out, json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
