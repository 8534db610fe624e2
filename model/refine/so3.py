"""The rotation maths of the refinement, in few operations: exp map, skew and SO(3) Jacobians.

Rotation vectors ``w`` (..., 3), angle ``t = |w|``, ``K = skew(w)``:

    exp(w) = I + a K + b K^2,              a = sin t / t,  b = (1 - cos t) / t^2
    J_r(w) = I - b K + c K^2,              c = (t - sin t) / t^3
    J_l(w) = J_r(-w) = I + b K + c K^2

``exp(w + e) = exp(w) exp(J_r(w) e) = exp(J_l(w) e) exp(w)`` to first order in e. The
coefficients are written without cancellation at small t (``b = sinc(t/2)^2 / 2``, c by
its series below 1e-2 rad).
"""

import math

import torch

_EYE = torch.eye(3, dtype=torch.float64)


def skew(w: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrices, ``skew(w) x = w x x``."""
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*w.shape, 3)


def _coefficients(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor,
                                            torch.Tensor]:
    t2 = w.square().sum(dim=-1)[..., None, None]  # (..., 1, 1)
    t = (t2 + 1e-30).sqrt()
    a = torch.sinc(t / math.pi)
    b = 0.5 * torch.sinc(t / (2.0 * math.pi)).square()
    small = t < 1e-2
    t_safe = torch.where(small, torch.ones_like(t), t)
    c = torch.where(small, 1.0 / 6.0 - t2 / 120.0, (t_safe - torch.sin(t_safe)) / t_safe ** 3)
    return skew(w), a, b, c


def rotvec_to_matrix(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues, (..., 3) -> (..., 3, 3); smooth at 0 (also under autograd)."""
    k, a, b, _ = _coefficients(w)
    return _EYE.to(w.dtype) + a * k + b * (k @ k)


def right_jacobian(w: torch.Tensor) -> torch.Tensor:
    """``J_r(w)`` (..., 3, 3): ``exp(w + e) = exp(w) exp(J_r(w) e)`` to first order."""
    k, _, b, c = _coefficients(w)
    return _EYE.to(w.dtype) - b * k + c * (k @ k)


def left_jacobian(w: torch.Tensor) -> torch.Tensor:
    """``J_l(w)`` (..., 3, 3): ``exp(w + e) = exp(J_l(w) e) exp(w)`` to first order."""
    k, _, b, c = _coefficients(w)
    return _EYE.to(w.dtype) + b * k + c * (k @ k)
