"""A pose prior for synthetic bodies: motion families on anatomical angles, with collisions.

A motion family (`FAMILIES`: standing, walking, running, reaching, sitting, crouching,
bending, kneeling, arms_raised, boxing, jumping, free) draws the anatomical angles that
characterise it (`model.data.anatomy`: where each thigh and upper arm points, knee and elbow
flexion, spine and neck flexion, lean and twist, root pitch and roll); Gaussian jitter is
added to every angle; the angles are clipped to the joint limits; and the pose is rejected
and redrawn when two non-adjacent limb capsules interpenetrate (`model.data.collision`).
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from model.config import PoseConfig
from model.data.anatomy import PARAM_LIMITS, Params, clip_params, cone_limit, params_to_rotations
from model.data.collision import forward_kinematics, self_collisions

_SIDES = ("l", "r")

# --- motion families: each draws the angles that characterise it ---


def _u(rng: np.random.Generator, low: float, high: float) -> float:
    return float(rng.uniform(low, high))


def _relaxed_arms(rng: np.random.Generator, p: Params) -> None:
    for s in _SIDES:
        p[f"{s}_arm_theta"] = _u(rng, 5, 35)
        p[f"{s}_arm_phi"] = _u(rng, -30, 80)
        p[f"{s}_arm_twist"] = _u(rng, -30, 30)
        p[f"{s}_elbow"] = _u(rng, 0, 45)


def _head_and_torso(rng: np.random.Generator, p: Params, flex: tuple[float, float]) -> None:
    p["spine_flex"] = _u(rng, *flex)
    p["spine_lean"] = _u(rng, -10, 10)
    p["spine_twist"] = _u(rng, -20, 20)
    p["neck_flex"] = _u(rng, -20, 30)
    p["neck_lean"] = _u(rng, -15, 15)
    p["neck_twist"] = _u(rng, -45, 45)


def _standing(rng: np.random.Generator) -> Params:
    p: Params = {}
    _head_and_torso(rng, p, (-5, 10))
    _relaxed_arms(rng, p)
    if rng.random() < 0.3:  # T- or A-pose-like
        for s in _SIDES:
            p[f"{s}_arm_theta"] = _u(rng, 45, 100)
            p[f"{s}_arm_phi"] = _u(rng, -15, 30)
    for s in _SIDES:
        p[f"{s}_leg_theta"] = _u(rng, 0, 12)
        p[f"{s}_leg_phi"] = _u(rng, -90, 90)
        p[f"{s}_knee"] = _u(rng, 0, 15)
    return p


def _gait(rng: np.random.Generator, stride: tuple[float, float], knee: tuple[float, float],
          elbow: tuple[float, float], lean: tuple[float, float]) -> Params:
    p: Params = {}
    _head_and_torso(rng, p, lean)
    phase = _u(rng, 0, 2 * np.pi)
    amp = _u(rng, *stride)
    bend = _u(rng, *knee)
    for s, shift in (("l", 0.0), ("r", np.pi)):
        swing = amp * np.sin(phase + shift)  # + = thigh forwards
        p[f"{s}_leg_theta"] = abs(swing)
        p[f"{s}_leg_phi"] = 90.0 if swing >= 0 else -90.0
        p[f"{s}_knee"] = 5.0 + bend * max(0.0, np.cos(phase + shift))  # swing leg folds
        p[f"{s}_ankle_flex"] = 0.3 * swing
        arm = -0.8 * swing  # arms swing against the legs
        p[f"{s}_arm_theta"] = abs(arm) + _u(rng, 5, 15)
        p[f"{s}_arm_phi"] = 80.0 if arm >= 0 else -70.0
        p[f"{s}_elbow"] = _u(rng, *elbow)
    p["spine_twist"] = 0.3 * amp * np.sin(phase)
    return p


def _walking(rng: np.random.Generator) -> Params:
    return _gait(rng, (12, 30), (25, 55), (5, 40), (-3, 8))


def _running(rng: np.random.Generator) -> Params:
    return _gait(rng, (30, 60), (50, 110), (70, 110), (5, 20))


def _reaching(rng: np.random.Generator) -> Params:
    p = _standing(rng)
    sides = [("l",), ("r",), ("l", "r")][int(rng.integers(3))]
    for s in sides:
        p[f"{s}_arm_theta"] = _u(rng, 60, 170)
        p[f"{s}_arm_phi"] = _u(rng, -30, 125)
        p[f"{s}_arm_twist"] = _u(rng, -40, 40)
        p[f"{s}_elbow"] = _u(rng, 0, 45)
    _head_and_torso(rng, p, (-10, 35))
    if len(sides) == 1:
        p["spine_lean"] = _u(rng, 0, 20) * (1 if sides[0] == "l" else -1)
    if rng.random() < 0.4:  # a lunge
        front, back = ("l", "r") if rng.random() < 0.5 else ("r", "l")
        p[f"{front}_leg_theta"], p[f"{front}_leg_phi"] = _u(rng, 20, 50), 90.0
        p[f"{front}_knee"] = _u(rng, 20, 60)
        p[f"{back}_leg_theta"], p[f"{back}_leg_phi"] = _u(rng, 5, 25), -90.0
    return p


def _sitting(rng: np.random.Generator) -> Params:
    p: Params = {}
    _head_and_torso(rng, p, (-5, 25))
    for s in _SIDES:
        p[f"{s}_leg_theta"] = _u(rng, 70, 100)
        p[f"{s}_leg_phi"] = _u(rng, 70, 100)
        p[f"{s}_knee"] = _u(rng, 60, 110)
        p[f"{s}_ankle_flex"] = _u(rng, -10, 15)
    _relaxed_arms(rng, p)
    if rng.random() < 0.5:  # hands resting on the thighs
        for s in _SIDES:
            p[f"{s}_arm_theta"] = _u(rng, 15, 45)
            p[f"{s}_arm_phi"] = _u(rng, 60, 100)
            p[f"{s}_elbow"] = _u(rng, 40, 90)
    return p


def _crouching(rng: np.random.Generator) -> Params:
    p: Params = {"root_pitch": _u(rng, 10, 35)}
    _head_and_torso(rng, p, (10, 40))
    for s in _SIDES:
        p[f"{s}_leg_theta"] = _u(rng, 95, 125)
        p[f"{s}_leg_phi"] = _u(rng, 55, 100)
        p[f"{s}_knee"] = _u(rng, 105, 150)
        p[f"{s}_ankle_flex"] = _u(rng, 10, 30)
        p[f"{s}_arm_theta"] = _u(rng, 50, 110)  # in front of or above the knees
        p[f"{s}_arm_phi"] = _u(rng, 50, 100)
        p[f"{s}_elbow"] = _u(rng, 0, 70)
    return p


def _bending(rng: np.random.Generator) -> Params:
    pitch = _u(rng, 20, 60)
    p: Params = {"root_pitch": pitch}
    _head_and_torso(rng, p, (20, 60))
    p["neck_flex"] = _u(rng, -40, 10)  # looking ahead or down
    for s in _SIDES:
        p[f"{s}_leg_theta"] = pitch + _u(rng, -5, 10)  # keeps the legs near vertical
        p[f"{s}_leg_phi"] = _u(rng, 75, 105)
        p[f"{s}_knee"] = _u(rng, 0, 35)
        p[f"{s}_arm_theta"] = _u(rng, 40, 110)
        p[f"{s}_arm_phi"] = _u(rng, 60, 110)
        p[f"{s}_elbow"] = _u(rng, 0, 50)
    return p


def _kneeling(rng: np.random.Generator) -> Params:
    p: Params = {}
    _head_and_torso(rng, p, (-5, 20))
    _relaxed_arms(rng, p)
    kind = int(rng.integers(3))
    if kind == 0:  # one knee down
        front, back = ("l", "r") if rng.random() < 0.5 else ("r", "l")
        p[f"{front}_leg_theta"], p[f"{front}_leg_phi"] = _u(rng, 70, 100), 90.0
        p[f"{front}_knee"] = _u(rng, 70, 100)
        p[f"{back}_leg_theta"], p[f"{back}_leg_phi"] = _u(rng, 0, 20), _u(rng, -90, 90)
        p[f"{back}_knee"] = _u(rng, 80, 115)
        p[f"{back}_ankle_flex"] = _u(rng, -40, 10)
    else:  # both knees down, upright (1) or sitting on the heels (2)
        for s in _SIDES:
            p[f"{s}_leg_theta"] = _u(rng, 0, 15) if kind == 1 else _u(rng, 40, 75)
            p[f"{s}_leg_phi"] = _u(rng, 60, 110)
            p[f"{s}_knee"] = _u(rng, 80, 110) if kind == 1 else _u(rng, 125, 150)
            p[f"{s}_ankle_flex"] = _u(rng, -40, 0)
    return p


def _arms_raised(rng: np.random.Generator) -> Params:
    p = _standing(rng)
    both = rng.random() < 0.6
    for s in _SIDES if both else (("l",) if rng.random() < 0.5 else ("r",)):
        p[f"{s}_arm_theta"] = _u(rng, 110, 180)
        p[f"{s}_arm_phi"] = _u(rng, -30, 70)
        p[f"{s}_arm_twist"] = _u(rng, -50, 50)
        p[f"{s}_elbow"] = _u(rng, 0, 60) if both else _u(rng, 20, 120)  # cheering or waving
    return p


def _boxing(rng: np.random.Generator) -> Params:
    p: Params = {}
    _head_and_torso(rng, p, (5, 20))
    p["spine_twist"] = _u(rng, -30, 30)
    for s in _SIDES:
        p[f"{s}_arm_theta"] = _u(rng, 20, 60)
        p[f"{s}_arm_phi"] = _u(rng, 70, 115)
        p[f"{s}_elbow"] = _u(rng, 90, 140)
    if rng.random() < 0.5:  # one arm punching
        s = "l" if rng.random() < 0.5 else "r"
        p[f"{s}_arm_theta"], p[f"{s}_arm_phi"] = _u(rng, 75, 100), _u(rng, 80, 110)
        p[f"{s}_elbow"] = _u(rng, 0, 30)
    front, back = ("l", "r") if rng.random() < 0.5 else ("r", "l")
    p[f"{front}_leg_theta"], p[f"{front}_leg_phi"] = _u(rng, 10, 25), 90.0
    p[f"{back}_leg_theta"], p[f"{back}_leg_phi"] = _u(rng, 5, 20), -90.0
    for s in _SIDES:
        p[f"{s}_knee"] = _u(rng, 10, 35)
    return p


def _jumping(rng: np.random.Generator) -> Params:
    p: Params = {}
    _head_and_torso(rng, p, (-10, 25))
    for s in _SIDES:
        p[f"{s}_leg_theta"] = _u(rng, 5, 70)
        p[f"{s}_leg_phi"] = _u(rng, 50, 110)
        p[f"{s}_knee"] = _u(rng, 20, 110)
        p[f"{s}_ankle_flex"] = _u(rng, -40, -5)
        p[f"{s}_arm_theta"] = _u(rng, 30, 175)
        p[f"{s}_arm_phi"] = _u(rng, -20, 100)
        p[f"{s}_elbow"] = _u(rng, 0, 70)
    return p


def _free(rng: np.random.Generator) -> Params:
    """Every angle uniform over 70% of its range: the unstructured tail of the prior."""
    p = {name: 0.7 * _u(rng, lo, hi) for name, (lo, hi) in PARAM_LIMITS.items()}
    p["root_pitch"] = _u(rng, -10, 30)
    for s in _SIDES:
        for limb in ("leg", "arm"):
            phi = _u(rng, -180, 180)
            p[f"{s}_{limb}_phi"] = phi
            p[f"{s}_{limb}_theta"] = _u(rng, 0, cone_limit(limb, phi))
    return p


FAMILIES: dict[str, Callable[[np.random.Generator], Params]] = {
    "standing": _standing, "walking": _walking, "running": _running, "reaching": _reaching,
    "sitting": _sitting, "crouching": _crouching, "bending": _bending, "kneeling": _kneeling,
    "arms_raised": _arms_raised, "boxing": _boxing, "jumping": _jumping, "free": _free,
}  # fmt: skip


@dataclass
class PoseSample:
    """One draw of the prior."""

    family: str  # the motion family it came from ("standing" also for the fallback)
    params: Params  # the clipped anatomical angles, degrees
    body_pose: np.ndarray  # (23, 3, 3) local rotations of joints 1..23
    global_orient: np.ndarray  # (3, 3) root rotation in the world (SMPL frame, y up)
    tries: int  # draws needed (1 = the first was collision-free)


def validate_pose_config(config: PoseConfig) -> None:
    """Raise ValueError for unknown families or mismatched weights."""
    unknown = set(config.families) - set(FAMILIES)
    if unknown or not config.families:
        raise ValueError(f"unknown pose families {sorted(unknown)}; known: {sorted(FAMILIES)}")
    if config.family_weights and len(config.family_weights) != len(config.families):
        raise ValueError(f"{len(config.family_weights)} family weights for "
                         f"{len(config.families)} families")


def sample_pose(
    rng: np.random.Generator, config: PoseConfig, rest_joints: np.ndarray
) -> PoseSample:
    """Draw one pose: family angles + jitter, clipped, redrawn while limbs collide.

    Args:
        rng: the sample's random generator.
        config: families, jitter, tilt and collision settings.
        rest_joints: (24, 3) the body's joints at zero pose (for the collision check), metres.
    """
    validate_pose_config(config)
    weights = np.asarray(config.family_weights or [1.0] * len(config.families), dtype=float)
    weights = weights / weights.sum()
    tries = 0
    while tries < config.max_tries:
        tries += 1
        family = config.families[int(rng.choice(len(config.families), p=weights))]
        raw = FAMILIES[family](rng)
        jittered = {name: raw.get(name, 0.0) + rng.normal(0.0, config.jitter_deg)
                    for name in PARAM_LIMITS}
        jittered["root_pitch"] += rng.uniform(-config.tilt_deg, config.tilt_deg)
        jittered["root_roll"] = rng.uniform(-config.tilt_deg, config.tilt_deg)
        params = clip_params(jittered)
        body_pose, global_orient = params_to_rotations(params)
        if not config.reject_collisions:
            break
        joints = forward_kinematics(rest_joints, np.concatenate([global_orient[None], body_pose]))
        if not self_collisions(joints, rest_joints):
            break
    else:  # every draw collided: a plain standing pose does not
        family, params = "standing", clip_params({"l_arm_theta": 20.0, "r_arm_theta": 20.0})
        body_pose, global_orient = params_to_rotations(params)
    return PoseSample(family, params, body_pose, global_orient, tries)
