"""The "real" poses the adversarial prior learns from.

- `MocapPrior`: a file in the official ``cmu_mocap.npz`` layout (reference §4): ``body_pose``
  (N, 72) axis-angle whose first 3 numbers (the root) are dropped, and ``betas`` (N, 10).
- `SyntheticPrior`: the synthetic data's own pose and shape prior (`model.data.synthetic`),
  used when no mocap file is supplied.

Both are sampled with a NumPy generator that the trainer seeds by step, so resuming replays them.
"""

from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from model.geometry.rotation import axis_angle_to_matrix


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


class SyntheticPrior:
    """Wraps a sampler ``(n, rng) -> (body_pose (n, 23, 3, 3), betas (n, 10))``."""

    def __init__(self, sampler: Callable[[int, np.random.Generator],
                                         tuple[torch.Tensor, torch.Tensor]]) -> None:
        self.sampler = sampler

    def sample(self, n: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        body_pose, betas = self.sampler(n, rng)
        return body_pose.float(), betas.float()
