"""The closed-form Jacobian of the reprojection residuals against autograd; SO(3) helpers."""

import pytest
import torch

from model.body.smpl import SMPL
from model.refine.body import KeypointBody
from model.refine.priors import (
    joint_limit_bounds,
    joint_limit_jacobian,
    joint_limit_penalty,
    joint_limit_residuals,
)
from model.refine.residuals import NUM_BODY_PARAMS, NUM_VIEW_PARAMS, linearise
from model.refine.residuals import residuals as reprojection
from model.refine.so3 import exp_and_right_jacobian, right_jacobian, rotvec_to_matrix, skew
from tests.support.refine import F64, random_problem


# torch's forward-mode vmap scripts a helper and warns that torch.jit.script is deprecated
@pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")
def test_jacobian_matches_autograd(body: SMPL) -> None:
    points = KeypointBody(body, body.h36m_regressor)
    b, v = 2, 3
    problem, state = random_problem(b, v, 17, torch.ones(b, v, dtype=F64), seed=0)
    res, j_body, j_cam = linearise(points, problem, state)
    torch.testing.assert_close(res, reprojection(points, problem, state))

    def f(delta: torch.Tensor) -> torch.Tensor:  # the same delta for every request
        return reprojection(points, problem, state.step(delta.expand(b, -1)))

    p = NUM_BODY_PARAMS + NUM_VIEW_PARAMS * v
    jac = torch.autograd.functional.jacobian(f, torch.zeros(p, dtype=F64), vectorize=True,
                                             strategy="forward-mode")  # (B, V, K, 2, P)
    torch.testing.assert_close(j_body, jac[..., :NUM_BODY_PARAMS], rtol=1e-7, atol=1e-10)
    for view in range(v):
        lo = NUM_BODY_PARAMS + NUM_VIEW_PARAMS * view
        torch.testing.assert_close(j_cam[:, view], jac[:, view, ..., lo:lo + NUM_VIEW_PARAMS],
                                   rtol=1e-7, atol=1e-10)
        others = [u for u in range(v) if u != view]  # a camera moves only its own view
        assert jac[:, others, ..., lo:lo + NUM_VIEW_PARAMS].abs().max() == 0.0


def test_so3_jacobians() -> None:
    g = torch.Generator().manual_seed(1)
    w = torch.randn(5, 3, generator=g, dtype=F64)
    w[0] = 0.0
    w[1] *= 1e-4  # the small-angle series
    e = 1e-6 * torch.randn(5, 3, generator=g, dtype=F64)
    r = rotvec_to_matrix(w)
    torch.testing.assert_close(rotvec_to_matrix(w + e), r @ rotvec_to_matrix(
        (right_jacobian(w) @ e[..., None])[..., 0]), rtol=0.0, atol=1e-11)
    j_l = right_jacobian(w).transpose(-1, -2)  # J_l = J_r^T
    torch.testing.assert_close(rotvec_to_matrix(w + e), rotvec_to_matrix(
        (j_l @ e[..., None])[..., 0]) @ r, rtol=0.0, atol=1e-11)
    both = exp_and_right_jacobian(w)
    torch.testing.assert_close(both[0], r, rtol=0.0, atol=0.0)
    torch.testing.assert_close(both[1], right_jacobian(w), rtol=0.0, atol=0.0)
    torch.testing.assert_close(r @ r.transpose(-1, -2), torch.eye(3, dtype=F64).expand(5, 3, 3))
    x = torch.randn(5, 3, generator=g, dtype=F64)
    torch.testing.assert_close((skew(w) @ x[..., None])[..., 0], torch.linalg.cross(w, x))


def test_joint_limits() -> None:
    lo, hi = joint_limit_bounds()
    rest = torch.eye(3, dtype=F64).expand(1, 23, 3, 3)
    assert float(joint_limit_penalty(rest, lo, hi)[0]) == 0.0
    knee = 3  # left_knee in body_pose (SMPL joint 4)
    flexed = torch.zeros(2, 23, 3, dtype=F64)
    flexed[0, knee, 0] = 1.5  # bent 86 deg the right way
    flexed[1, knee, 0] = -0.5  # bent 29 deg backwards: 19 deg beyond the 10 deg slack
    penalty = joint_limit_penalty(rotvec_to_matrix(flexed), lo, hi)
    assert float(penalty[0]) == 0.0
    assert float(penalty[1]) > 0.1 ** 2

    d = 0.3 * torch.randn(2, 23, 3, generator=torch.Generator().manual_seed(2), dtype=F64)
    pose0 = rotvec_to_matrix(flexed)
    pose = pose0 @ rotvec_to_matrix(d)
    jac = joint_limit_jacobian(pose, right_jacobian(d), lo, hi)
    auto = torch.autograd.functional.jacobian(
        lambda x: joint_limit_residuals(pose0 @ rotvec_to_matrix(x), lo, hi), d)
    per_joint = torch.stack([auto[b, j, :, b, j] for b in range(2) for j in range(23)])
    torch.testing.assert_close(jac.reshape(-1, 3, 3), per_joint)
