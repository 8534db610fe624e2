"""A pose prior for synthetic bodies: motion families, anatomical joint limits, collision checks.

A pose is first a dict of named anatomical angles in degrees (`PARAM_LIMITS` lists them and
their limits), then SMPL rotations (`params_to_rotations`). Limbs are parameterised by where
they point, relative to their parent, plus a twist:

- thigh and upper arm: ``theta`` = angle from hanging straight down (0) through horizontal (90)
  to straight up (180); ``phi`` = the direction it is raised in: 0 sideways (abduction), 90
  forwards (flexion), -90 backwards, +-180 across the body. The limit on ``theta`` depends on
  ``phi`` (a cone: a leg goes 125 deg forwards but 35 backwards), see `_CONE_LIMITS`;
- knee and elbow: hinge flexion, 0 = straight;
- spine and neck: forward flexion, lean to the body's left, twist to the left, each split over
  the three spine joints (neck and head);
- root: forward pitch and roll of the pelvis in the world (yaw stays 0: the camera azimuth
  supplies the body's heading).

Left and right joints take the same named angles (``l_*``, ``r_*``); the right side is the
left side's rotation mirrored through the sagittal plane, ``R_r = M R_l M`` with
``M = diag(-1, 1, 1)``, so every angle means the same movement on both sides. Joint axes are
SMPL's: the rest pose is a T-pose with joint frames aligned to the body (x left, y up, z front).

Sampling: a motion family (`FAMILIES`: standing, walking, running, reaching, sitting,
crouching, bending, kneeling, arms_raised, boxing, jumping, free) draws its characteristic
angles; Gaussian jitter is added to every angle; the angles are clipped to the limits; and
the pose is rejected and redrawn when two non-adjacent limb capsules interpenetrate
(`model.data.collision`).
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from model.config import PoseConfig
from model.data.collision import forward_kinematics, self_collisions

Params = dict[str, float]

_SIDES = ("l", "r")

# name -> (low, high) degrees; the cone angles theta are limited further by `_CONE_LIMITS`
PARAM_LIMITS: dict[str, tuple[float, float]] = {
    "spine_flex": (-30.0, 90.0), "spine_lean": (-35.0, 35.0), "spine_twist": (-45.0, 45.0),
    "neck_flex": (-50.0, 60.0), "neck_lean": (-40.0, 40.0), "neck_twist": (-70.0, 70.0),
    "root_pitch": (-30.0, 95.0), "root_roll": (-30.0, 30.0),
}  # fmt: skip
for _s in _SIDES:
    PARAM_LIMITS.update({
        f"{_s}_leg_theta": (0.0, 125.0), f"{_s}_leg_phi": (-180.0, 180.0),
        f"{_s}_leg_twist": (-40.0, 40.0), f"{_s}_knee": (0.0, 150.0),
        f"{_s}_ankle_flex": (-45.0, 30.0), f"{_s}_ankle_inversion": (-20.0, 25.0),
        f"{_s}_toe": (-20.0, 40.0),
        f"{_s}_collar_elevation": (-10.0, 30.0), f"{_s}_collar_protraction": (-20.0, 20.0),
        f"{_s}_arm_theta": (0.0, 180.0), f"{_s}_arm_phi": (-180.0, 180.0),
        f"{_s}_arm_twist": (-80.0, 80.0), f"{_s}_elbow": (0.0, 150.0),
        f"{_s}_wrist_flex": (-70.0, 70.0), f"{_s}_wrist_deviation": (-25.0, 35.0),
        f"{_s}_wrist_twist": (-60.0, 60.0), f"{_s}_hand": (-15.0, 40.0),
    })  # fmt: skip

# max theta as a piecewise-linear function of phi (knots in degrees, phi from -180 to 180)
_CONE_LIMITS = {
    "leg": ((-180.0, -90.0, 0.0, 90.0, 180.0), (25.0, 35.0, 60.0, 125.0, 25.0)),
    "arm": ((-180.0, -90.0, 0.0, 90.0, 135.0, 180.0), (30.0, 60.0, 180.0, 180.0, 150.0, 30.0)),
}
_SPINE_SPLIT = ((3, 0.35), (6, 0.3), (9, 0.35))  # SMPL joint, share of the spine angles
_NECK_SPLIT = ((12, 0.5), (15, 0.5))
_LEFT_JOINTS = {"hip": 1, "knee": 4, "ankle": 7, "foot": 10, "collar": 13, "shoulder": 16,
                "elbow": 18, "wrist": 20, "hand": 22}
_RIGHT_JOINTS = {"hip": 2, "knee": 5, "ankle": 8, "foot": 11, "collar": 14, "shoulder": 17,
                 "elbow": 19, "wrist": 21, "hand": 23}
_MIRROR = np.diag([-1.0, 1.0, 1.0])
_LEG_REST = np.array([0.0, -1.0, 0.0])  # left thigh direction in the T-pose
_ARM_REST = np.array([1.0, 0.0, 0.0])  # left upper arm direction in the T-pose


def _rx(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues: rotation (3, 3) by `angle_rad` about the unit `axis`."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    out: np.ndarray = np.eye(3) + np.sin(angle_rad) * k + (1.0 - np.cos(angle_rad)) * (k @ k)
    return out


def limb_direction(theta_deg: float, phi_deg: float) -> np.ndarray:
    """Unit direction of a left limb: theta from straight down, phi 0 sideways, 90 forwards."""
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.array([np.sin(t) * np.cos(p), -np.cos(t), np.sin(t) * np.sin(p)])


def swing_twist(rest: np.ndarray, theta_deg: float, phi_deg: float, twist_deg: float
                ) -> np.ndarray:
    """The shortest rotation taking `rest` onto the limb direction, then a twist about it."""
    target = limb_direction(theta_deg, phi_deg)
    axis = np.cross(rest, target)
    sin = float(np.linalg.norm(axis))
    cos = float(rest @ target)
    if sin < 1e-9:  # parallel or opposite: any perpendicular axis will do
        swing = np.eye(3) if cos > 0 else _axis_angle(np.array([0.0, 0.0, 1.0]), np.pi)
    else:
        swing = _axis_angle(axis / sin, float(np.arctan2(sin, cos)))
    out: np.ndarray = _axis_angle(target, np.radians(twist_deg)) @ swing
    return out


def cone_limit(limb: str, phi_deg: float) -> float:
    """Largest theta (deg) of a `limb` ("leg" or "arm") raised in direction `phi_deg`."""
    knots, values = _CONE_LIMITS[limb]
    phi = (phi_deg + 180.0) % 360.0 - 180.0
    return float(np.interp(phi, knots, values))


def clip_params(params: Params) -> Params:
    """Every angle clipped to `PARAM_LIMITS` and the limb cones; missing angles become 0.

    The limb directions ``*_phi`` wrap around (270 = -90) instead of clipping.
    """
    out = {name: float(np.clip(params.get(name, 0.0), lo, hi))
           for name, (lo, hi) in PARAM_LIMITS.items()}
    for s in _SIDES:
        for limb in ("leg", "arm"):
            phi = (float(params.get(f"{s}_{limb}_phi", 0.0)) + 180.0) % 360.0 - 180.0
            out[f"{s}_{limb}_phi"] = phi
            out[f"{s}_{limb}_theta"] = min(out[f"{s}_{limb}_theta"], cone_limit(limb, phi))
    return out


def _side_rotations(p: Params, s: str) -> dict[str, np.ndarray]:
    """Local rotations of one side's joints, in the LEFT side's convention."""

    def g(name: str) -> float:
        return p[f"{s}_{name}"]

    return {
        "hip": swing_twist(_LEG_REST, g("leg_theta"), g("leg_phi"), g("leg_twist")),
        "knee": _rx(g("knee")),  # shin swings backwards
        "ankle": _rz(-g("ankle_inversion")) @ _rx(-g("ankle_flex")),  # + = toes up
        "foot": _rx(-g("toe")),
        "collar": _ry(-g("collar_protraction")) @ _rz(g("collar_elevation")),
        "shoulder": swing_twist(_ARM_REST, g("arm_theta"), g("arm_phi"), g("arm_twist")),
        "elbow": _ry(-g("elbow")),  # forearm swings forwards from the palm-down T-pose
        "wrist": _rx(g("wrist_twist")) @ _ry(-g("wrist_deviation")) @ _rz(-g("wrist_flex")),
        "hand": _rz(-g("hand")),
    }


def params_to_rotations(params: Params) -> tuple[np.ndarray, np.ndarray]:
    """Anatomical angles -> SMPL rotations.

    Args:
        params: named angles in degrees (see `PARAM_LIMITS`); missing ones are 0.

    Returns:
        body_pose (23, 3, 3) local joint rotations (joints 1..23) and global_orient (3, 3),
        the root's rotation in the world, float64. All angles 0 is the T-pose with the arms
        hanging down; the rest pose (T-pose) has ``*_arm_theta = 90``.
    """
    p = {name: float(params.get(name, 0.0)) for name in PARAM_LIMITS}
    rot = np.tile(np.eye(3), (24, 1, 1))
    for joint, share in _SPINE_SPLIT:
        rot[joint] = (_ry(share * p["spine_twist"]) @ _rz(-share * p["spine_lean"])
                      @ _rx(share * p["spine_flex"]))
    for joint, share in _NECK_SPLIT:
        rot[joint] = (_ry(share * p["neck_twist"]) @ _rz(-share * p["neck_lean"])
                      @ _rx(share * p["neck_flex"]))
    for name, r in _side_rotations(p, "l").items():
        rot[_LEFT_JOINTS[name]] = r
    for name, r in _side_rotations(p, "r").items():
        rot[_RIGHT_JOINTS[name]] = _MIRROR @ r @ _MIRROR
    rot[0] = _rx(p["root_pitch"]) @ _rz(p["root_roll"])
    return rot[1:], rot[0]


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
