"""Anatomical pose angles -> SMPL rotations, with joint limits.

A pose is a dict of named anatomical angles in degrees (`PARAM_LIMITS` lists them and their
limits), turned into SMPL rotations by `params_to_rotations`. Limbs are parameterised by where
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
"""

import numpy as np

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
