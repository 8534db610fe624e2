"""Plausibility priors of the refinement: soft joint limits on SMPL's local rotations.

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
