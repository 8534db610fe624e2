"""Levenberg-Marquardt over a batch of requests, each on its own: damped steps, trust region.

`levenberg_marquardt` runs a fixed list of robust scales (one step each) from a state; per
request a step is kept only where it lowers that request's objective, and that request's
damping adapts.

Each step is scaled down, as a whole, until no rotation vector in it (a body joint's or a
view's) is longer than ``max_step_rad``: a trust region. The keypoints hardly see some
directions (a joint's twist, a limb's end), so the normal matrix has eigenvalues down to the
priors' weights w (1e-4 to 3e-4 against 0.8 in the test named below: cond 2.4e3), and
Marquardt's damping, a multiple of the diagonal, is as small as they are there. Along a direction of
data curvature j^2 the step is ``j r / (j^2 + w)``: up to ``r / (2 sqrt(w))`` long (14 rad at
r = 0.5 box, w = 3e-4), far outside the linearisation, and it moves by up to ``r / w`` per
change of j. `tests/unit/inference/test_refinement.py` (random network, random keypoints)
measured it: a first step of 8 rad at a knee, and the network's float32 noise (3e-6 with the
batch) ~800x larger in the result; limited to 1 rad, 30x. A step within 1 rad is left as it
is: on 100 synthetic test samples (1 and 4 views) one step in 1600 was scaled, with gt
keypoints and with BlazePose's alike.
"""

from dataclasses import dataclass

import torch

from model.refine.objective import Objective
from model.refine.residuals import NUM_BODY_PARAMS, NUM_VIEW_PARAMS, State


@dataclass(frozen=True)
class Steps:
    """Where a run of steps ended: the state, its squared normalised residuals (B, V, K), its
    prior terms (B,) and each request's damping (B,)."""

    state: State
    e2: torch.Tensor
    prior: torch.Tensor
    damping: torch.Tensor


def levenberg_marquardt(objective: Objective, state: State, free: torch.Tensor,
                        sigmas: list[float], damping: torch.Tensor, max_step_rad: float
                        ) -> Steps:
    """One step per robust scale of `sigmas` from `state`, moving the parameters `free`
    (B, P) only; IRLS weights at each step's scale."""
    v = objective.problem.fit.shape[1]
    system = objective.linear_system(state, sigmas[0] if sigmas else None)
    e2, prior, hess, grad = system.e2, system.prior, system.hess, system.grad
    for i, sigma in enumerate(sigmas):
        assert hess is not None and grad is not None  # only the last step has none
        # one linearisation per step: the candidate's, kept if the step is accepted
        # (the Hessian of a rejected request keeps the IRLS weights of its last sigma)
        current = objective.data(e2, sigma) + prior
        delta = within_trust_region(damped_step(hess, grad, damping) * free, v, max_step_rad)
        candidate = state.step(delta)
        last = i == len(sigmas) - 1
        new_system = objective.linear_system(candidate, None if last else sigmas[i + 1])
        new = objective.data(new_system.e2, sigma) + new_system.prior
        accept = (new < current) & new.isfinite()  # (B,)
        state = select(accept, candidate, state)
        e2 = torch.where(accept[:, None, None], new_system.e2, e2)
        prior = torch.where(accept, new_system.prior, prior)
        if new_system.hess is not None and new_system.grad is not None:
            hess = torch.where(accept[:, None, None], new_system.hess, hess)
            grad = torch.where(accept[:, None], new_system.grad, grad)
        damping = torch.where(accept, damping / 3.0, damping * 4.0).clamp(1e-6, 1e6)
    return Steps(state, e2, prior, damping)


def damped_step(hess: torch.Tensor, grad: torch.Tensor, damping: torch.Tensor) -> torch.Tensor:
    """The Levenberg-Marquardt step (B, P): ``-(H + lambda diag(H) + 1e-9 I)^-1 g``, by
    Cholesky, by LU for a request whose damped matrix is not numerically SPD; NaN -> 0."""
    lm = hess + torch.diag_embed(damping[:, None] * hess.diagonal(dim1=1, dim2=2) + 1e-9)
    chol, info = torch.linalg.cholesky_ex(lm)  # SPD: GN Hessian + damping
    delta = -torch.cholesky_solve(grad[..., None], chol)[..., 0]
    if bool((info != 0).any()):  # not numerically SPD: LU for those requests only
        lu = -torch.linalg.solve(lm, grad[..., None])[..., 0]
        delta = torch.where((info != 0)[:, None], lu, delta)
    return delta.nan_to_num(0.0, 0.0, 0.0)


def within_trust_region(delta: torch.Tensor, v: int, radius: float) -> torch.Tensor:
    """Steps (B, 79 + 6V), each scaled so that none of its rotation vectors (23 joints, V
    views) is longer than `radius` rad; a step within it is returned as it is."""
    b = delta.shape[0]
    joints = delta[:, :69].reshape(b, 23, 3).norm(dim=-1)  # (B, 23)
    views = delta[:, NUM_BODY_PARAMS:].reshape(b, v, NUM_VIEW_PARAMS)[..., :3].norm(dim=-1)
    longest = torch.cat([joints, views], dim=1).amax(dim=1)  # (B,)
    return delta * (radius / longest.clamp_min(radius))[:, None]


def select(mask: torch.Tensor, a: State, b: State) -> State:
    """Per request (B,) `a` where `mask`, else `b`."""
    def pick(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return torch.where(mask.view(-1, *([1] * (x.dim() - 1))), x, y)

    return State(pick(a.d_pose, b.d_pose), pick(a.betas, b.betas), pick(a.d_rot, b.d_rot),
                 pick(a.d_t, b.d_t))
