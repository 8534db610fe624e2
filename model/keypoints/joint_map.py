"""BlazePose's 33 points and the body: names, the joints they sit near, and a vertex regressor.

BlazePose's "hip" is not SMPL's hip joint (it sits on the surface, lower and wider), and its
face and foot points have no joint at all. `assets/joint_map.npz` holds, for the points the
fit could use, a (K, M) vertex regressor of the default body fitted to BlazePose's own output
on the project's synthetic renders (`python -m model.keypoints.build_joint_map`; how and with
which numbers: `assets/JOINT_MAP.md`), each point's held-out error and a confidence weight.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from model.body.joints import H36M_JOINT_NAMES, SMPL_JOINT_NAMES

JOINT_MAP_PATH = Path(__file__).resolve().parent / "assets" / "joint_map.npz"

# The model's landmark order (MediaPipe's pose_landmark topology); left and right are the
# person's own, as for SMPL.
BLAZEPOSE_NAMES: tuple[str, ...] = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist",
    "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index", "left_thumb",
    "right_thumb", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle",
    "right_ankle", "left_heel", "right_heel", "left_foot_index", "right_foot_index",
)  # fmt: skip
NUM_BLAZEPOSE = len(BLAZEPOSE_NAMES)  # 33


def _flip(names: tuple[str, ...]) -> tuple[int, ...]:
    swap = {"left": "right", "right": "left"}

    def other(name: str) -> str:
        return "_".join(swap.get(part, part) for part in name.split("_"))

    return tuple(names.index(other(n)) for n in names)


# keypoints_flipped = keypoints[FLIP] after mirroring x
BLAZEPOSE_FLIP: tuple[int, ...] = _flip(BLAZEPOSE_NAMES)

# BlazePose point -> the body joint it names (same name in SMPL-24 / H36M-17). The foot index
# (toe tip) is nearest SMPL's foot joint (toe base); the nose is H36M's "nose" slot.
_SAME_NAME = ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist",
              "right_wrist", "left_hip", "right_hip", "left_knee", "right_knee",
              "left_ankle", "right_ankle")
BLAZEPOSE_TO_SMPL: dict[int, int] = {
    **{BLAZEPOSE_NAMES.index(n): SMPL_JOINT_NAMES.index(n) for n in _SAME_NAME},
    BLAZEPOSE_NAMES.index("left_foot_index"): SMPL_JOINT_NAMES.index("left_foot"),
    BLAZEPOSE_NAMES.index("right_foot_index"): SMPL_JOINT_NAMES.index("right_foot"),
}
BLAZEPOSE_TO_H36M: dict[int, int] = {
    **{BLAZEPOSE_NAMES.index(n): H36M_JOINT_NAMES.index(n) for n in _SAME_NAME},
    BLAZEPOSE_NAMES.index("nose"): H36M_JOINT_NAMES.index("nose"),
}


class JointMapError(ValueError):
    """The joint map does not fit the body it is asked for (another vertex count)."""


@dataclass(frozen=True)
class JointMap:
    """Where the used BlazePose points sit on the default body.

    Attributes:
        indices: (K,) the BlazePose points covered, in `BLAZEPOSE_NAMES` order.
        regressor: (K, M) float32 vertex weights, rows non-negative and summing to 1:
            points = regressor @ vertices.
        weights: (K,) float32 confidence weights in (0, 1], (best sigma / sigma_k)^2.
        sigma_px: (K,) float32 each point's held-out median 2D error at a 256 px crop.
        smpl_joints: (K,) int64 the SMPL-24 joint each point names, -1 for none.
        h36m_joints: (K,) int64 the H36M-17 joint each point names, -1 for none.
    """

    indices: tuple[int, ...]
    regressor: torch.Tensor
    weights: torch.Tensor
    sigma_px: torch.Tensor
    smpl_joints: torch.Tensor
    h36m_joints: torch.Tensor


def load_joint_map(path: str | Path = JOINT_MAP_PATH, num_vertices: int | None = None
                   ) -> JointMap:
    """Read the joint map.

    Args:
        path: the .npz written by `build_joint_map`.
        num_vertices: the body's vertex count, checked against the regressor's when given.

    Raises:
        JointMapError: the regressor was fitted on a body with another vertex count (use
            `smpl_joints` / `h36m_joints` with `weights` for such a body).
    """
    with np.load(path) as f:
        shape = tuple(int(s) for s in f["regressor__shape"])
        dense = np.zeros(shape, np.float32)
        indptr, cols, data = f["regressor__indptr"], f["regressor__indices"], f["regressor__data"]
        for r in range(shape[0]):
            dense[r, cols[indptr[r]:indptr[r + 1]]] = data[indptr[r]:indptr[r + 1]]
        arrays = {k: f[k] for k in ("indices", "weights", "sigma_px", "smpl_joints",
                                    "h36m_joints")}
    if num_vertices is not None and num_vertices != shape[1]:
        raise JointMapError(
            f"{path}: the BlazePose regressor has {shape[1]} vertices, the body {num_vertices}; "
            "it fits the default body only (use smpl_joints/h36m_joints for another body)")
    return JointMap(
        indices=tuple(int(i) for i in arrays["indices"]),
        regressor=torch.from_numpy(dense),
        weights=torch.from_numpy(arrays["weights"].astype(np.float32)),
        sigma_px=torch.from_numpy(arrays["sigma_px"].astype(np.float32)),
        smpl_joints=torch.from_numpy(arrays["smpl_joints"].astype(np.int64)),
        h36m_joints=torch.from_numpy(arrays["h36m_joints"].astype(np.int64)),
    )


def blazepose_regressor(num_vertices: int | None = None) -> tuple[torch.Tensor, list[int]]:
    """The default body's BlazePose regressor and the points it covers.

    Args:
        num_vertices: the body's vertex count, checked when given.

    Returns:
        regressor: (K, M) float32, keypoints_3d = regressor @ vertices; indices: the K
        BlazePose indices (rows of `PoseResult.keypoints`) in row order.
    """
    jm = load_joint_map(num_vertices=num_vertices)
    return jm.regressor, list(jm.indices)
