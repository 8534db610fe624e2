import dataclasses

import numpy as np
import pytest
import torch

from model.body.smpl import load_default_body
from model.config import PoseConfig
from model.data.anatomy import PARAM_LIMITS, clip_params, cone_limit, params_to_rotations
from model.data.collision import (
    forward_kinematics,
    segment_distances,
    self_collisions,
)
from model.data.poses import FAMILIES, sample_pose, validate_pose_config

# SMPL joints of interest
PELVIS, L_HIP, L_KNEE, L_ANKLE, NECK, HEAD = 0, 1, 4, 7, 12, 15
L_SHOULDER, L_ELBOW, L_WRIST, R_WRIST = 16, 18, 20, 21


@pytest.fixture(scope="module")
def body():  # type: ignore[no-untyped-def]
    return load_default_body()


@pytest.fixture(scope="module")
def rest(body) -> np.ndarray:  # type: ignore[no-untyped-def]
    with torch.no_grad():
        out = body(torch.zeros(1, 10), torch.eye(3).expand(1, 23, 3, 3), torch.eye(3)[None])
    return out.joints[0].double().numpy()


def _pose(rest: np.ndarray, **params: float) -> np.ndarray:
    body_pose, root = params_to_rotations(params)
    return forward_kinematics(rest, np.concatenate([root[None], body_pose]))


def test_arms_raised_sideways_and_all_else_zero_is_the_rest_pose(rest: np.ndarray) -> None:
    body_pose, root = params_to_rotations({"l_arm_theta": 90.0, "r_arm_theta": 90.0})
    np.testing.assert_allclose(body_pose, np.tile(np.eye(3), (23, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(root, np.eye(3), atol=1e-12)
    hanging = _pose(rest)  # all angles 0: the arms hang
    np.testing.assert_allclose(hanging[:16], rest[:16], atol=1e-12)
    assert hanging[L_WRIST, 1] < rest[L_SHOULDER, 1] - 0.4


def test_forward_kinematics_matches_the_body_layer(body, rest: np.ndarray) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)
    for _ in range(3):
        s = sample_pose(rng, PoseConfig(families=("free",)), rest)
        with torch.no_grad():
            out = body(torch.zeros(1, 10), torch.from_numpy(s.body_pose).float()[None],
                       torch.from_numpy(s.global_orient).float()[None])
        fk = forward_kinematics(rest, np.concatenate([s.global_orient[None], s.body_pose]))
        np.testing.assert_allclose(fk, out.joints[0].double().numpy(), atol=1e-4)


def test_every_family_gives_proper_rotations_within_limits(rest: np.ndarray) -> None:
    rng = np.random.default_rng(1)
    for family in FAMILIES:
        for _ in range(5):
            s = sample_pose(rng, PoseConfig(families=(family,)), rest)
            rots = np.concatenate([s.global_orient[None], s.body_pose])
            np.testing.assert_allclose(rots @ rots.transpose(0, 2, 1),
                                       np.tile(np.eye(3), (24, 1, 1)), atol=1e-9)
            np.testing.assert_allclose(np.linalg.det(rots), 1.0, atol=1e-9)
            for name, (lo, hi) in PARAM_LIMITS.items():
                assert lo - 1e-9 <= s.params[name] <= hi + 1e-9, (family, name)
            for side in ("l", "r"):
                for limb in ("leg", "arm"):
                    theta = s.params[f"{side}_{limb}_theta"]
                    assert theta <= cone_limit(limb, s.params[f"{side}_{limb}_phi"]) + 1e-9


def test_angles_move_the_limbs_the_way_their_names_say(rest: np.ndarray) -> None:
    # SMPL frame: +x is the body's left, +y up, +z the body's front
    knee = _pose(rest, l_knee=90.0)
    assert knee[L_ANKLE, 2] < rest[L_KNEE, 2] - 0.25  # the shin swings backwards
    hip = _pose(rest, l_leg_theta=90.0, l_leg_phi=90.0)
    assert hip[L_KNEE, 2] > rest[L_HIP, 2] + 0.3 and abs(hip[L_KNEE, 1] - rest[L_HIP, 1]) < 0.05
    side = _pose(rest, l_leg_theta=45.0, l_leg_phi=0.0)
    assert side[L_ANKLE, 0] > rest[L_ANKLE, 0] + 0.3  # abduction: outwards (+x)
    down = _pose(rest, l_arm_theta=0.0)
    assert down[L_WRIST, 1] < rest[L_SHOULDER, 1] - 0.4
    up = _pose(rest, l_arm_theta=180.0)
    assert up[L_WRIST, 1] > rest[L_SHOULDER, 1] + 0.4
    forward = _pose(rest, l_arm_theta=90.0, l_arm_phi=90.0)
    assert forward[L_WRIST, 2] > rest[L_SHOULDER, 2] + 0.4
    elbow = _pose(rest, l_elbow=90.0)
    assert elbow[L_WRIST, 2] > rest[L_ELBOW, 2] + 0.15  # from the T-pose, forwards
    bend = _pose(rest, spine_flex=60.0)
    assert bend[NECK, 2] > rest[NECK, 2] + 0.2
    lean = _pose(rest, spine_lean=30.0)
    assert lean[NECK, 0] > rest[NECK, 0] + 0.1  # towards the body's left
    pitch = _pose(rest, root_pitch=40.0)
    assert pitch[HEAD, 2] > rest[HEAD, 2] + 0.3


def test_left_and_right_angles_mean_mirrored_movements(rest: np.ndarray) -> None:
    mirror = np.array([-1.0, 1.0, 1.0])
    flip = [0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20, 23, 22]
    symmetric = (rest + (rest * mirror)[flip]) / 2.0
    rng = np.random.default_rng(2)
    params = {}
    for name in PARAM_LIMITS:
        if name.startswith("l_"):
            lo, hi = PARAM_LIMITS[name]
            params[name] = params["r_" + name[2:]] = rng.uniform(lo, hi) * 0.5
    joints = _pose(symmetric, **clip_params(params))
    np.testing.assert_allclose(joints, (joints * mirror)[flip], atol=1e-9)


def test_clipping_follows_the_cones() -> None:
    p = clip_params({"l_leg_theta": 120.0, "l_leg_phi": -90.0, "r_leg_theta": 120.0,
                     "r_leg_phi": 90.0, "l_knee": -30.0, "l_arm_phi": 270.0})
    assert p["l_leg_theta"] == pytest.approx(35.0)  # a leg goes far less backwards ...
    assert p["r_leg_theta"] == pytest.approx(120.0)  # ... than forwards
    assert p["l_knee"] == 0.0  # knees do not hyper-extend
    assert p["l_arm_phi"] == pytest.approx(-90.0)  # angles wrap
    assert set(p) == set(PARAM_LIMITS)


def test_sampling_is_seeded(rest: np.ndarray) -> None:
    a = [sample_pose(np.random.default_rng(5), PoseConfig(), rest) for _ in range(2)]
    np.testing.assert_array_equal(a[0].body_pose, a[1].body_pose)
    assert a[0].family == a[1].family
    b = sample_pose(np.random.default_rng(6), PoseConfig(), rest)
    assert not np.allclose(a[0].body_pose, b.body_pose)


def test_only_the_configured_families_are_drawn(rest: np.ndarray) -> None:
    rng = np.random.default_rng(3)
    config = PoseConfig(families=("walking", "sitting"), family_weights=(1.0, 0.0))
    assert {sample_pose(rng, config, rest).family for _ in range(10)} == {"walking"}
    with pytest.raises(ValueError, match="unknown"):
        validate_pose_config(PoseConfig(families=("moonwalk",)))
    with pytest.raises(ValueError, match="weights"):
        validate_pose_config(PoseConfig(families=("walking",), family_weights=(1.0, 2.0)))


def test_rest_pose_and_a_relaxed_stance_do_not_collide(rest: np.ndarray) -> None:
    assert self_collisions(rest, rest) == []
    assert self_collisions(_pose(rest, l_arm_theta=20.0, r_arm_theta=20.0), rest) == []


def test_a_forearm_through_the_torso_collides(rest: np.ndarray) -> None:
    joints = rest.copy()
    joints[L_ELBOW] = rest[PELVIS] + [0.25, 0.25, 0.05]
    joints[L_WRIST] = rest[PELVIS] + [-0.05, 0.25, 0.0]  # inside the belly
    joints[22] = joints[L_WRIST] + [-0.05, 0.0, 0.0]
    assert ("l_forearm", "torso") in self_collisions(joints, rest)
    crossed = _pose(rest, l_leg_theta=30.0, l_leg_phi=180.0, r_leg_theta=30.0, r_leg_phi=180.0,
                    l_arm_theta=30.0, r_arm_theta=30.0)
    assert self_collisions(crossed, rest) == [("l_thigh", "r_thigh")]


def test_rejection_removes_colliding_poses(rest: np.ndarray) -> None:
    free = PoseConfig(families=("free",))
    rng = np.random.default_rng(4)
    unchecked = [sample_pose(rng, dataclasses.replace(free, reject_collisions=False), rest)
                 for _ in range(40)]
    checked = [sample_pose(rng, free, rest) for _ in range(40)]

    def collides(s) -> bool:  # type: ignore[no-untyped-def]
        rots = np.concatenate([s.global_orient[None], s.body_pose])
        return bool(self_collisions(forward_kinematics(rest, rots), rest))

    assert sum(collides(s) for s in unchecked) >= 5
    assert not any(collides(s) for s in checked)
    assert max(s.tries for s in checked) > 1


def test_segment_distance_matches_brute_force() -> None:
    rng = np.random.default_rng(7)
    p1, q1, p2, q2 = (rng.normal(size=(30, 3)) for _ in range(4))
    q2[:5] = p2[:5]  # degenerate second segments (points)
    t = np.linspace(0, 1, 201)
    a = p1[:, None] + (q1 - p1)[:, None] * t[None, :, None]  # (30, 201, 3)
    b = p2[:, None] + (q2 - p2)[:, None] * t[None, :, None]
    brute = np.linalg.norm(a[:, :, None] - b[:, None], axis=-1).min(axis=(1, 2))
    ours = segment_distances(p1, q1, p2, q2)
    assert (ours <= brute + 1e-9).all() and np.allclose(ours, brute, atol=2e-2)
