"""The objective of the keypoint fit and its Levenberg-Marquardt normal equations.

`Objective` holds one batch's fixed parts (the `Problem`, the per-point data weights, the
network's betas, the priors' constant diagonal) and gives, for a `State`, the squared
residuals, the prior terms and the IRLS-weighted Gauss-Newton system (halved):

    E = sum_v mean_k c_vk rho(|x_vk - x^_vk|^2 / s_v^2)  + priors       (see `model.refine.fit`)
        [+ E_world, the weak 3D term of `model.refine.world`, where it is given]
    H = J^T W J + prior Hessian,  g = J^T W r + prior gradient,  W = c rho'(e2)

The prior terms of a state (`LinearSystem.prior`) include the 3D term: it is at a fixed robust
scale, like the priors, while the data term's scale falls over the iterations.

Everything is float64 on the CPU; every term is per request, so a request's system does not
depend on the others in its batch.
"""

import math
from dataclasses import dataclass

import torch

from model.refine.body import KeypointBody
from model.refine.config import RefineConfig
from model.refine.priors import joint_limit_jacobian, joint_limit_residuals
from model.refine.residuals import (
    NUM_BODY_PARAMS,
    NUM_VIEW_PARAMS,
    Problem,
    Rotations,
    State,
    linearise_all,
    residuals_and_points,
    rotations,
)
from model.refine.world import WorldTargets, world_linearised, world_value


def geman_mcclure(e2: torch.Tensor, sigma: float) -> torch.Tensor:
    """``sigma^2 e2 / (sigma^2 + e2)`` of squared residuals `e2` (any shape)."""
    s2 = sigma * sigma
    return s2 * e2 / (s2 + e2)


def median_error(err: torch.Tensor, confident: torch.Tensor) -> torch.Tensor:
    """Per view median of `err` (B, V, K) over `confident` (B, V, K); NaN where none."""
    masked = torch.where(confident, err, torch.full_like(err, math.nan))
    return masked.nanmedian(dim=-1).values


@dataclass(frozen=True)
class LinearSystem:
    """The objective's parts at one state: e2 (B, V, K) squared normalised residuals, prior
    (B,), and the halved Gauss-Newton Hessian (B, P, P) and gradient (B, P), None when only the
    objective was asked for."""

    e2: torch.Tensor
    prior: torch.Tensor
    hess: torch.Tensor | None
    grad: torch.Tensor | None


class Objective:
    """One batch's objective (see the module docstring).

    Args:
        points: the body's target points.
        config: the prior weights.
        problem: the batch's fixed inputs.
        weight: (B, V, K) per-view normalised data weights (confidence x point weight).
        betas0: (B, 10) the network's betas, anchor of the betas-change prior.
        limits: (lo, hi) joint-limit bounds (`model.refine.priors.joint_limit_bounds`).
        world: the weak 3D term, or None.
    """

    def __init__(self, points: KeypointBody, config: RefineConfig, problem: Problem,
                 weight: torch.Tensor, betas0: torch.Tensor,
                 limits: tuple[torch.Tensor, torch.Tensor],
                 world: WorldTargets | None = None) -> None:
        self.world = world
        self.points = points
        self.config = config
        self.problem = problem
        self.weight = weight
        self.betas0 = betas0
        self.limit_lo, self.limit_hi = limits
        self.prior_diag = self._prior_diagonal()
        self._eye23 = torch.eye(23, dtype=torch.float64)

    def with_parts(self, problem: Problem | None = None, weight: torch.Tensor | None = None
                   ) -> "Objective":
        """The same objective with another problem (e.g. other targets) or data weights (the
        3D term then counts at the views with data weight only)."""
        world = self.world
        if world is not None and weight is not None:
            world = world.masked(weight.sum(dim=-1) > 0)
        return Objective(self.points, self.config, problem or self.problem,
                         self.weight if weight is None else weight, self.betas0,
                         (self.limit_lo, self.limit_hi), world)

    def with_world(self, world: WorldTargets | None) -> "Objective":
        """The same objective with another 3D term."""
        return Objective(self.points, self.config, self.problem, self.weight, self.betas0,
                         (self.limit_lo, self.limit_hi), world)

    def data(self, e2: torch.Tensor, sigma: float) -> torch.Tensor:
        """The data term (B,) of squared residuals `e2` at robust scale `sigma`."""
        return (self.weight * geman_mcclure(e2, sigma)).sum(dim=(1, 2))

    def linear_system(self, state: State, sigma: float | None) -> LinearSystem:
        """The objective's parts at `state`; for IRLS at `sigma` also H and g (None: the
        objective only, as the last step needs)."""
        rots = rotations(self.problem, state)
        prior = self.prior(state, rots)
        if sigma is None:
            res, x = residuals_and_points(self.points, self.problem, state, rots)
            if self.world is not None:
                prior = prior + world_value(self.world, x, rots.global_orient)
            return LinearSystem(res.square().sum(dim=-1), prior, None, None)
        lin = linearise_all(self.points, self.problem, state, rots)
        e2 = lin.res.square().sum(dim=-1)
        s2 = sigma * sigma
        w = self.weight * (s2 / (s2 + e2)).square()  # IRLS: d rho / d e2 = s^4 / (s^2 + e2)^2
        hess, grad = normal_equations(lin.j_body, lin.j_cam, lin.res, w)
        if self.world is not None:
            prior = prior + world_value(self.world, lin.x, rots.global_orient)
            for part in world_linearised(self.world, lin.x, lin.dx, rots.global_orient,
                                         rots.orient_jacobian):
                h3, g3 = normal_equations(*part)
                hess, grad = hess + h3, grad + g3
        self._add_prior(hess, grad, state, rots)
        return LinearSystem(e2, prior, hess, grad)

    def prior(self, state: State, rots: Rotations) -> torch.Tensor:
        """The prior terms of the objective (B,); `rots` is ``rotations(problem, state)``."""
        cfg = self.config
        fit = self.problem.fit[..., None]  # (B, V, 1)
        limit = joint_limit_residuals(rots.body_pose, self.limit_lo, self.limit_hi)
        return (cfg.pose_weight * state.d_pose.square().sum(dim=(1, 2))
                + cfg.limit_weight * limit.square().sum(dim=(1, 2))
                + cfg.betas_weight * state.betas.square().sum(dim=1)
                + cfg.betas_change_weight * (state.betas - self.betas0).square().sum(dim=1)
                + cfg.orient_weight * (fit * state.d_rot.square()).sum(dim=(1, 2))
                + cfg.translation_weight * (fit * state.d_t.square()).sum(dim=(1, 2)))

    def _prior_diagonal(self) -> torch.Tensor:
        """(B, P) the quadratic priors' Gauss-Newton Hessian (halved): a constant diagonal."""
        cfg = self.config
        b, v = self.problem.fit.shape
        fit = self.problem.fit[..., None]  # (B, V, 1)
        return torch.cat([
            torch.full((b, 69), cfg.pose_weight, dtype=fit.dtype),
            torch.full((b, 10), cfg.betas_weight + cfg.betas_change_weight, dtype=fit.dtype),
            torch.cat([cfg.orient_weight * fit.expand(b, v, 3),
                       cfg.translation_weight * fit.expand(b, v, 3)], dim=-1).flatten(1),
        ], dim=1)

    def _add_prior(self, hess: torch.Tensor, grad: torch.Tensor, state: State,
                   rots: Rotations) -> None:
        """Add the priors' Hessian (B, P, P) and gradient (B, P), both halved, to the data
        term's, which this object has just made (they are changed in place)."""
        cfg = self.config
        b = hess.shape[0]
        fit = self.problem.fit[..., None]  # (B, V, 1)
        grad_pose = cfg.pose_weight * state.d_pose
        limit = joint_limit_residuals(rots.body_pose, self.limit_lo, self.limit_hi)
        if bool((limit != 0).any()):  # a joint beyond its limits (zero terms otherwise)
            jac = cfg.limit_weight ** 0.5 * joint_limit_jacobian(
                rots.body_pose, rots.pose_jacobian, self.limit_lo, self.limit_hi)
            grad_pose = grad_pose + cfg.limit_weight ** 0.5 * (
                jac.transpose(-1, -2) @ limit[..., None])[..., 0]
            block = jac.transpose(-1, -2) @ jac  # (B, 23, 3, 3)
            hess[:, :69, :69] += torch.einsum("bjcd,jk->bjckd", block, self._eye23).reshape(
                b, 69, 69)
        grad_betas = cfg.betas_weight * state.betas + cfg.betas_change_weight * (
            state.betas - self.betas0)
        grad_cam = torch.cat([cfg.orient_weight * fit * state.d_rot,
                              cfg.translation_weight * fit * state.d_t], dim=-1)
        grad += torch.cat([grad_pose.flatten(1), grad_betas, grad_cam.flatten(1)], dim=1)
        hess.diagonal(dim1=1, dim2=2).add_(self.prior_diag)


def normal_equations(j_body: torch.Tensor, j_cam: torch.Tensor, res: torch.Tensor,
                     w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``J^T W J`` (B, P, P) and ``J^T W r`` (B, P) of the data term (halved): residuals
    `res` (B, V, K, D) of D components, `w` (B, V, K) a weight per point.

    Each view's rows touch the body and that view's camera only: its (79 + 6)^2 block
    is formed once and scattered into the body, cross and camera blocks.
    """
    b, v = w.shape[:2]
    nb, nc = NUM_BODY_PARAMS, NUM_VIEW_PARAMS
    jac = torch.cat([j_body, j_cam], dim=-1).flatten(2, 3)  # (B, V, 2K, 85)
    wjac = jac * w.repeat_interleave(res.shape[-1], dim=-1)[..., None]
    h = wjac.transpose(-1, -2) @ jac  # (B, V, 85, 85)
    g = (wjac.transpose(-1, -2) @ res.flatten(2)[..., None])[..., 0]  # (B, V, 85)
    eye = torch.eye(v, dtype=h.dtype)
    cross = h[:, :, :nb, nb:].permute(0, 2, 1, 3).reshape(b, nb, nc * v)
    cams = torch.einsum("bvpq,vw->bvpwq", h[:, :, nb:, nb:], eye).reshape(b, nc * v, nc * v)
    hess = torch.cat([torch.cat([h[:, :, :nb, :nb].sum(dim=1), cross], dim=2),
                      torch.cat([cross.transpose(1, 2), cams], dim=2)], dim=1)
    return hess, torch.cat([g[..., :nb].sum(dim=1), g[..., nb:].flatten(1)], dim=1)
