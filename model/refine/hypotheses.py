"""Which side is which: the fit's decision of each view's left and right.

**Sides.** A keypoint model sometimes swaps the body's left and right (of the arms, of the
legs, or of the whole body when it takes the back for the front). With ``flip`` (K,), the
index of each target point's mirror (itself for a central point) and ``groups`` (K,), the
group a point's side goes with (-1: never swapped), `choose_sides` compares, per view and
group, the robust cost of the keypoints as given against the cost with each left/right pair
exchanged, at the current body and camera, and takes the cheaper: the other views' fit of
the shared body decides a view's sides.

Which views the shared body explains is `model.refine.consistency`'s.
"""

import torch

from model.refine.objective import geman_mcclure
from model.refine.residuals import Problem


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

