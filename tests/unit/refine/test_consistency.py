"""Leave-one-out: the body of a request's other views against each view's keypoints."""

from typing import Any

import torch

from model.body.smpl import SMPL
from model.refine import KeypointRefiner, RefineConfig
from model.refine.consistency import (
    HeldOut,
    held_out_spread,
    leave_one_out,
    threshold_scale,
    worst_over,
)
from tests.support.refine import F64, Scene, h36m_sides, make_scene, other_person


def held_out_rows(refiner: KeypointRefiner, inputs: dict[str, Any]) -> HeldOut:
    """Every view held out, from the estimate `inputs` starts at (the objective and the free
    parameters as the refiner sets them up)."""
    setup = refiner._setup(*(inputs[k] for k in (
        "betas", "body_pose", "global_orient", "translation", "focal", "principal_point",
        "view_mask", "keypoints_2d", "confidence")), None)
    b, v = setup.mask.shape
    state = refiner._zero_state(setup.objective.betas0, b, v)
    return leave_one_out(setup.objective, state, setup.fit, setup.free, [0.03] * 4,
                         [0.03] * 4, 1e-2, 1.0, h36m_sides())


def held_out(refiner: KeypointRefiner, inputs: dict[str, Any]) -> torch.Tensor:
    """(B, V) the held-out q75 of every view (`held_out_rows`)."""
    b, v = inputs["view_mask"].shape
    return held_out_spread(held_out_rows(refiner, inputs), (b, v), 0.75)


def at_truth(scene: Scene, **changes: torch.Tensor) -> dict[str, torch.Tensor]:
    return scene.inputs(start=False, **changes)


def test_a_view_of_another_person_stands_out_held_out(body: SMPL,
                                                      refiner: KeypointRefiner) -> None:
    scene = make_scene(refiner, body, num_views=4, seed=31)
    clean = held_out(refiner, at_truth(scene))
    assert float(clean.max()) < 1e-3  # the truth explains every view
    mixed = held_out(refiner, at_truth(scene, keypoints_2d=other_person(refiner, scene, 3)))
    assert float(mixed[0, 3]) > 0.03
    assert float(mixed[0, 3]) > 3.0 * float(mixed[0, :3].max())


def test_the_held_out_body_does_not_see_the_view(body: SMPL,
                                                 refiner: KeypointRefiner) -> None:
    scene = make_scene(refiner, body, num_views=4, seed=35)
    first = other_person(refiner, scene, 3)
    second = first.clone()
    second[0, 3] = scene.keypoints_2d[0, 3] + 40.0  # another wrong view 3
    rows = [held_out_rows(refiner, scene.inputs(keypoints_2d=kp)) for kp in (first, second)]
    last = [int((r.view == 3).nonzero()) for r in rows]
    torch.testing.assert_close(rows[0].state.d_pose[last[0]], rows[1].state.d_pose[last[1]])
    torch.testing.assert_close(rows[0].state.betas[last[0]], rows[1].state.betas[last[1]])
    assert not torch.equal(rows[0].state.d_rot[last[0]], rows[1].state.d_rot[last[1]])


def test_each_held_out_row_is_its_own(body: SMPL, refiner: KeypointRefiner) -> None:
    scene = make_scene(refiner, body, num_views=4, seed=32)
    other = make_scene(refiner, body, num_views=4, seed=33, perturb=2.0)
    mixed = scene.inputs(keypoints_2d=other_person(refiner, scene, 2))
    clean = other.inputs()
    alone = held_out(refiner, clean)
    together = held_out(refiner, {k: torch.cat([mixed[k], clean[k]]) for k in clean})
    torch.testing.assert_close(together[1:], alone)


def test_worst_over_leaves_a_majority() -> None:
    spread = torch.tensor([[0.01, 0.5, 0.4, 0.01], [0.01, 0.2, 0.01, 0.01],
                           [0.3, 0.3, float("nan"), 0.0]])
    fit = torch.tensor([[True] * 4, [True] * 4, [True, True, False, False]])
    out = worst_over(spread, fit, torch.full((3, 4), 0.1))
    assert out.tolist() == [[False, True, False, False], [False, True, False, False],
                            [False] * 4]


def test_worst_over_ranks_by_how_far_over_its_own_threshold() -> None:
    # view 2 has the larger residual, but view 1 is further over its (lower) threshold
    spread = torch.tensor([[0.01, 0.3, 0.4, 0.01]])
    threshold = torch.tensor([[0.1, 0.1, 0.35, 0.1]])
    out = worst_over(spread, torch.ones(1, 4, dtype=torch.bool), threshold)
    assert out.tolist() == [[False, True, False, False]]


def test_threshold_scale_follows_the_evidence() -> None:
    cfg = RefineConfig(consistency_disagreement=(1.0, 60.0), consistency_pose_score=(0.5, 1e-2),
                       consistency_detector_score=(1.0, 0.1))
    nan = float("nan")
    apart = torch.tensor([[60.0, 120.0, 30.0, nan, 60.0, 60.0, 1e6]], dtype=F64)
    pose = torch.tensor([[0.99, 0.99, 0.99, nan, 0.96, 0.99, 0.99]], dtype=F64)
    person = torch.tensor([[0.9, 0.9, 0.9, nan, 0.9, 0.8, 0.9]], dtype=F64)
    scale = threshold_scale(apart, pose, person, cfg)
    # at the references 1; twice the disagreement halves it; unknown evidence leaves it at 1;
    # a less sure keypoint model raises it; clamped at 1/4
    torch.testing.assert_close(scale, torch.tensor([[1.0, 0.5, 2.0, 1.0, 2.0, 2.0, 0.25]],
                                                   dtype=F64))
    unused = threshold_scale(apart, pose, person, RefineConfig())
    torch.testing.assert_close(unused, torch.ones_like(unused))


def test_held_out_spread_is_the_quantile_of_the_weighted_points() -> None:
    e = torch.tensor([[0.1, 0.2, 0.3, 9.0], [0.4, 0.4, 0.4, 0.4]], dtype=F64)
    weight = torch.tensor([[1.0, 1.0, 1.0, 0.0], [1.0] * 4], dtype=F64)
    held = HeldOut(torch.tensor([0, 1]), torch.tensor([2, 0]), e.square(), weight,
                   None)  # type: ignore[arg-type]
    spread = held_out_spread(held, (2, 3), 0.5)
    assert spread[0, 2].item() == torch.tensor(0.2, dtype=F64).item()
    assert abs(spread[1, 0].item() - 0.4) < 1e-12
    assert int(spread.isnan().sum()) == 4


def test_no_threshold_judges_nothing(body: SMPL) -> None:
    refiner = KeypointRefiner(body, body.h36m_regressor, RefineConfig(), sides=h36m_sides())
    scene = make_scene(refiner, body, num_views=4, seed=34)
    out = refiner.refine(**scene.inputs(keypoints_2d=other_person(refiner, scene, 3)))
    assert bool(out.consistent.all())
