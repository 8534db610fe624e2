"""The "real" poses the adversarial prior learns from.

- `MocapPrior`: a file in the official ``cmu_mocap.npz`` layout (reference §4): ``body_pose``
  (N, 72) axis-angle whose first 3 numbers (the root) are dropped, and ``betas`` (N, 10).
- `synthetic_prior`: a pool drawn from the synthetic data's own pose and shape prior
  (`model.data.poses`), used when no mocap file is supplied.

Both are sampled with a NumPy generator that the trainer seeds by step, so resuming replays them.
"""

from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from model.geometry.rotation import axis_angle_to_matrix, matrix_to_axis_angle


class PriorError(ValueError):
    """A mocap prior file that cannot be read; the message names the file and the key."""


class PosePrior(Protocol):
    def sample(self, n: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """n real samples: body_pose (n, 23, 3, 3) rotation matrices, betas (n, 10)."""
        ...


class MocapPrior:
    """Poses and shapes from a ``cmu_mocap.npz``-layout file, drawn uniformly with replacement."""

    def __init__(self, body_pose_aa: np.ndarray, betas: np.ndarray) -> None:
        self.body_pose = axis_angle_to_matrix(
            torch.from_numpy(body_pose_aa.astype(np.float32)).reshape(-1, 23, 3))  # (N, 23, 3, 3)
        self.betas = torch.from_numpy(betas.astype(np.float32))

    @classmethod
    def from_file(cls, path: str | Path) -> "MocapPrior":
        """Read ``body_pose`` (N, 72) or (N, 69) and ``betas`` (N, >=10) from an .npz."""
        path = Path(path)
        if not path.is_file():
            raise PriorError(f"mocap prior {path} does not exist")
        with np.load(path) as data:
            for key in ("body_pose", "betas"):
                if key not in data:
                    raise PriorError(f"{path}: missing key {key!r} (cmu_mocap.npz layout: "
                                     "body_pose (N, 72) axis-angle, betas (N, 10))")
            pose, betas = data["body_pose"], data["betas"]
        if pose.ndim != 2 or pose.shape[1] not in (69, 72):
            raise PriorError(f"{path}: body_pose has shape {pose.shape}, expected (N, 72)")
        if betas.ndim != 2 or betas.shape[0] != pose.shape[0] or betas.shape[1] < 10:
            raise PriorError(f"{path}: betas has shape {betas.shape}, expected ({len(pose)}, 10)")
        if len(pose) == 0:
            raise PriorError(f"{path}: no poses")
        return cls(pose[:, -69:], betas[:, :10])

    def sample(self, n: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        idx = torch.from_numpy(rng.integers(0, len(self.betas), size=n))
        return self.body_pose[idx], self.betas[idx]


def synthetic_prior(rest_joints: np.ndarray, num_poses: int = 512, seed: int = 0,
                    betas_clip: float = 2.5) -> MocapPrior:
    """A pool of draws from the synthetic data's pose prior (`model.data.poses`).

    Args:
        rest_joints: (24, 3) the body's joints at zero pose and shape (collision checks).
        num_poses: pool size; sampling then draws from the pool like a mocap file.
        seed: seeds the pool.
        betas_clip: betas ~ N(0, 1) clipped to +-betas_clip, as `uhmr synth` draws them.
    """
    from model.config import PoseConfig
    from model.data.poses import sample_pose

    rng = np.random.default_rng([seed, 7])
    config = PoseConfig()
    poses = np.stack([sample_pose(rng, config, rest_joints).body_pose for _ in range(num_poses)])
    aa = matrix_to_axis_angle(torch.from_numpy(poses).float()).reshape(num_poses, 69).numpy()
    betas = np.clip(rng.standard_normal((num_poses, 10)), -betas_clip, betas_clip)
    return MocapPrior(aa, betas)
