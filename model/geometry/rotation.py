"""Rotation representations: axis-angle <-> matrix <-> 6D.

Matrices (..., 3, 3) are the working representation; `_aa` and `_6d` live at the edges.
The 6D layout is SPIN's, which the official U-HMR weights use: the 6 numbers are the first two
*columns* of R read row by row, i.e. ``[R00, R01, R10, R11, R20, R21]`` (``x.view(-1, 3, 2)``).
HMR2.0 uses a different layout (columns contiguous); see `rot6d_hmr2_to_spin`.
"""

import roma
import torch
import torch.nn.functional as F


def rot6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """Gram-Schmidt a SPIN-layout 6D vector into a rotation matrix.

    Args:
        x: (..., 6) SPIN layout ``[R00, R01, R10, R11, R20, R21]``.

    Returns:
        (..., 3, 3) rotation matrices with columns (b1, b2, b1 x b2).

    Unlike the official ``rot6d_to_rotmat``, the cross product is taken over the last dimension
    explicitly, so a batch of exactly 3 rows is not crossed across the batch.
    """
    a = x.reshape(*x.shape[:-1], 3, 2)
    a1, a2 = a[..., 0], a[..., 1]  # (..., 3) each
    b1 = F.normalize(a1, dim=-1)
    b2 = F.normalize(a2 - (b1 * a2).sum(dim=-1, keepdim=True) * b1, dim=-1)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rot6d(rotmat: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6) in SPIN layout; the inverse of `rot6d_to_matrix` on rotations."""
    return rotmat[..., :, :2].reshape(*rotmat.shape[:-2], 6)


def rot6d_hmr2_to_spin(x: torch.Tensor) -> torch.Tensor:
    """Reorder HMR2.0's 6D layout ``[R00, R10, R20, R01, R11, R21]`` into SPIN's (..., 6)."""
    return x.reshape(*x.shape[:-1], 2, 3).transpose(-1, -2).reshape(*x.shape[:-1], 6)


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle (radians) -> (..., 3, 3) rotation matrices (Rodrigues)."""
    out: torch.Tensor = roma.rotvec_to_rotmat(aa)
    return out


def matrix_to_axis_angle(rotmat: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 3) axis-angle, angle in [0, pi]."""
    out: torch.Tensor = roma.rotmat_to_rotvec(rotmat)
    return out


def orthonormalize(rotmat: torch.Tensor) -> torch.Tensor:
    """Project (..., 3, 3) near-rotations onto SO(3) (special Procrustes)."""
    out: torch.Tensor = roma.special_procrustes(rotmat)
    return out
