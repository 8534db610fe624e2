"""The SMPL body layer: a stateless module over SMPL-layout buffers, and its file loaders.

`load_default_body()` gives the embedded free body (`model/body/assets/`, built by
`python -m model.body.build_default`); `load_body_model(path)` reads an official SMPL file
(``.pkl``, chumpy-pickled or not) or an SMPL-layout ``.npz``.

File keys (SMPL's own): ``v_template`` (M, 3), ``shapedirs`` (M, 3, S >= num_betas),
``posedirs`` (M, 3, 207) or (M*3, 207) (optional: absent means no pose correctives),
``J_regressor`` (24, M), ``weights`` (M, 24), ``kintree_table`` (2, 24) or ``parents`` (24,),
``f`` (F, 3); optionally ``J_regressor_h36m`` (17, M). ``lbs_weights`` and ``faces`` are
accepted as aliases of ``weights`` and ``f``.
"""

import logging
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from model.body.files import BodyModelError, read_matrix_file, read_model_file
from model.body.joints import (
    H36M_FROM_J19,
    NUM_BODY_JOINTS,
    NUM_H36M_JOINTS,
    NUM_J19_JOINTS,
    NUM_SMPL_JOINTS,
    SMPL_JOINT_NAMES,
    SMPL_PARENTS,
)
from model.body.lbs import lbs, vertices_to_joints

logger = logging.getLogger(__name__)

DEFAULT_BODY_PATH = Path(__file__).parent / "assets" / "default_body.npz"
NUM_BETAS = 10
NUM_POSE_FEATURES = 9 * NUM_BODY_JOINTS  # 207

__all__ = [
    "DEFAULT_BODY_PATH",
    "SMPL",
    "BodyJoints",
    "BodyModelError",
    "BodyOutput",
    "load_body_model",
    "load_default_body",
]


@dataclass(frozen=True)
class BodyOutput:
    """A posed body, in model coordinates (plus `transl` when given), metres."""

    vertices: torch.Tensor  # (B, M, 3)
    joints: torch.Tensor  # (B, 24, 3) SMPL joints
    h36m_joints: torch.Tensor  # (B, 17, 3) Human3.6M joints, pelvis first


@dataclass(frozen=True)
class BodyJoints:
    """The joints of a posed body without its mesh (`SMPL.joints`), metres."""

    joints: torch.Tensor  # (B, 24, 3) SMPL joints
    h36m_joints: torch.Tensor  # (B, 17, 3) Human3.6M joints, pelvis first


def _first_key(data: dict[str, Any], keys: tuple[str, ...]) -> str | None:
    return next((k for k in keys if k in data and data[k] is not None), None)


def _array(data: dict[str, Any], keys: tuple[str, ...], source: str, expected: str) -> np.ndarray:
    key = _first_key(data, keys)
    if key is None:
        raise BodyModelError(f"{source}: missing key '{keys[0]}' (expected shape {expected})")
    try:
        return np.asarray(data[key], dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise BodyModelError(
            f"{source}: key '{key}' is not a numeric array (expected shape {expected})"
        ) from e


def _check(ok: bool, source: str, key: str, shape: tuple[int, ...], expected: str) -> None:
    if not ok:
        raise BodyModelError(f"{source}: key '{key}' has shape {shape}, expected {expected}")


def _parents_from(data: dict[str, Any], source: str) -> np.ndarray:
    if "kintree_table" in data:
        table = np.asarray(data["kintree_table"]).astype(np.int64)
        _check(table.shape == (2, NUM_SMPL_JOINTS), source, "kintree_table", table.shape,
               f"(2, {NUM_SMPL_JOINTS})")  # fmt: skip
        parents = table[0].copy()
    elif "parents" in data:
        parents = np.asarray(data["parents"]).astype(np.int64).reshape(-1)
        _check(parents.shape == (NUM_SMPL_JOINTS,), source, "parents", parents.shape,
               f"({NUM_SMPL_JOINTS},)")  # fmt: skip
    else:
        raise BodyModelError(f"{source}: missing key 'kintree_table' (expected shape (2, 24))")
    parents[0] = -1  # the official files store the root's parent as 2**32 - 1
    if tuple(parents.tolist()) != SMPL_PARENTS:
        raise BodyModelError(
            f"{source}: key 'kintree_table' is not SMPL's 24-joint tree: parents "
            f"{parents.tolist()}, expected {list(SMPL_PARENTS)}"
        )
    return np.asarray(parents)


def h36m_regressor_from(matrix: np.ndarray, num_vertices: int, source: str) -> np.ndarray:
    """A (17, M) H36M regressor from a 17-row one or from `SMPL_to_J19` (19 rows)."""
    if matrix.shape == (NUM_J19_JOINTS, num_vertices):
        return matrix[list(H36M_FROM_J19)]
    if matrix.shape == (NUM_H36M_JOINTS, num_vertices):
        return matrix
    raise BodyModelError(
        f"{source}: regressor has shape {matrix.shape}, expected ({NUM_H36M_JOINTS}, "
        f"{num_vertices}) or ({NUM_J19_JOINTS}, {num_vertices})"
    )


def approximate_h36m_regressor(J_regressor: np.ndarray) -> np.ndarray:
    """H36M-17 vertex weights composed from SMPL joint rows, for files that bring none.

    pelvis = mean of the hips, spine = mean of that pelvis and the neck, nose and head = the
    SMPL head joint; the limbs are SMPL's own joints. Approximate: supply the official
    ``J_regressor_h36m.npy`` or ``SMPL_to_J19.pkl`` for evaluation.
    """
    idx = {name: i for i, name in enumerate(SMPL_JOINT_NAMES)}
    row = {name: J_regressor[i] for name, i in idx.items()}
    pelvis = 0.5 * (row["left_hip"] + row["right_hip"])
    rows = [
        pelvis, row["right_hip"], row["right_knee"], row["right_ankle"],
        row["left_hip"], row["left_knee"], row["left_ankle"],
        0.5 * (pelvis + row["neck"]), row["neck"], row["head"], row["head"],
        row["left_shoulder"], row["left_elbow"], row["left_wrist"],
        row["right_shoulder"], row["right_elbow"], row["right_wrist"],
    ]  # fmt: skip
    return np.asarray(np.stack(rows))


class SMPL(nn.Module):
    """Stateless SMPL-layout body layer (buffers only, no parameters).

    Buffers: ``v_template`` (M, 3), ``shapedirs`` (M, 3, 10), ``posedirs`` (M, 3, 207) or None,
    ``J_regressor`` (24, M), ``lbs_weights`` (M, 24), ``h36m_regressor`` (17, M), ``parents``
    (24,) int64 and ``faces`` (F, 3) int64. ``.to(torch.float64)`` moves the float buffers.
    """

    v_template: torch.Tensor
    shapedirs: torch.Tensor
    posedirs: torch.Tensor | None
    J_regressor: torch.Tensor
    lbs_weights: torch.Tensor
    h36m_regressor: torch.Tensor
    parents: torch.Tensor
    faces: torch.Tensor

    def __init__(
        self,
        v_template: torch.Tensor,
        shapedirs: torch.Tensor,
        J_regressor: torch.Tensor,
        lbs_weights: torch.Tensor,
        faces: torch.Tensor,
        h36m_regressor: torch.Tensor,
        posedirs: torch.Tensor | None = None,
    ) -> None:
        super().__init__()
        self.register_buffer("v_template", v_template)
        self.register_buffer("shapedirs", shapedirs)
        self.register_buffer("posedirs", posedirs)
        self.register_buffer("J_regressor", J_regressor)
        self.register_buffer("lbs_weights", lbs_weights)
        self.register_buffer("h36m_regressor", h36m_regressor)
        self.register_buffer("parents", torch.tensor(SMPL_PARENTS, dtype=torch.int64))
        self.register_buffer("faces", faces)

    @property
    def num_vertices(self) -> int:
        """M, the number of mesh vertices."""
        return int(self.v_template.shape[0])

    @property
    def num_betas(self) -> int:
        """The number of shape coefficients `forward` takes (10)."""
        return int(self.shapedirs.shape[-1])

    def forward(
        self,
        betas: torch.Tensor,
        body_pose: torch.Tensor,
        global_orient: torch.Tensor,
        transl: torch.Tensor | None = None,
    ) -> BodyOutput:
        """Pose the body.

        Args:
            betas: (B, 10) shape coefficients.
            body_pose: (B, 23, 3, 3) local joint rotations of joints 1..23 (SMPL order).
            global_orient: (B, 3, 3) root rotation.
            transl: (B, 3) translation added to every output, metres; None adds nothing.

        Returns:
            `BodyOutput`: vertices (B, M, 3), joints (B, 24, 3), h36m_joints (B, 17, 3).
        """
        rotmats = self._rotmats(betas, body_pose, global_orient)  # (B, 24, 3, 3)
        out = lbs(
            betas, rotmats, self.v_template, self.shapedirs, self.posedirs,
            self.J_regressor, self.parents, self.lbs_weights,
        )  # fmt: skip
        vertices, joints = out.vertices, out.joints
        h36m_joints = vertices_to_joints(self.h36m_regressor, vertices)
        if transl is not None:
            vertices = vertices + transl[:, None]
            joints = joints + transl[:, None]
            h36m_joints = h36m_joints + transl[:, None]
        return BodyOutput(vertices=vertices, joints=joints, h36m_joints=h36m_joints)

    def joints(
        self,
        betas: torch.Tensor,
        body_pose: torch.Tensor,
        global_orient: torch.Tensor,
        transl: torch.Tensor | None = None,
    ) -> BodyJoints:
        """The joints of `forward` without the mesh, for losses and metrics.

        Joints are linear in the skinned vertices, so skinning only the vertices that
        ``J_regressor`` or ``h36m_regressor`` read gives the same joints as `forward` (up to
        float rounding) at a fraction of the cost: about 2.6k of the default body's 13k
        vertices.

        Args: as `forward`.

        Returns:
            `BodyJoints`: joints (B, 24, 3), h36m_joints (B, 17, 3).
        """
        rotmats = self._rotmats(betas, body_pose, global_orient)  # (B, 24, 3, 3)
        support = self._joint_support()  # (U,)
        posedirs = None if self.posedirs is None else self.posedirs[support]
        out = lbs(
            betas, rotmats, self.v_template[support], self.shapedirs[support], posedirs,
            self.J_regressor[:, support], self.parents, self.lbs_weights[support],
        )  # fmt: skip
        joints = out.joints
        h36m_joints = vertices_to_joints(self.h36m_regressor[:, support], out.vertices)
        if transl is not None:
            joints = joints + transl[:, None]
            h36m_joints = h36m_joints + transl[:, None]
        return BodyJoints(joints=joints, h36m_joints=h36m_joints)

    def _joint_support(self) -> torch.Tensor:
        """(U,) int64 indices of the vertices any joint regressor reads."""
        used = (self.J_regressor != 0).any(dim=0) | (self.h36m_regressor != 0).any(dim=0)
        return used.nonzero(as_tuple=True)[0]

    def _rotmats(
        self, betas: torch.Tensor, body_pose: torch.Tensor, global_orient: torch.Tensor
    ) -> torch.Tensor:
        """Check the input shapes; (B, 24, 3, 3) root + body rotations."""
        batch = betas.shape[0]
        if betas.shape != (batch, self.num_betas):
            raise ValueError(f"betas: expected (B, {self.num_betas}), got {tuple(betas.shape)}")
        if body_pose.shape != (batch, NUM_BODY_JOINTS, 3, 3):
            raise ValueError(f"body_pose: expected (B, 23, 3, 3), got {tuple(body_pose.shape)}")
        if global_orient.shape != (batch, 3, 3):
            raise ValueError(f"global_orient: expected (B, 3, 3), got {tuple(global_orient.shape)}")
        return torch.cat([global_orient[:, None], body_pose], dim=1)

    @classmethod
    def from_arrays(
        cls,
        data: dict[str, Any],
        source: str,
        h36m_regressor: np.ndarray | None = None,
        num_betas: int = NUM_BETAS,
        h36m_source: str = "h36m_regressor",
    ) -> "SMPL":
        """Validate SMPL-layout arrays (file keys, see the module docstring) and build the layer.

        Args:
            data: the arrays, keyed as in the official files.
            source: the file name, used in error messages.
            h36m_regressor: (17, M) or (19, M) (`SMPL_to_J19`) extra regressor; it overrides
                ``J_regressor_h36m`` in `data`. Without either, an approximation built from
                SMPL joints is used (logged).
            num_betas: how many shape components to keep.
            h36m_source: where `h36m_regressor` came from, for error messages.

        Raises:
            BodyModelError: a key is missing or an array has the wrong shape.
        """
        v_template = _array(data, ("v_template",), source, "(M, 3)")
        _check(v_template.ndim == 2 and v_template.shape[1] == 3 and v_template.shape[0] > 0,
               source, "v_template", v_template.shape, "(M, 3)")  # fmt: skip
        m = v_template.shape[0]
        shapedirs = _array(data, ("shapedirs",), source, f"({m}, 3, S>={num_betas})")
        _check(shapedirs.ndim == 3 and shapedirs.shape[:2] == (m, 3)
               and shapedirs.shape[2] >= num_betas,
               source, "shapedirs", shapedirs.shape, f"({m}, 3, S>={num_betas})")  # fmt: skip
        posedirs = None
        if _first_key(data, ("posedirs",)) is not None:
            posedirs = _array(data, ("posedirs",), source, f"({m}, 3, {NUM_POSE_FEATURES})")
            if posedirs.shape == (m * 3, NUM_POSE_FEATURES):
                posedirs = posedirs.reshape(m, 3, NUM_POSE_FEATURES)
            _check(posedirs.shape == (m, 3, NUM_POSE_FEATURES), source, "posedirs",
                   posedirs.shape, f"({m}, 3, {NUM_POSE_FEATURES})")  # fmt: skip
            if not np.any(posedirs):
                posedirs = None  # all-zero correctives: skip the (M, 3, 207) buffer
        j_reg = _array(data, ("J_regressor",), source, f"({NUM_SMPL_JOINTS}, {m})")
        _check(j_reg.shape == (NUM_SMPL_JOINTS, m), source, "J_regressor", j_reg.shape,
               f"({NUM_SMPL_JOINTS}, {m})")  # fmt: skip
        wkey = _first_key(data, ("weights", "lbs_weights")) or "weights"
        weights = _array(data, (wkey,), source, f"({m}, {NUM_SMPL_JOINTS})")
        _check(weights.shape == (m, NUM_SMPL_JOINTS), source, wkey, weights.shape,
               f"({m}, {NUM_SMPL_JOINTS})")  # fmt: skip
        fkey = _first_key(data, ("f", "faces")) or "f"
        faces = np.asarray(data[fkey]) if fkey in data else None
        if faces is None:
            raise BodyModelError(f"{source}: missing key 'f' (expected shape (F, 3))")
        _check(faces.ndim == 2 and faces.shape[1] == 3 and np.issubdtype(faces.dtype, np.integer)
               and faces.size > 0 and int(faces.min()) >= 0 and int(faces.max()) < m,
               source, fkey, faces.shape, f"(F, 3) integer vertex indices in [0, {m})")  # fmt: skip
        _parents_from(data, source)
        if h36m_regressor is not None:
            h36m = h36m_regressor_from(np.asarray(h36m_regressor, np.float64), m, h36m_source)
        elif _first_key(data, ("J_regressor_h36m",)) is not None:
            h36m = np.asarray(data["J_regressor_h36m"], dtype=np.float64)
            _check(h36m.shape == (NUM_H36M_JOINTS, m), source, "J_regressor_h36m", h36m.shape,
                   f"({NUM_H36M_JOINTS}, {m})")  # fmt: skip
        else:
            logger.warning("%s: no H36M regressor; h36m_joints approximated from SMPL joints",
                           source)  # fmt: skip
            h36m = approximate_h36m_regressor(j_reg)

        def f32(a: np.ndarray) -> torch.Tensor:
            return torch.tensor(a, dtype=torch.float32)

        return cls(
            v_template=f32(v_template),
            shapedirs=f32(shapedirs[:, :, :num_betas]),
            J_regressor=f32(j_reg),
            lbs_weights=f32(weights),
            faces=torch.tensor(faces, dtype=torch.int64),
            h36m_regressor=f32(h36m),
            posedirs=None if posedirs is None else f32(posedirs),
        )

    @classmethod
    def from_file(
        cls,
        path: str | Path,
        h36m_regressor: str | Path | None = None,
        num_betas: int = NUM_BETAS,
    ) -> "SMPL":
        """Load an official SMPL ``.pkl`` (chumpy or plain) or an SMPL-layout ``.npz``.

        Args:
            path: the body-model file.
            h36m_regressor: optional ``J_regressor_h36m.npy`` (17, M) or ``SMPL_to_J19.pkl``
                (19, M; the official H36M-17 rows are taken).
            num_betas: how many shape components to keep.

        Raises:
            BodyModelError: unreadable file, missing key or wrong shape (the message names them).
        """
        path = Path(path)
        extra, extra_source = None, "h36m_regressor"
        if h36m_regressor is not None:
            extra_source = str(h36m_regressor)
            extra = read_matrix_file(Path(h36m_regressor))
        return cls.from_arrays(read_model_file(path), str(path), extra, num_betas, extra_source)


@lru_cache(maxsize=1)
def _default_arrays() -> dict[str, Any]:
    if not DEFAULT_BODY_PATH.is_file():
        raise BodyModelError(
            f"{DEFAULT_BODY_PATH}: the embedded default body is missing; rebuild it with "
            "`python -m model.body.build_default` (needs the `assets` extra)"
        )
    return read_model_file(DEFAULT_BODY_PATH)


def load_default_body() -> SMPL:
    """The embedded free default body (MakeHuman CC0 via anny; see assets/CREDITS)."""
    return SMPL.from_arrays(_default_arrays(), str(DEFAULT_BODY_PATH))


def load_body_model(path: str | Path | None, h36m_regressor: str | Path | None = None) -> SMPL:
    """The body at `path` (official SMPL ``.pkl`` or ``.npz``), or the default body for None."""
    if path is None:
        if h36m_regressor is not None:
            raise BodyModelError("an H36M regressor file needs a body-model file to go with it")
        return load_default_body()
    return SMPL.from_file(path, h36m_regressor=h36m_regressor)
