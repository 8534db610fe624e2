"""The rotation maths of the refinement, in few operations: exp map, skew and SO(3) Jacobians.

Rotation vectors ``w`` (..., 3), angle ``t = |w|``, ``K = skew(w)``:

    exp(w) = I + a K + b K^2,              a = sin t / t,  b = (1 - cos t) / t^2
    J_r(w) = I - b K + c K^2,              c = (t - sin t) / t^3
    J_l(w) = J_r(-w) = J_r(w)^T = I + b K + c K^2

``exp(w + e) = exp(w) exp(J_r(w) e) = exp(J_l(w) e) exp(w)`` to first order in e. ``b``
is written without cancellation at small t (``b = sinc(t/2)^2 / 2``).
"""

import math

import torch

_EYE = torch.eye(3, dtype=torch.float64)


_SKEW = torch.zeros(3, 9, dtype=torch.float64)  # vec(skew(w)) = w @ _SKEW
for _row, _col, _sign in ((2, 1, -1.0), (1, 2, 1.0), (2, 3, 1.0), (0, 5, -1.0), (1, 6, -1.0),
                          (0, 7, 1.0)):
    _SKEW[_row, _col] = _sign


def skew(w: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrices, ``skew(w) x = w x x``."""
    return (w @ _SKEW.to(w.dtype)).reshape(*w.shape, 3)


def _coefficients(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor,
                                            torch.Tensor, torch.Tensor]:
    """K, K^2 and the coefficients a, b, c of the module docstring, each (..., 3, 3) or
    (..., 1, 1)."""
    t2 = w.square().sum(dim=-1)[..., None, None]  # (..., 1, 1)
    t = (t2 + 1e-30).sqrt()
    a = torch.sinc(t / math.pi)
    b = 0.5 * torch.sinc(t / (2.0 * math.pi)).square()
    # c = (1 - a) / t^2: cancels at small t, but there K^2 = O(t^2) makes its error ~1e-16
    c = (1.0 - a) / (t2 + 1e-30)
    k = skew(w)
    return k, k @ k, a, b, c


def rotvec_to_matrix(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues, (..., 3) -> (..., 3, 3); smooth at 0 (also under autograd)."""
    k, k2, a, b, _ = _coefficients(w)
    return _EYE.to(w.dtype) + a * k + b * k2


def right_jacobian(w: torch.Tensor) -> torch.Tensor:
    """``J_r(w)`` (..., 3, 3): ``exp(w + e) = exp(w) exp(J_r(w) e)`` to first order.

    ``J_l(w) = J_r(w)^T``.
    """
    k, k2, _, b, c = _coefficients(w)
    return _EYE.to(w.dtype) - b * k + c * k2


def exp_and_right_jacobian(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``exp(w)`` and ``J_r(w)``, (..., 3, 3) each, sharing their work."""
    k, k2, a, b, c = _coefficients(w)
    eye = _EYE.to(w.dtype)
    return eye + a * k + b * k2, eye - b * k + c * k2
