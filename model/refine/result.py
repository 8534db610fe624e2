"""What the keypoint fit returns: `Refinement`, and the reasons it gives per view."""

from dataclasses import dataclass

import torch

from model.inference.choices import RefineReason

# The fit's reasons (of `model.inference.choices.RefineReason`, the one list of them)
REFINED: RefineReason = "refined"  # the view's camera (and the shared body) were refined
TOO_FEW_KEYPOINTS: RefineReason = "too_few_keypoints"  # the view kept the network's camera
NOT_IMPROVED: RefineReason = "not_improved"  # the objective did not fall: the estimate was kept


@dataclass(frozen=True)
class Refinement:
    """The refined estimate of a batch of requests (padded like the input) and diagnostics.

    Frames as the module docstring; entries at padded views are the input's.
    """

    betas: torch.Tensor  # (B, 10)
    body_pose: torch.Tensor  # (B, 23, 3, 3) local rotations
    global_orient: torch.Tensor  # (B, V, 3, 3) root orientation R_v in each camera
    translation: torch.Tensor  # (B, V, 3) t_v, metres: X_cam = R_v (X - J0) + J0 + t_v
    body_applied: torch.Tensor  # (B,) bool: betas and body_pose were changed
    view_applied: torch.Tensor  # (B, V) bool: the view's camera was changed
    num_keypoints: torch.Tensor  # (B, V) int64 confident keypoints of the view
    error_before_px: torch.Tensor  # (B, V) median reprojection error of those, px (NaN: none)
    error_after_px: torch.Tensor  # (B, V) the same for the result
    loss_before: torch.Tensor  # (B,) objective at the network's estimate
    loss_after: torch.Tensor  # (B,) objective at the fit's end (before any revert)
    consistent: torch.Tensor  # (B, V) bool: the shared body explains the view's keypoints
    sides_swapped: torch.Tensor  # (B, V) bool: some side group's keypoints were swapped
    reasons: tuple[tuple[RefineReason, ...], ...]  # per request, per real view: REFINED, ...
    iterations: int  # Levenberg-Marquardt iterations run
    time_ms: float  # wall time of the whole call
