"""The fit's decisions: a view's left/right sides chosen by the shared body, and a view the
shared body cannot explain (another person) left out of it and flagged inconsistent."""

import dataclasses
from typing import Any

import pytest
import torch

from model.body.smpl import SMPL
from model.geometry.rotation import matrix_to_axis_angle
from model.refine import KeypointRefiner, RefineConfig, Refinement
from model.refine.hypotheses import choose_sides
from model.refine.residuals import Problem
from tests.support.refine import F64, Scene, body_joints_mm, h36m_sides, make_scene, other_person

CONSISTENCY: dict[str, Any] = {"consistency_thresholds": (0.05,)}


def refiner_with(body: SMPL, **config: Any) -> KeypointRefiner:
    return KeypointRefiner(body, body.h36m_regressor,
                           dataclasses.replace(RefineConfig(), **config), sides=h36m_sides())


def root_error_deg(pred: torch.Tensor, true: torch.Tensor) -> float:
    return float(torch.rad2deg(matrix_to_axis_angle(pred @ true.transpose(-1, -2)).norm()))


def body_error_mm(body: SMPL, out: Refinement, scene: Scene) -> float:
    diff = (body_joints_mm(body, out.betas, out.body_pose)
            - body_joints_mm(body, scene.betas, scene.body_pose))
    return float(diff.norm(dim=-1).mean())


def legs_swapped(scene: Scene, view: int) -> torch.Tensor:
    flip, groups = h36m_sides()
    kp = scene.keypoints_2d.clone()
    legs = (groups == 1).nonzero().flatten()
    kp[0, view, legs] = scene.keypoints_2d[0, view, flip[legs]]
    return kp


def test_choose_sides_takes_the_mirror_that_the_body_explains(body: SMPL) -> None:
    flip, groups = h36m_sides()
    truth = torch.rand(1, 2, 17, 2, dtype=F64) * 100.0
    given = truth.clone()
    given[0, 1] = truth[0, 1, flip]  # view 1: every side swapped
    conf = torch.ones(1, 2, 17, dtype=F64)
    problem = Problem(torch.eye(3, dtype=F64).expand(1, 23, 3, 3),
                      torch.eye(3, dtype=F64).expand(1, 2, 3, 3), torch.ones(1, 2, 3, dtype=F64),
                      torch.ones(1, 2, dtype=F64), torch.zeros(1, 2, 2, dtype=F64),
                      torch.full((1, 2), 100.0, dtype=F64), given, torch.ones(1, 2, dtype=F64))
    target, chosen_conf = choose_sides(given, conf, truth, problem, torch.ones(17, dtype=F64),
                                       flip, groups, 0.2)
    torch.testing.assert_close(target, truth)  # the middle joints are their own mirror
    assert torch.equal(chosen_conf, conf)


def test_a_view_with_its_legs_swapped_is_set_right(body: SMPL) -> None:
    scene = make_scene(refiner_with(body), body, num_views=4, seed=21)
    kp = legs_swapped(scene, 2)
    plain = refiner_with(body).refine(**scene.inputs(keypoints_2d=kp))
    sided = refiner_with(body, swap_at=(0,)).refine(**scene.inputs(keypoints_2d=kp))
    assert sided.sides_swapped.tolist() == [[False, False, True, False]]
    assert not bool(plain.sides_swapped.any())
    assert float(sided.error_after_px[0, 2]) < 2.0 < float(plain.error_after_px[0, 2])
    clean = refiner_with(body, swap_at=(0,)).refine(**scene.inputs())
    assert not bool(clean.sides_swapped.any())  # nothing to swap: the sides stay
    torch.testing.assert_close(clean.body_pose, refiner_with(body).refine(
        **scene.inputs()).body_pose)


def test_one_view_keeps_its_sides_below_swap_min_views(body: SMPL) -> None:
    scene = make_scene(refiner_with(body), body, num_views=1, seed=22)
    kp = legs_swapped(scene, 0)
    assert bool(refiner_with(body, swap_at=(0,)).refine(
        **scene.inputs(keypoints_2d=kp)).sides_swapped.all())
    assert not bool(refiner_with(body, swap_at=(0,), swap_min_views=2).refine(
        **scene.inputs(keypoints_2d=kp)).sides_swapped.any())


def test_a_view_of_another_person_is_inconsistent_and_left_out(body: SMPL) -> None:
    refiner = refiner_with(body, **CONSISTENCY)
    scene = make_scene(refiner, body, num_views=4, seed=23)
    clean = refiner.refine(**scene.inputs())
    assert bool(clean.consistent.all())
    mixed = refiner.refine(**scene.inputs(keypoints_2d=other_person(refiner, scene, 3)))
    assert mixed.consistent.tolist() == [[True, True, True, False]]
    assert bool(mixed.view_applied[0, 3])  # its camera fitted alone to the shared body
    three = refiner.refine(**{k: v[:, :3] if k not in ("betas", "body_pose") else v
                              for k, v in scene.inputs().items()})
    ignored = refiner_with(body).refine(
        **scene.inputs(keypoints_2d=other_person(refiner, scene, 3)))
    assert bool(ignored.consistent.all())  # not judged without the thresholds
    # the robust fit hardly follows a view that far off: the body is about the three
    # consistent views' with it and without it
    errors = [body_error_mm(body, r, scene) for r in (mixed, three, ignored)]
    assert errors[0] < errors[1] + 5.0 and errors[0] <= errors[2] + 0.5
    for v in range(3):
        assert root_error_deg(mixed.global_orient[0, v], scene.global_orient[0, v]) < 4.0


def test_two_views_are_not_judged(body: SMPL) -> None:
    refiner = refiner_with(body, **CONSISTENCY)
    scene = make_scene(refiner, body, num_views=2, seed=24)
    out = refiner.refine(**scene.inputs(keypoints_2d=other_person(refiner, scene, 1)))
    assert bool(out.consistent.all())


@pytest.mark.parametrize("config", [{"swap_at": (0,)}, CONSISTENCY])
def test_a_decided_request_does_not_depend_on_its_batch(body: SMPL,
                                                        config: dict[str, Any]) -> None:
    refiner = refiner_with(body, swap_at=(0,), **CONSISTENCY) if "swap_at" not in config \
        else refiner_with(body, **config)
    mixed_scene = make_scene(refiner, body, num_views=4, seed=25)
    mixed = mixed_scene.inputs(keypoints_2d=other_person(refiner, mixed_scene, 3))
    mixed["keypoints_2d"] = legs_swapped(dataclasses.replace(
        mixed_scene, keypoints_2d=mixed["keypoints_2d"]), 1)
    clean = make_scene(refiner, body, num_views=4, seed=26, perturb=2.0).inputs()
    alone = refiner.refine(**clean)
    together = refiner.refine(**{k: torch.cat([mixed[k], clean[k]]) for k in clean})
    for field in ("betas", "body_pose", "global_orient", "translation", "error_after_px"):
        torch.testing.assert_close(getattr(together, field)[1:], getattr(alone, field))
    assert torch.equal(together.consistent[1:], alone.consistent)
    assert torch.equal(together.sides_swapped[1:], alone.sides_swapped)
