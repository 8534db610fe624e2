"""Fitting the default body's joint regressors: vertex weights that make joints follow shape.

Used by `build_default` only. All regressors are non-negative, local and have rows summing
to 1, so a regressed joint is a weighted average of nearby surface points.
"""

import numpy as np

from model.body.fitting import fit_point_regressor
from model.body.joints import H36M_JOINT_NAMES, SMPL_JOINT_NAMES, SMPL_PARENTS

# The joint whose direction from joint j gives the axis of j's cross-section; joints not
# listed use the direction from their parent.
AXIS_CHILD = {
    "pelvis": "spine1", "spine1": "spine2", "spine2": "spine3", "spine3": "neck", "neck": "head",
    "left_hip": "left_knee", "right_hip": "right_knee",
    "left_knee": "left_ankle", "right_knee": "right_ankle",
    "left_collar": "left_shoulder", "right_collar": "right_shoulder",
    "left_shoulder": "left_elbow", "right_shoulder": "right_elbow",
    "left_elbow": "left_wrist", "right_elbow": "right_wrist",
    "left_wrist": "left_hand", "right_wrist": "right_hand",
}  # fmt: skip
SLAB_HALF_WIDTH = 0.05  # metres along the axis
SLAB_RADIUS = 0.25  # metres from the axis
MAX_CANDIDATES = 300  # the nearest slab vertices kept (keeps the fit local and quick)


def _neighbourhood(j: int) -> list[int]:
    """Joint j, its parent and its children: the segments that surround the joint."""
    near = [j] + [c for c, p in enumerate(SMPL_PARENTS) if p == j]
    if SMPL_PARENTS[j] >= 0:
        near.append(SMPL_PARENTS[j])
    return near


def joint_candidates(
    mean: np.ndarray, mean_joints: np.ndarray, weights: np.ndarray, j: int
) -> np.ndarray:
    """Vertices that may carry joint j's regressor weight: the slab of the surface across the
    limb (or trunk) at the joint, on the segments around it and on the joint's side of x=0.

    Args:
        mean: (M, 3) template; mean_joints: (24, 3) its joints; weights: (M, 24) skinning.
    """
    name = SMPL_JOINT_NAMES[j]
    other = AXIS_CHILD.get(name)
    axis = (mean_joints[SMPL_JOINT_NAMES.index(other)] - mean_joints[j] if other
            else mean_joints[j] - mean_joints[SMPL_PARENTS[j]])  # fmt: skip
    axis = axis / np.linalg.norm(axis)
    rel = mean - mean_joints[j]
    along = rel @ axis
    radial = np.linalg.norm(rel - along[:, None] * axis, axis=1)
    keep = weights[:, _neighbourhood(j)].sum(axis=1) > 0.5
    keep &= (np.abs(along) < SLAB_HALF_WIDTH) & (radial < SLAB_RADIUS)
    if abs(mean_joints[j, 0]) > 0.015:
        keep &= np.sign(mean[:, 0]) == np.sign(mean_joints[j, 0])
    cand = np.where(keep)[0]
    return np.sort(cand[np.argsort(np.linalg.norm(rel[cand], axis=1))[:MAX_CANDIDATES]])


def fit_joint_regressor(
    shapes: np.ndarray, joints: np.ndarray, mean: np.ndarray, weights: np.ndarray
) -> np.ndarray:
    """The (24, M) ``J_regressor``.

    Args:
        shapes: (N, M, 3) T-posed meshes as the shape space reproduces them.
        joints: (N, 24, 3) the joint locations of each shape.
        mean: (M, 3) the template.
        weights: (M, 24) skinning weights (to keep each joint's weights on its own segments).
    """
    mean_joints = joints.mean(axis=0)
    rows = []
    for j in range(len(SMPL_JOINT_NAMES)):
        cand = joint_candidates(mean, mean_joints, weights, j)
        rows.append(fit_point_regressor(shapes, joints[:, j], cand))
    return np.stack(rows)


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(M,) a third of the area of each vertex's faces, square metres."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    out = np.zeros(len(vertices))
    np.add.at(out, faces.reshape(-1), np.repeat(area / 3.0, 3))
    return out


def _band(mean: np.ndarray, area: np.ndarray, members: np.ndarray, lo: float, hi: float
          ) -> np.ndarray:  # fmt: skip
    """Area-weighted mean of the `members` vertices whose height y lies in [lo, hi): the
    centre of that band of surface, whatever the local mesh density."""
    row = np.where(members & (mean[:, 1] >= lo) & (mean[:, 1] < hi), area, 0.0)
    return np.asarray(row / row.sum())


def h36m_definitions(mean: np.ndarray, j_regressor: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The (17, M) H36M-17 regressor, joint by joint:

    - pelvis: the mean of the two hip joints (H36M's root sits between the hips);
    - hips, knees, ankles, shoulders, elbows, wrists: the SMPL joints' own rows;
    - neck (H36M's thorax / LSP neck): the SMPL neck joint (base of the neck);
    - spine: halfway between that pelvis and the neck;
    - nose (the official code's jaw slot): the centre of the band of head surface 1.5-3.5 cm
      below the nose tip (mouth level);
    - head: the centre of the band of head surface 4-7 cm below the crown (forehead level).
    "The head" is every vertex more than 3 cm above the SMPL neck joint and within 15 cm of
    the midline; a band's centre is its area-weighted vertex mean. The bands are chosen on the
    template, so the rows follow shape.

    Args:
        mean: (M, 3) template; j_regressor: (24, M); faces: (F, 3).
    """
    row = {name: j_regressor[i] for i, name in enumerate(SMPL_JOINT_NAMES)}
    pelvis = 0.5 * (row["left_hip"] + row["right_hip"])
    neck = row["neck"] @ mean
    area = vertex_areas(mean, faces)
    # the head and neck above the shoulders: every vertex there, whatever joint skins it
    head = (mean[:, 1] > neck[1] + 0.03) & (np.abs(mean[:, 0]) < 0.15)
    crown = mean[head, 1].max()
    nose_tip = mean[np.where(head)[0][mean[head, 2].argmax()], 1]
    defined = {
        "pelvis": pelvis,
        "spine": 0.5 * (pelvis + row["neck"]),
        "neck": row["neck"],
        "nose": _band(mean, area, head, nose_tip - 0.035, nose_tip - 0.015),
        "head": _band(mean, area, head, crown - 0.07, crown - 0.04),
    }
    for side in ("left", "right"):
        for part in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist"):
            defined[f"{side}_{part}"] = row[f"{side}_{part}"]
    return np.stack([defined[name] for name in H36M_JOINT_NAMES])
