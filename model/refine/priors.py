"""Plausibility priors of the refinement: soft joint limits on SMPL's local rotations, and the
mean legs a fit starts from where no keypoint sees them (`complete_unseen_legs`).

The limits follow the synthetic pose prior's anatomy (`model.data.anatomy.PARAM_LIMITS`, the
same joint axes: SMPL's T-pose frames, x to the body's left, y up, z forwards), written as
bounds on each joint's local rotation vector (axis-angle components, radians). A hinge
(knee, elbow) may bend one way only and hardly about its other axes; the spine and neck
joints take their share of the trunk's flexion, lean and twist. Hips and shoulders (cones in
`anatomy`, not boxes) are left to the prior towards the network's estimate.

The penalty is a squared hinge beyond the bounds, zero inside: ``sum relu(lo - a)^2 +
relu(a - hi)^2`` over the bounded components, with ``a = sin(angle) axis``, the vee of the
rotation's skew part ``(R - R^T) / 2``: three subtractions instead of a logarithm. It equals the
rotation vector to 1% up to 14 degrees and keeps its sign up to 180, so the small bounds (a
hinge's off-axis range, the wrong way of a hinge) are exact enough and the large ones (a knee's
150 degrees) never bind.
"""

import math

import torch

from model.body.joints import SMPL_JOINT_NAMES
from model.geometry.rotation import axis_angle_to_matrix

_SLACK_DEG = 10.0  # room beyond the anatomical ranges: the network and the fit are not exact


def _deg(lo: float, hi: float) -> tuple[float, float]:
    return (math.radians(lo - _SLACK_DEG), math.radians(hi + _SLACK_DEG))


# joint -> bounds of the rotation vector's (x, y, z) components. anatomy: knee = Rx(+knee),
# left elbow = Ry(-elbow) (the right one mirrored: Ry(+elbow)), both in [0, 150] deg; the spine
# joints take 0.35 / 0.3 / 0.35 of spine flexion (x: -30..90), twist (y: +-45) and lean
# (z: -+35); neck and head half of neck flexion (-50..60), twist (+-70) and lean (+-40);
# ankles: flexion -45..30 about -x, inversion -20..25 about -z.
_LIMITS_DEG: dict[str, tuple[tuple[float, float], ...]] = {
    "left_knee": ((0.0, 150.0), (0.0, 0.0), (0.0, 0.0)),
    "right_knee": ((0.0, 150.0), (0.0, 0.0), (0.0, 0.0)),
    "left_elbow": ((0.0, 0.0), (-150.0, 0.0), (0.0, 0.0)),
    "right_elbow": ((0.0, 0.0), (0.0, 150.0), (0.0, 0.0)),
    "spine1": ((-10.5, 31.5), (-15.75, 15.75), (-12.25, 12.25)),
    "spine2": ((-9.0, 27.0), (-13.5, 13.5), (-10.5, 10.5)),
    "spine3": ((-10.5, 31.5), (-15.75, 15.75), (-12.25, 12.25)),
    "neck": ((-25.0, 30.0), (-35.0, 35.0), (-20.0, 20.0)),
    "head": ((-25.0, 30.0), (-35.0, 35.0), (-20.0, 20.0)),
    "left_ankle": ((-30.0, 45.0), (-20.0, 20.0), (-25.0, 20.0)),
    "right_ankle": ((-30.0, 45.0), (-20.0, 20.0), (-20.0, 25.0)),
}


def joint_limit_bounds(dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """(23, 3) lower and upper bounds of the body joints' rotation vectors, radians.

    Joints without limits get -inf / +inf.
    """
    lo = torch.full((len(SMPL_JOINT_NAMES) - 1, 3), -math.inf, dtype=torch.float64)
    hi = torch.full_like(lo, math.inf)
    for name, bounds in _LIMITS_DEG.items():
        j = SMPL_JOINT_NAMES.index(name) - 1  # body_pose omits the root
        for c, (low, high) in enumerate(bounds):
            lo[j, c], hi[j, c] = _deg(low, high)
    return lo.to(dtype), hi.to(dtype)


def rotation_vee(rotmat: torch.Tensor) -> torch.Tensor:
    """``sin(angle) axis`` of rotations (..., 3, 3): the vee of ``(R - R^T) / 2``, (..., 3)."""
    r = rotmat
    return 0.5 * torch.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                              r[..., 1, 0] - r[..., 0, 1]], dim=-1)


def joint_limit_penalty(body_pose: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor
                        ) -> torch.Tensor:
    """Squared distance outside the joint limits.

    Args:
        body_pose: (B, 23, 3, 3) local rotations.
        lo, hi: (23, 3) bounds from `joint_limit_bounds`, radians.

    Returns:
        (B,) sum over joints and components of ``relu(lo - a)^2 + relu(a - hi)^2`` with
        ``a = rotation_vee(body_pose)``.
    """
    return joint_limit_residuals(body_pose, lo, hi).square().sum(dim=(1, 2))


def joint_limit_residuals(body_pose: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor
                          ) -> torch.Tensor:
    """Signed distance beyond the limits, for Gauss-Newton: (B, 23, 3).

    ``min(a - lo, 0) + max(a - hi, 0)`` with ``a = rotation_vee(body_pose)``; its squares
    summed are `joint_limit_penalty`.
    """
    a = rotation_vee(body_pose)
    return (a - lo).clamp_max(0.0) + (a - hi).clamp_min(0.0)


def joint_limit_jacobian(body_pose: torch.Tensor, pose_jacobian: torch.Tensor,
                         lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """d `joint_limit_residuals` / d d_pose per joint, (B, 23, 3, 3).

    For ``body_pose = theta0 exp(d_pose)``, with ``d vee(R exp(e)) / de = (tr(R) I - R^T) / 2``
    and `pose_jacobian` the right Jacobian of SO(3) at d_pose, ``J_r(d_pose)``.
    """
    a = rotation_vee(body_pose)
    outside = ((a < lo) | (a > hi)).to(a.dtype)[..., None]  # (B, 23, 3, 1)
    trace = body_pose.diagonal(dim1=-2, dim2=-1).sum(dim=-1)[..., None, None]
    d_vee = 0.5 * (trace * torch.eye(3, dtype=a.dtype) - body_pose.transpose(-1, -2))
    return outside * (d_vee @ pose_jacobian)


# The legs' local rotations (axis-angle, radians) where no keypoint sees them: the chordal mean
# of 20000 draws of the renders' pose prior (`bench/truncation_bounds.py --legs-only`), for
# SMPL's body_pose rows (joint - 1) of the hips, knees, ankles and feet. On close-ups the
# network's legs below the frame are further from the truth than these
# (bench/results/truncation.md, "Legs below the frame").
MEAN_LEGS_AA: dict[int, tuple[float, float, float]] = {
    0: (-0.333, -0.001, 0.068),  # left_hip: the thigh 19 degrees forwards
    1: (-0.331, 0.0, -0.067),  # right_hip
    3: (0.650, 0.0, 0.0),  # left_knee: bent 37 degrees
    4: (0.654, 0.0, 0.0),  # right_knee
    6: (0.038, 0.0, -0.002),  # left_ankle
    7: (0.039, 0.0, 0.002),  # right_ankle
    9: (-0.006, 0.0, 0.0),  # left_foot
    10: (-0.009, 0.0, 0.0),  # right_foot
}
_HIP_ROWS = (0, 1)  # left, right
_BELOW_KNEE_ROWS = ((3, 6, 9), (4, 7, 10))  # a side's knee, ankle and foot


def complete_unseen_legs(body_pose: torch.Tensor, knee_unseen: torch.Tensor,
                         ankle_unseen: torch.Tensor) -> torch.Tensor:
    """The body pose with its unobserved legs at the prior's mean (`MEAN_LEGS_AA`).

    Args:
        body_pose: (B, 23, 3, 3) local rotations (not changed).
        knee_unseen: (B, 2) bool, left and right: no view sees the knee; that side's hip
            takes the mean (the hip's rotation places the knee).
        ankle_unseen: (B, 2) bool: no view sees the ankle (nor the foot); that side's knee,
            ankle and foot take the mean.

    Returns:
        A new (B, 23, 3, 3).
    """
    out = body_pose.clone()
    rows = list(MEAN_LEGS_AA)
    mean = axis_angle_to_matrix(torch.tensor([MEAN_LEGS_AA[r] for r in rows],
                                             dtype=body_pose.dtype, device=body_pose.device))
    means = dict(zip(rows, mean, strict=True))
    for side in (0, 1):
        for unseen, side_rows in ((knee_unseen, (_HIP_ROWS[side],)),
                                  (ankle_unseen, _BELOW_KNEE_ROWS[side])):
            for r in side_rows:
                out[:, r] = torch.where(unseen[:, side, None, None], means[r], out[:, r])
    return out
