"""Which side is which, and which views the shared body explains: the fit's two decisions.

**Sides.** A keypoint model sometimes swaps the body's left and right (of the arms, of the
legs, or of the whole body when it takes the back for the front). With ``flip`` (K,), the
index of each target point's mirror (itself for a central point) and ``groups`` (K,), the
group a point's side goes with (-1: never swapped), `choose_sides` compares, per view and
group, the robust cost of the keypoints as given against the cost with each left/right pair
exchanged, at the current body and camera, and takes the cheaper: the other views' fit of
the shared body decides a view's sides.

**Consistency.** A view whose keypoints the shared body misses widely (the
``consistency_quantile`` of its points' residuals, in units of the view's size, above
``consistency_candidate`` and ``consistency_ratio`` times the request's median view) is left out
(`leave_out_inconsistent`): the body is refitted without it and its camera alone to that body;
if it is still off (``consistency_threshold``), it is inconsistent, otherwise the request goes
back to its shared fit. Judged from ``consistency_min_views`` fitted views on, at most the worst
``(n - 1) // 2`` of a request's n (the majority defines the body).
"""

import torch

from model.refine.config import RefineConfig
from model.refine.objective import Objective, geman_mcclure
from model.refine.residuals import NUM_BODY_PARAMS, NUM_VIEW_PARAMS, Problem
from model.refine.solver import Steps, levenberg_marquardt, select


def choose_sides(target0: torch.Tensor, conf0: torch.Tensor, projected: torch.Tensor,
                 problem: Problem, point_weights: torch.Tensor, flip: torch.Tensor,
                 groups: torch.Tensor, sigma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The targets and confidences with each view's groups swapped where that fits better.

    Args:
        target0: (B, V, K, 2) the keypoints as the model gave them, pixels.
        conf0: (B, V, K) their confidences (0: missing).
        projected: (B, V, K, 2) the body's points through each view's camera now, pixels.
        problem: the batch (its view sizes normalise the residuals).
        point_weights: (K,) the data term's weight of each body point.
        flip: (K,) int64 the mirror of each point.
        groups: (K,) int64 the side group of each point, -1 for none.
        sigma: the robust scale the two hypotheses are compared at.

    Returns:
        (B, V, K, 2) targets and (B, V, K) confidences, each view's groups as chosen.
    """
    swap = side_swaps(target0, conf0, projected, problem, point_weights, flip, groups, sigma)
    return (torch.where(swap[..., None], target0[:, :, flip], target0),
            torch.where(swap, conf0[:, :, flip], conf0))


def side_swaps(target0: torch.Tensor, conf0: torch.Tensor, projected: torch.Tensor,
               problem: Problem, point_weights: torch.Tensor, flip: torch.Tensor,
               groups: torch.Tensor, sigma: float) -> torch.Tensor:
    """(B, V, K) bool: the points `choose_sides` takes from their mirror (arguments as
    there)."""
    size = problem.size[..., None]  # (B, V, 1)

    def cost(target: torch.Tensor, conf: torch.Tensor) -> torch.Tensor:
        e2 = ((projected - target) / size[..., None]).square().sum(dim=-1)  # (B, V, K)
        return conf * point_weights * geman_mcclure(e2, sigma)

    kept, crossed = cost(target0, conf0), cost(target0[:, :, flip], conf0[:, :, flip])
    swap = torch.zeros_like(conf0, dtype=torch.bool)
    for g in sorted(set(groups.tolist())):
        if g < 0:
            continue
        member = groups == g
        better = crossed[..., member].sum(dim=-1) < kept[..., member].sum(dim=-1)  # (B, V)
        swap |= better[..., None] & member
    return swap


def inconsistent_views(spread: torch.Tensor, fit: torch.Tensor, threshold: float,
                       ratio: float, min_views: int) -> torch.Tensor:
    """(B, V) bool: the views the shared body does not explain.

    Args:
        spread: (B, V) each view's residual spread after the fit (NaN: none).
        fit: (B, V) bool the fitted views.
        threshold: the largest spread a consistent view has, in units of the view's size.
        ratio: nor more than this many times the median spread of the request's fitted views.
        min_views: judge only requests with at least this many fitted views.
    """
    n = fit.sum(dim=1)  # (B,)
    value = torch.where(fit, spread.nan_to_num(0.0), torch.full_like(spread, float("nan")))
    typical = value.nanmedian(dim=1).values.nan_to_num(0.0)  # (B,)
    over = (fit & (value > threshold) & (value > ratio * typical[:, None])
            & (n >= min_views)[:, None])
    # at most (n - 1) // 2 views per request, the worst first
    order = torch.where(over, value, -1.0).argsort(dim=1, descending=True, stable=True)
    rank = order.argsort(dim=1, stable=True)
    return over & (rank < ((n - 1) // 2)[:, None])


def view_spread(e2: torch.Tensor, weighted: torch.Tensor, quantile: float) -> torch.Tensor:
    """(B, V) the `quantile` of each view's residuals ``sqrt(e2)`` (B, V, K) over its
    `weighted` points (NaN: none)."""
    err = torch.where(weighted, e2.sqrt(), torch.full_like(e2, float("nan")))
    return err.nanquantile(quantile, dim=-1)


def leave_out_inconsistent(objective: Objective, steps: Steps, fit: torch.Tensor,
                           free: torch.Tensor, cfg: RefineConfig
                           ) -> tuple[torch.Tensor, Objective, Steps]:
    """The inconsistent views (B, V) of the fit that ended at `steps`, the objective of the
    consistent views, and where the fit ends.

    Candidates are the views whose residual spread (`view_spread`) after the shared fit is
    above ``cfg.consistency_candidate``; they are left out: the body is refitted without them
    (their cameras held), then their cameras alone to it (the body held), each for
    ``cfg.reject_iterations`` steps. A candidate whose spread is then still above
    ``cfg.consistency_threshold`` is inconsistent; a request with none goes back to its shared
    fit. `fit` (B, V) are the fitted views, `free` (B, P) the parameters that may move; a
    request without candidates is not moved, so none depends on its batch.
    """
    b, v = fit.shape
    spread = view_spread(steps.e2, objective.weight > 0, cfg.consistency_quantile)
    cand = inconsistent_views(spread, fit, cfg.consistency_candidate, cfg.consistency_ratio,
                              cfg.consistency_min_views)
    if not bool(cand.any()):
        return cand, objective, steps
    check = objective.with_parts(weight=objective.weight * ~cand[..., None])
    sigmas = [cfg.robust_scale] * cfg.reject_iterations
    no_body = torch.zeros(b, NUM_BODY_PARAMS, dtype=torch.bool)
    cams = torch.cat([no_body, cand[..., None].expand(b, v, NUM_VIEW_PARAMS).flatten(1)], dim=1)
    held = free & cand.any(dim=1, keepdim=True) & ~cams  # the body and the consistent cameras
    damping = torch.full_like(steps.damping, cfg.damping)  # the fit's own has shrunk
    out = levenberg_marquardt(check, steps.state, held, sigmas, damping, cfg.max_step_rad)
    out = levenberg_marquardt(objective, out.state, free & cams, sigmas, damping,
                              cfg.max_step_rad)
    after = view_spread(out.e2, objective.weight > 0, cfg.consistency_quantile)
    bad = cand & inconsistent_views(after, fit, cfg.consistency_threshold,
                                    cfg.consistency_ratio, cfg.consistency_min_views)
    kept = bad.any(dim=1)  # (B,) requests that keep the refit
    out = Steps(select(kept, out.state, steps.state),
                torch.where(kept[:, None, None], out.e2, steps.e2),
                torch.where(kept, out.prior, steps.prior), steps.damping)
    left_out = cand & kept[:, None]
    return bad, objective.with_parts(weight=objective.weight * ~left_out[..., None]), out
