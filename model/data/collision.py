"""Cheap self-intersection checks on a posed SMPL skeleton: limbs as capsules.

Each limb segment (upper arm, forearm, hand, thigh, shin, foot), the torso and the head is a
capsule around the segment between two posed joints. A pose interpenetrates when two
capsules that are not neighbours on the body overlap by more than a tolerance, e.g. a
forearm through the torso, the knees through each other, a hand inside a thigh. Radii are
slightly under an average adult's limb thickness and scale with the body's hip width;
touching is allowed (the tolerance), so hands on hips, crossed arms and sitting stay possible.
"""

import numpy as np

_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
_REFERENCE_HIP_WIDTH_M = 0.2  # distance between the hip joints of an average adult
_TOLERANCE_M = 0.02  # allowed overlap (soft tissue)

# name -> (joint a, joint b, extension of the segment past b as a fraction of |b - a|, radius m)
CAPSULES: dict[str, tuple[int, int, float, float]] = {
    "torso": (0, 12, 0.0, 0.09),
    "head": (12, 15, 1.2, 0.085),
    "l_upper_arm": (16, 18, 0.0, 0.04),
    "l_forearm": (18, 20, 0.0, 0.03),
    "l_hand": (20, 22, 0.6, 0.028),
    "r_upper_arm": (17, 19, 0.0, 0.04),
    "r_forearm": (19, 21, 0.0, 0.03),
    "r_hand": (21, 23, 0.6, 0.028),
    "l_thigh": (1, 4, 0.0, 0.06),
    "l_shin": (4, 7, 0.0, 0.045),
    "l_foot": (7, 10, 0.3, 0.035),
    "r_thigh": (2, 5, 0.0, 0.06),
    "r_shin": (5, 8, 0.0, 0.045),
    "r_foot": (8, 11, 0.3, 0.035),
}


def _pairs() -> list[tuple[str, str]]:
    pairs = []
    for s, o in (("l", "r"), ("r", "l")):
        for part in (f"{s}_forearm", f"{s}_hand"):
            pairs += [(part, "torso"), (part, "head")]
            pairs += [(part, f"{side}_{leg}") for side in (s, o) for leg in ("thigh", "shin")]
        pairs += [(f"{s}_upper_arm", f"{o}_forearm"), (f"{s}_upper_arm", f"{o}_hand")]
        pairs += [(f"{s}_thigh", f"{o}_shin"), (f"{s}_foot", f"{o}_shin"),
                  (f"{s}_foot", f"{o}_thigh"), (f"{s}_foot", "torso")]
    pairs += [("l_forearm", "r_forearm"), ("l_forearm", "r_hand"), ("r_forearm", "l_hand"),
              ("l_hand", "r_hand"), ("l_thigh", "r_thigh"), ("l_shin", "r_shin"),
              ("l_foot", "r_foot")]
    return pairs


PAIRS: tuple[tuple[str, str], ...] = tuple(_pairs())


def forward_kinematics(rest_joints: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """Posed joint positions of the SMPL tree, the root rotating about itself.

    Args:
        rest_joints: (24, 3) joints at zero pose, metres.
        rotations: (24, 3, 3) root orientation then the 23 local joint rotations.

    Returns:
        (24, 3) posed joints; the root stays at ``rest_joints[0]`` (SMPL with ``transl=None``).
    """
    world = np.empty_like(rotations)
    posed = np.empty_like(rest_joints)
    world[0], posed[0] = rotations[0], rest_joints[0]
    for j in range(1, 24):
        p = _PARENTS[j]
        world[j] = world[p] @ rotations[j]
        posed[j] = posed[p] + world[p] @ (rest_joints[j] - rest_joints[p])
    return posed


def segment_distances(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray
                      ) -> np.ndarray:
    """Closest distances (N,) between segments p1-q1 and p2-q2, each (N, 3) (Ericson 5.1.9)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = (d1 * d1).sum(-1)
    e = (d2 * d2).sum(-1)
    f = (d2 * r).sum(-1)
    c = (d1 * r).sum(-1)
    b = (d1 * d2).sum(-1)
    eps = 1e-12
    a_ok, e_ok = a > eps, e > eps  # False: that segment is a point
    denom = a * e - b * b
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.maximum(denom, eps), 0.0, 1.0), 0.0)
    t = np.where(e_ok, (b * s + f) / np.maximum(e, eps), 0.0)
    # t outside [0, 1]: clamp it and recompute s for that end of the second segment
    s = np.where(t < 0.0, np.clip(-c / np.maximum(a, eps), 0.0, 1.0), s)
    s = np.where(t > 1.0, np.clip((b - c) / np.maximum(a, eps), 0.0, 1.0), s)
    t = np.clip(t, 0.0, 1.0)
    s = np.where(e_ok, s, np.clip(-c / np.maximum(a, eps), 0.0, 1.0))
    s = np.where(a_ok, s, 0.0)
    t = np.where(a_ok, t, np.where(e_ok, np.clip(f / np.maximum(e, eps), 0.0, 1.0), 0.0))
    closest1 = p1 + d1 * s[:, None]
    closest2 = p2 + d2 * t[:, None]
    out: np.ndarray = np.linalg.norm(closest1 - closest2, axis=-1)
    return out


def capsules(joints: np.ndarray, rest_joints: np.ndarray
             ) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """Capsule (start (3,), end (3,), radius m) of every `CAPSULES` entry for posed joints."""
    scale = float(np.linalg.norm(rest_joints[1] - rest_joints[2])) / _REFERENCE_HIP_WIDTH_M
    out = {}
    for name, (a, b, extend, radius) in CAPSULES.items():
        start, end = joints[a], joints[b]
        out[name] = (start, end + extend * (end - start), radius * scale)
    return out


def self_collisions(joints: np.ndarray, rest_joints: np.ndarray) -> list[tuple[str, str]]:
    """The capsule pairs of `PAIRS` that overlap by more than the tolerance.

    Args:
        joints: (24, 3) posed joints, metres.
        rest_joints: (24, 3) the same body's joints at zero pose (sets the radii' scale).
    """
    caps = capsules(joints, rest_joints)
    p1 = np.stack([caps[a][0] for a, _ in PAIRS])
    q1 = np.stack([caps[a][1] for a, _ in PAIRS])
    p2 = np.stack([caps[b][0] for _, b in PAIRS])
    q2 = np.stack([caps[b][1] for _, b in PAIRS])
    reach = np.array([caps[a][2] + caps[b][2] for a, b in PAIRS]) - _TOLERANCE_M
    hit = segment_distances(p1, q1, p2, q2) < reach
    return [pair for pair, h in zip(PAIRS, hit, strict=True) if h]
