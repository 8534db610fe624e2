"""Procrustes alignment with scale (the PA in PA-MPJPE), batched and differentiable."""

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Similarity:
    """A similarity transform ``y = scale * R x + t``."""

    scale: torch.Tensor  # (B,)
    rotation: torch.Tensor  # (B, 3, 3), det +1
    translation: torch.Tensor  # (B, 3)

    def apply(self, points: torch.Tensor) -> torch.Tensor:
        """(B, J, 3) -> (B, J, 3)."""
        rotated = points @ self.rotation.transpose(-1, -2)
        return self.scale[:, None, None] * rotated + self.translation[:, None, :]


def similarity_transform(source: torch.Tensor, target: torch.Tensor) -> Similarity:
    """Least-squares similarity taking `source` onto `target` (Umeyama; HMR's eval_util).

    Args:
        source: (B, J, 3) points, e.g. predicted joints.
        target: (B, J, 3) corresponding points, e.g. ground truth.

    Returns:
        The proper (det +1) similarity minimising ``sum ||scale R source + t - target||^2``.
    """
    mu_s = source.mean(dim=1, keepdim=True)  # (B, 1, 3)
    mu_t = target.mean(dim=1, keepdim=True)
    xs = source - mu_s
    xt = target - mu_t
    var_s = (xs**2).sum(dim=(1, 2))  # (B,)
    k = xs.transpose(1, 2) @ xt  # (B, 3, 3) = sum_j xs_j xt_j^T
    u, _, vh = torch.linalg.svd(k)
    v = vh.transpose(1, 2)
    z = torch.eye(3, dtype=source.dtype, device=source.device).repeat(source.shape[0], 1, 1)
    z[:, -1, -1] = torch.sign(torch.linalg.det(u @ v.transpose(1, 2)))
    rotation = v @ z @ u.transpose(1, 2)  # (B, 3, 3)
    scale = torch.einsum("bii->b", rotation @ k) / var_s
    translation = mu_t[:, 0] - scale[:, None] * torch.einsum("bij,bj->bi", rotation, mu_s[:, 0])
    return Similarity(scale=scale, rotation=rotation, translation=translation)


def procrustes_align(source: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """`source` (B, J, 3) aligned onto `target` (B, J, 3) by the best similarity."""
    return similarity_transform(source, target).apply(source)
