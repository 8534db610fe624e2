"""Leave-one-out: how well the body of a request's other views explains each view.

The shared fit's own residual of a view is diluted: an odd view (another person, keypoints far
off) pulls the shared body towards itself, so its residual after the shared fit is small. Here
each fitted view j of a request is held out in turn: the body and the other views' cameras are
refitted without it (a few steps from the shared fit, view j's camera held), then view j's
camera alone to that body (a few steps, the other views out), its
left/right sides chosen again against that body first (`model.refine.hypotheses.choose_sides`).
The residuals of view j's points then say how far the others' body is from explaining it, in
units of the view's size (`model.refine.residuals`).

The n held-out fits of a request run as n rows of one batch (B x V rows in all, the rows of
views not judged skipped), each its own request of the solver, so a row does not depend on
the others, nor a request on its batch.
"""

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from model.refine.config import RefineConfig
from model.refine.hypotheses import choose_sides
from model.refine.objective import Objective
from model.refine.residuals import NUM_BODY_PARAMS, NUM_VIEW_PARAMS, Problem, State, residuals
from model.refine.solver import Steps, levenberg_marquardt, select


@dataclass(frozen=True)
class HeldOut:
    """Each judged view held out of its request's fit (rows R: one per judged view)."""

    request: torch.Tensor  # (R,) int64 the request of each row
    view: torch.Tensor  # (R,) int64 the held-out view
    e2: torch.Tensor  # (R, K) squared normalised residuals of the view's points at the end
    weight: torch.Tensor  # (R, K) the view's data weights (sides as chosen at the end)
    state: State  # (R, ...) the others' body and cameras, view j's camera fitted to it


def _rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    return x[index]


def problem_rows(problem: Problem, index: torch.Tensor) -> Problem:
    """The requests `index` (R,) of `problem` as R rows (a request may repeat)."""
    return Problem(**{f.name: _rows(getattr(problem, f.name), index)
                      for f in dataclasses.fields(problem)})


def one_view(problem: Problem, view: torch.Tensor) -> Problem:
    """The rows' problem with only view ``view[r]`` of row r (R rows of 1 view)."""
    r = torch.arange(view.shape[0])
    per_view = {"rot0", "t0", "focal", "center", "size", "target", "fit"}
    return Problem(**{f.name: (getattr(problem, f.name)[r, view][:, None]
                               if f.name in per_view else getattr(problem, f.name))
                      for f in dataclasses.fields(problem)})


def leave_one_out(objective: Objective, state: State, judged: torch.Tensor,
                  free: torch.Tensor, body_sigmas: Sequence[float],
                  camera_sigmas: Sequence[float], damping: float, max_step_rad: float,
                  sides: tuple[torch.Tensor, torch.Tensor] | None = None) -> HeldOut:
    """Hold out each `judged` (B, V) view of the fit at `state` (see the module docstring).

    Args:
        objective: the shared fit's objective (its targets with the sides it chose).
        state: where the shared fit ended.
        judged: (B, V) bool the views to hold out (fitted views of requests with enough).
        free: (B, P) bool the parameters the shared fit moved.
        body_sigmas: the robust scale (fraction of the view's size) of each step of the body
            and the other cameras without the view.
        camera_sigmas: the same of each step of the view's camera alone; its sides are chosen
            at the first.
        damping: the initial LM damping.
        max_step_rad: the trust region (`model.refine.solver`).
        sides: ``(flip, groups)`` (K,) of `KeypointRefiner`, or None: the sides as given.
    """
    b, v = judged.shape
    request, view = judged.nonzero(as_tuple=True)  # (R,), (R,)
    rows = request.shape[0]
    problem = problem_rows(objective.problem, request)
    held = torch.nn.functional.one_hot(view, v).bool() if rows else judged[:0]  # (R, V)
    weight = objective.weight[request]  # (R, V, K)
    others = Objective(objective.points, objective.config, problem,
                       weight * ~held[..., None], objective.betas0[request],
                       (objective.limit_lo, objective.limit_hi))
    start = State(*(_rows(x, request) for x in dataclasses.astuple(state)))
    no_body = torch.zeros(rows, NUM_BODY_PARAMS, dtype=torch.bool)
    cams = torch.cat([no_body, held[..., None].expand(rows, v, NUM_VIEW_PARAMS).flatten(1)],
                     dim=1)  # (R, P) the held-out view's camera
    steps = levenberg_marquardt(others, start, free[request] & ~cams, list(body_sigmas),
                                torch.full((rows,), damping, dtype=torch.float64), max_step_rad)
    r = torch.arange(rows)
    one = one_view(problem, view)
    alone = State(steps.state.d_pose, steps.state.betas, steps.state.d_rot[r, view][:, None],
                  steps.state.d_t[r, view][:, None])
    w1 = weight[r, view][:, None]  # (R, 1, K)
    if sides is not None and rows:
        projected = residuals(objective.points, one, alone) * one.size[..., None, None] \
            + one.target
        # the weights stand in for the confidences: a permutation keeps each view's sum
        target, w1 = choose_sides(one.target, w1, projected, one,
                                  torch.ones_like(w1[0, 0]), *sides,
                                  camera_sigmas[0] if camera_sigmas else body_sigmas[-1])
        one = dataclasses.replace(one, target=target)
    view_obj = Objective(objective.points, objective.config, one, w1,
                         objective.betas0[request], (objective.limit_lo, objective.limit_hi))
    cam_free = torch.cat([no_body, torch.ones(rows, NUM_VIEW_PARAMS, dtype=torch.bool)], dim=1)
    end = levenberg_marquardt(view_obj, alone, cam_free, list(camera_sigmas),
                              torch.full((rows,), damping, dtype=torch.float64), max_step_rad)
    return HeldOut(request, view, end.e2[:, 0], w1[:, 0], end.state)


def held_out_spread(held: HeldOut, shape: tuple[int, int], quantile: float) -> torch.Tensor:
    """(B, V) the `quantile` of each held-out view's residuals (NaN: not held out)."""
    err = torch.where(held.weight > 0, held.e2.sqrt(), torch.full_like(held.e2, float("nan")))
    spread = torch.full(shape, float("nan"), dtype=held.e2.dtype)
    spread[held.request, held.view] = err.nanquantile(quantile, dim=-1)
    return spread


def threshold_scale(disagreement_mm: torch.Tensor, pose_score: torch.Tensor,
                    detector_score: torch.Tensor, cfg: RefineConfig) -> torch.Tensor:
    """(B, V) the factor of each view's consistency threshold from its evidence, each
    (B, V) (NaN: unknown, a factor of 1): the disagreement (mm) of its single-view body
    with the fused one (`model.inference.disagreement`; the larger, the lower the
    threshold), and the keypoint model's pose and person scores in [0, 1] (the less sure,
    the higher), as ``RefineConfig.consistency_*`` weigh them. Clamped to [1/4, 4]."""
    log = torch.zeros(disagreement_mm.shape, dtype=torch.float64)
    for value, (exponent, ref), sign in (
            (disagreement_mm, cfg.consistency_disagreement, -1.0),
            (1.0 - pose_score, cfg.consistency_pose_score, 1.0),
            (1.0 - detector_score, cfg.consistency_detector_score, 1.0)):
        term = sign * exponent * (value.double().clamp_min(1e-4) / ref).log()
        log = log + term.nan_to_num(0.0, 0.0, 0.0)
    return log.exp().clamp(0.25, 4.0)


def worst_over(spread: torch.Tensor, fit: torch.Tensor, threshold: torch.Tensor) -> torch.Tensor:
    """(B, V) bool: the views of `spread` (B, V) above their `threshold` (B, V), at most the
    ``(n - 1) // 2`` furthest over it (by ratio) of a request's n fitted views `fit` (the
    majority defines the body)."""
    n = fit.sum(dim=1)  # (B,)
    ratio = spread.nan_to_num(-1.0) / threshold
    over = fit & (ratio > 1.0)
    order = torch.where(over, ratio, -1.0).argsort(dim=1, descending=True, stable=True)
    rank = order.argsort(dim=1, stable=True)
    return over & (rank < ((n - 1) // 2)[:, None])


def leave_out_inconsistent(objective: Objective, steps: Steps, fit: torch.Tensor,
                           free: torch.Tensor, cfg: RefineConfig,
                           sides: tuple[torch.Tensor, torch.Tensor] | None = None,
                           scale: torch.Tensor | None = None
                           ) -> tuple[torch.Tensor, Objective, Steps]:
    """The inconsistent views (B, V) of the shared fit that ended at `steps`, the objective of
    the consistent views, and where the fit ends.

    Every fitted view of a request of ``cfg.consistency_min_views`` or more fitted views is
    held out (`leave_one_out`, ``cfg.consistency_body_iterations`` and
    ``cfg.consistency_camera_iterations`` steps at ``cfg.robust_scale``); a view whose
    held-out residuals' ``cfg.consistency_quantile`` exceeds its request's threshold (in units
    of the view's size; ``cfg.consistency_thresholds`` by the request's fitted views) is
    inconsistent (`worst_over`). Those views are left out: the
    body is refitted without them (their cameras held), then their cameras alone to it (the
    body held), ``cfg.reject_iterations`` steps each. A request with none keeps its shared
    fit, so none depends on its batch. `fit` (B, V) are the fitted views, `free` (B, P) the
    parameters that may move, `sides` as `leave_one_out`'s, `scale` (B, V) each view's factor
    on its threshold (`threshold_scale`; None: 1).
    """
    b, v = fit.shape
    n = fit.sum(dim=1)  # (B,)
    judged = fit & (n >= cfg.consistency_min_views)[:, None]
    if not cfg.consistency_thresholds or not bool(judged.any()):
        return torch.zeros_like(fit), objective, steps
    table = torch.tensor(cfg.consistency_thresholds, dtype=torch.float64)
    threshold = table[(n - cfg.consistency_min_views).clamp(0, len(table) - 1)]  # (B,)
    threshold = threshold[:, None] * (1.0 if scale is None else scale)  # (B, V)
    sigma = cfg.robust_scale
    held = leave_one_out(objective, steps.state, judged, free,
                         [sigma] * cfg.consistency_body_iterations,
                         [sigma] * cfg.consistency_camera_iterations, cfg.damping,
                         cfg.max_step_rad, sides)
    spread = held_out_spread(held, (b, v), cfg.consistency_quantile)
    bad = worst_over(spread, judged, threshold)
    if not bool(bad.any()):
        return bad, objective, steps
    check = objective.with_parts(weight=objective.weight * ~bad[..., None])
    sigmas = [sigma] * cfg.reject_iterations
    no_body = torch.zeros(b, NUM_BODY_PARAMS, dtype=torch.bool)
    cams = torch.cat([no_body, bad[..., None].expand(b, v, NUM_VIEW_PARAMS).flatten(1)], dim=1)
    kept = bad.any(dim=1)  # (B,) requests that leave views out
    held_fixed = free & kept[:, None] & ~cams  # the body and the consistent cameras
    damping = torch.full_like(steps.damping, cfg.damping)  # the fit's own has shrunk
    out = levenberg_marquardt(check, steps.state, held_fixed, sigmas, damping, cfg.max_step_rad)
    out = levenberg_marquardt(objective, out.state, free & cams, sigmas, damping,
                              cfg.max_step_rad)
    out = Steps(select(kept, out.state, steps.state),
                torch.where(kept[:, None, None], out.e2, steps.e2),
                torch.where(kept, out.prior, steps.prior), steps.damping)
    return bad, check, out
