"""The weak 3D term: its closed-form Jacobian against autograd, and what it pulls."""

import dataclasses

import pytest
import torch

from model.body.smpl import SMPL
from model.geometry.rotation import matrix_to_axis_angle
from model.refine import KeypointRefiner, RefineConfig
from model.refine.body import KeypointBody
from model.refine.residuals import (
    NUM_BODY_PARAMS,
    NUM_VIEW_PARAMS,
    State,
    linearise_all,
    rotations,
)
from model.refine.so3 import rotvec_to_matrix
from model.refine.world import world_linearised, world_residuals, world_targets, world_value
from tests.support.refine import F64, Scene, make_scene, random_problem

PAIRS = torch.tensor([[0, 1], [1, 2], [4, 5], [11, 14], [14, 15], [3, 6]])


# torch's forward-mode vmap scripts a helper and warns that torch.jit.script is deprecated
@pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")
def test_world_jacobian_matches_autograd(body: SMPL) -> None:
    points = KeypointBody(body, body.h36m_regressor)
    b, v = 2, 3
    problem, state = random_problem(b, v, 17, torch.ones(b, v, dtype=F64), seed=3)
    g = torch.Generator().manual_seed(4)
    world = torch.randn(b, v, 17, 3, generator=g, dtype=F64)
    conf = torch.rand(b, v, 17, generator=g, dtype=F64)
    targets = world_targets(world, conf, conf > 0.2, PAIRS, 0.5, 0.3,
                            torch.tensor([True, False, False, True, False, True]), 0.2)

    def res(s: State) -> torch.Tensor:
        lin = linearise_all(points, problem, s)
        return world_residuals(targets, lin.x, rotations(problem, s).global_orient)[0]

    rots = rotations(problem, state)
    lin = linearise_all(points, problem, state, rots)
    (j_body, j_cam, r, _), upright = world_linearised(targets, lin.x, lin.dx,
                                                      rots.global_orient, rots.orient_jacobian)
    torch.testing.assert_close(r, res(state))
    # the upright prior: the x of each bone's unit direction, its Jacobian the same rows
    torch.testing.assert_close(upright[2], (r + targets.direction)[..., :1])
    assert upright[0].shape == (*r.shape[:-1], 1, NUM_BODY_PARAMS)

    def f(delta: torch.Tensor) -> torch.Tensor:  # the same delta for every request
        return res(state.step(delta.expand(b, -1)))

    p = NUM_BODY_PARAMS + NUM_VIEW_PARAMS * v
    jac = torch.autograd.functional.jacobian(f, torch.zeros(p, dtype=F64), vectorize=True,
                                             strategy="forward-mode")  # (B, V, M, 3, P)
    torch.testing.assert_close(j_body, jac[..., :NUM_BODY_PARAMS], rtol=1e-7, atol=1e-10)
    for view in range(v):
        lo = NUM_BODY_PARAMS + NUM_VIEW_PARAMS * view
        torch.testing.assert_close(j_cam[:, view], jac[:, view, ..., lo:lo + NUM_VIEW_PARAMS],
                                   rtol=1e-7, atol=1e-10)


def test_world_term_is_zero_at_its_own_bones_and_scale_free(body: SMPL) -> None:
    points = KeypointBody(body, body.h36m_regressor)
    problem, state = random_problem(1, 2, 17, torch.ones(1, 2, dtype=F64), seed=5)
    rots = rotations(problem, state)
    x = linearise_all(points, problem, state, rots).x
    seen = torch.einsum("bvrc,bkc->bvkr", rots.global_orient, x)  # each camera's axes
    conf = torch.ones(1, 2, 17, dtype=F64)
    for scale in (1.0, 0.7):  # the landmarks' scale does not enter
        targets = world_targets(scale * seen + 0.3, conf, conf > 0, PAIRS, 1.0, 0.3)
        assert float(world_value(targets, x, rots.global_orient).abs().max()) < 1e-20
    turned = torch.einsum("rc,bvkc->bvkr", rotvec_to_matrix(torch.tensor([0.3, 0.0, 0.0],
                                                                         dtype=F64)), seen)
    targets = world_targets(turned, conf, conf > 0, PAIRS, 1.0, 0.3)
    assert float(world_value(targets, x, rots.global_orient).min()) > 1e-3
    # a view without confident points has no term
    none = world_targets(turned, conf, torch.zeros_like(conf, dtype=torch.bool), PAIRS, 1.0,
                         0.3)
    assert float(none.weight.abs().max()) == 0.0


def root_error_deg(pred: torch.Tensor, true: torch.Tensor) -> float:
    return float(torch.rad2deg(matrix_to_axis_angle(pred @ true.transpose(-1, -2)).norm()))


def _camera_points(refiner: KeypointRefiner, scene: Scene) -> torch.Tensor:
    """(1, V, 17, 3) the true body's points in each camera's axes (up to a shift)."""
    rotmats = torch.cat([torch.eye(3, dtype=F64)[None, None], scene.body_pose], dim=1)
    x, _ = refiner.points(scene.betas, rotmats)
    return torch.einsum("bvrc,bkc->bvkr", scene.global_orient, x)


def test_the_3d_terms_turn_a_view_and_keep_a_request_apart_from_its_batch(body: SMPL) -> None:
    torso = torch.tensor([False, False, False, True, False, True])
    config = dataclasses.replace(RefineConfig(), world_weight=1.0)
    with_world = KeypointRefiner(body, body.h36m_regressor, config, world_pairs=(PAIRS, torso))
    plain = KeypointRefiner(body, body.h36m_regressor, RefineConfig())
    scene = make_scene(plain, body, num_views=3, seed=11)
    world = _camera_points(plain, scene)
    turn = rotvec_to_matrix(torch.tensor([0.35, 0.0, 0.0], dtype=F64))  # 20 deg of pitch
    world[0, 0] = world[0, 0] @ turn.T
    a = plain.refine(**scene.inputs(), world=world)  # no pairs: no 3D term
    b = with_world.refine(**scene.inputs(), world=world)
    moved = [root_error_deg(b.global_orient[0, v], a.global_orient[0, v]) for v in range(3)]
    # the turned landmarks turn their own view (17 of the 20 deg), the others through the body
    assert moved[0] > 10.0 > max(moved[1:])
    # the terms are per request: padded into a batch with another, the same answer
    upright = KeypointRefiner(body, body.h36m_regressor, dataclasses.replace(
        config, upright_weight=0.01), world_pairs=(PAIRS, torso))
    other = make_scene(plain, body, num_views=3, seed=12, perturb=2.0)
    alone = upright.refine(**scene.inputs(), world=world)
    batch = {k: torch.cat([v, other.inputs()[k]]) for k, v in scene.inputs().items()}
    together = upright.refine(**batch, world=torch.cat([world, _camera_points(plain, other)]))
    for field in ("betas", "body_pose", "global_orient", "translation"):
        torch.testing.assert_close(getattr(together, field)[:1], getattr(alone, field))
