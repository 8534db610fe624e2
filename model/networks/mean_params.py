"""Mean SMPL parameters, the starting point every head regresses a residual on.

SPIN's ``smpl_mean_params.npz`` has ``pose`` (144,) = 24 joints x SPIN 6D (root first),
``shape`` (10,) and ``cam`` (3,). Without it the embedded default
(``assets/default_mean_params.npz``, same keys, made by `default_mean_params`) is used:
identity body pose, zero betas, cam (0.9, 0, 0), and root orientation Rx(pi), i.e. 6D
[1, 0, 0, -1, 0, 0], because camera frames are OpenCV's (y down) and SMPL's body is y up: an
upright person facing the camera has that root orientation.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from model.networks.errors import MeanParamsError

DEFAULT_MEAN_PARAMS_FILE = Path(__file__).parent / "assets" / "default_mean_params.npz"
NUM_BODY_JOINTS = 23
_SHAPES = {"pose": (144,), "shape": (10,), "cam": (3,)}


@dataclass(frozen=True)
class MeanParams:
    """Means in the network's output parametrisation, float32."""

    global_orient_6d: torch.Tensor  # (6,) SPIN 6D root orientation in the camera frame
    body_pose_6d: torch.Tensor  # (138,) 23 joints x SPIN 6D
    betas: torch.Tensor  # (10,)
    cam: torch.Tensor  # (3,) weak-perspective (s, tx, ty)


def default_mean_params() -> dict[str, np.ndarray]:
    """The embedded default in SPIN's file layout (pose (144,), shape (10,), cam (3,))."""
    root = np.array([1.0, 0.0, 0.0, -1.0, 0.0, 0.0])  # Rx(pi): y down camera, y up body
    identity = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    pose = np.concatenate([root, np.tile(identity, NUM_BODY_JOINTS)])
    return {"pose": pose.astype(np.float32), "shape": np.zeros(10, np.float32),
            "cam": np.array([0.9, 0.0, 0.0], np.float32)}


def write_default_mean_params(path: str | Path = DEFAULT_MEAN_PARAMS_FILE) -> None:
    """Rebuild the embedded default file."""
    np.savez(path, **default_mean_params())  # type: ignore[arg-type]


def load_mean_params(path: str | Path | None = None) -> MeanParams:
    """Read a SPIN-layout mean-parameters file.

    Args:
        path: ``smpl_mean_params.npz``; None reads the embedded default.

    Raises:
        MeanParamsError: the file is missing, or lacks a key, or a key has the wrong size.
    """
    file = Path(path) if path is not None else DEFAULT_MEAN_PARAMS_FILE
    try:
        with np.load(file) as data:
            arrays = {key: np.asarray(data[key], dtype=np.float32) for key in _SHAPES
                      if key in data}
    except OSError as exc:
        raise MeanParamsError(f"cannot read mean parameters {file}: {exc}") from exc
    for key, shape in _SHAPES.items():
        if key not in arrays:
            raise MeanParamsError(f"{file} has no {key!r} array; expected SPIN's "
                                  f"smpl_mean_params.npz with pose (144,), shape (10,), cam (3,)")
        arrays[key] = arrays[key].reshape(-1)
        if arrays[key].shape != shape:
            raise MeanParamsError(
                f"{file}: {key!r} has {arrays[key].size} values, expected {shape[0]}")
    pose = torch.from_numpy(arrays["pose"])
    return MeanParams(global_orient_6d=pose[:6].clone(), body_pose_6d=pose[6:].clone(),
                      betas=torch.from_numpy(arrays["shape"]), cam=torch.from_numpy(arrays["cam"]))
