"""A weak 3D term: the body's bones, turned into each view's camera, along the keypoint model's
3D points of that view.

A keypoint model such as BlazePose also gives per view "world landmarks": metric 3D points,
origin between the hips, axes those of the image it read (x right, y down, z away from the
camera). They carry each view's depth order, i.e. the camera's rotation relative to the body.
For each pair ``(a, b)`` of target points (a bone) and each fitted view v the term compares
directions, which the landmarks' scale does not enter:

    r_vm = u / |u| - t_vm,   u = R_v (x_a - x_b),   t_vm = (w_a - w_b) / |w_a - w_b|

(x the body's points in the model frame, R_v the view's root rotation, w the view's
landmarks); ``E_world = w_world sum_v mean_m c_vm rho(|r_vm|^2)``, Geman-McClure at
``world_scale``, ``c_vm`` the product of the pair's confidences, normalised per view like the
data term. The Jacobian is closed-form: ``d(u/|u|) = (I - n n^T) / |u| du`` with ``du = R_v
(dx_a - dx_b)`` for the body (the points' Jacobian, `model.refine.residuals.Posed`) and
``du = -[u]_x J_l(d_v)`` for the view's rotation; the translation does not enter.

**Upright.** The same bones give an upright prior on the torso's bones (hips to shoulders):
``E_up = w_up sum_v mean_m c_vm rho(n_x^2)``, n the bone's unit direction in the view's camera,
so a torso leaning sideways in the image costs (it does not need the 3D points).
"""

from dataclasses import dataclass

import torch

from model.refine.so3 import skew


@dataclass(frozen=True)
class WorldTargets:
    """The 3D term of one batch (see the module docstring)."""

    pairs: torch.Tensor  # (M, 2) int64 rows (a, b) of the target points
    direction: torch.Tensor  # (B, V, M, 3) unit directions of w_a - w_b, camera axes
    weight: torch.Tensor  # (B, V, M) w_world x the normalised pair confidences (0: none)
    sigma: float  # Geman-McClure scale of |r| (a unit vector's difference, ~ radians)
    upright: torch.Tensor | None = None  # (B, V, M) w_up x the torso bones' weights, or None

    def masked(self, views: torch.Tensor) -> "WorldTargets":
        """The same term counted only at `views` (B, V) bool."""
        up = None if self.upright is None else self.upright * views[..., None]
        return WorldTargets(self.pairs, self.direction, self.weight * views[..., None],
                            self.sigma, up)


def world_targets(world: torch.Tensor, conf: torch.Tensor, confident: torch.Tensor,
                  pairs: torch.Tensor, scale: float, sigma: float,
                  torso: torch.Tensor | None = None, upright: float = 0.0) -> WorldTargets:
    """The term's targets and weights.

    Args:
        world: (B, V, K, 3) each view's 3D points in the target order, camera axes (any
            scale; non-finite: none).
        conf: (B, V, K) the points' confidences.
        confident: (B, V, K) bool the points that count (confident, fitted views).
        pairs: (M, 2) int64 the bones.
        scale: w_world, the term's weight relative to the data term.
        sigma: the robust scale.
        torso: (M,) bool the torso's bones, for the upright prior of weight `upright`.
    """
    a, b = pairs[:, 0], pairs[:, 1]
    bone = world[:, :, a] - world[:, :, b]  # (B, V, M, 3)
    length = bone.norm(dim=-1)
    ok = confident[:, :, a] & confident[:, :, b] & bone.isfinite().all(dim=-1) & (length > 1e-6)
    direction = torch.where(ok[..., None], bone / length.clamp_min(1e-6)[..., None], 0.0)
    c = torch.where(ok, conf[:, :, a] * conf[:, :, b], 0.0)
    weight = scale * c / c.sum(dim=-1, keepdim=True).clamp_min(1e-12)
    up = None
    if torso is not None and upright > 0:
        cu = torch.where(confident[:, :, a] & confident[:, :, b] & torso,
                         conf[:, :, a] * conf[:, :, b], 0.0)
        up = upright * cu / cu.sum(dim=-1, keepdim=True).clamp_min(1e-12)
    return WorldTargets(pairs, direction.nan_to_num(0.0), weight, sigma, up)


def world_residuals(targets: WorldTargets, x: torch.Tensor, rot: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """r (B, V, M, 3), the rotated bones u (B, V, M, 3) and their lengths (B, V, M, 1), of the
    body's points `x` (B, K, 3) and the views' rotations `rot` (B, V, 3, 3)."""
    a, b = targets.pairs[:, 0], targets.pairs[:, 1]
    u = torch.einsum("bvrc,bmc->bvmr", rot, x[:, a] - x[:, b])
    length = u.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    return u / length - targets.direction, u, length


def world_value(targets: WorldTargets, x: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
    """The term (B,) at points `x` and rotations `rot` (shapes as `world_residuals`)."""
    r, u, length = world_residuals(targets, x, rot)
    s2 = targets.sigma ** 2

    def rho(w: torch.Tensor, e2: torch.Tensor) -> torch.Tensor:
        return (w * s2 * e2 / (s2 + e2)).sum(dim=(1, 2))

    value = rho(targets.weight, r.square().sum(dim=-1))
    if targets.upright is not None:
        value = value + rho(targets.upright, (u[..., 0] / length[..., 0]).square())
    return value


def world_linearised(targets: WorldTargets, x: torch.Tensor, dx: torch.Tensor,
                     rot: torch.Tensor, orient_jacobian: torch.Tensor
                     ) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]:
    """The term's Jacobians, residuals and IRLS weights, in the order of
    `model.refine.objective.normal_equations`.

    Args:
        targets: the term.
        x: (B, K, 3) the body's points; dx: (B, K, 3, 79) their Jacobian (body parameters).
        rot: (B, V, 3, 3) the views' rotations; orient_jacobian: (B, V, 3, 3) J_l(d_rot).

    Returns:
        d r / d body (B, V, M, 3, 79), d r / d the view's camera (B, V, M, 3, 6), r
        (B, V, M, 3) and the weights (B, V, M) ``weight x rho'(|r|^2)``; then the same of
        the upright prior (one component, n_x), where it is on.
    """
    a, b = targets.pairs[:, 0], targets.pairs[:, 1]
    r, u, length = world_residuals(targets, x, rot)
    n = u / length
    eye = torch.eye(3, dtype=x.dtype)
    proj = (eye - n[..., :, None] * n[..., None, :]) / length[..., None]  # (B, V, M, 3, 3)
    d_body = (proj @ rot[:, :, None]) @ (dx[:, a] - dx[:, b])[:, None]  # (B, V, M, 3, 79)
    d_rot = proj @ (-skew(u) @ orient_jacobian[:, :, None])  # (B, V, M, 3, 3)
    d_cam = torch.cat([d_rot, torch.zeros_like(d_rot)], dim=-1)
    s2 = targets.sigma ** 2

    def irls(w: torch.Tensor, e2: torch.Tensor) -> torch.Tensor:
        return w * (s2 / (s2 + e2)).square()

    out = [(d_body, d_cam, r, irls(targets.weight, r.square().sum(dim=-1)))]
    if targets.upright is not None:
        nx = n[..., :1]
        out.append((d_body[..., :1, :], d_cam[..., :1, :], nx,
                    irls(targets.upright, nx[..., 0].square())))
    return out
