"""The randomised look of synthetic views: body-part colours, backgrounds, clutter, light, noise.

Everything draws from a NumPy ``Generator`` passed in, so a seed fixes every pixel.

Body-part colours make a pose readable from one image: each vertex takes the colour of its
dominant skinning joint; the body's left is warm (reds, oranges, yellows, magentas), its right
cool (blues, cyans, greens, violets), the torso, neck and head neutral; and the back of every
part (rest-pose normal pointing to -z) is darker and duller than its front, with the face skin
coloured and the back of the head dark like hair. So left/right and front/back survive any
camera, lighting and background.
"""

from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from model.config import AppearanceConfig
from model.data.render import Lighting

# Front colour (RGB in [0, 1]) of each SMPL joint's part, in SMPL_JOINT_NAMES order.
_FRONT = np.array(
    [
        (0.55, 0.55, 0.58),  # pelvis
        (0.90, 0.15, 0.12),  # left_hip: thigh, red
        (0.12, 0.30, 0.92),  # right_hip: thigh, blue
        (0.88, 0.88, 0.82),  # spine1
        (0.98, 0.55, 0.08),  # left_knee: shin, orange
        (0.08, 0.72, 0.92),  # right_knee: shin, cyan
        (0.88, 0.88, 0.82),  # spine2
        (0.98, 0.88, 0.15),  # left_ankle: yellow
        (0.12, 0.80, 0.42),  # right_ankle: green
        (0.88, 0.88, 0.82),  # spine3
        (0.98, 0.88, 0.15),  # left_foot
        (0.12, 0.80, 0.42),  # right_foot
        (0.82, 0.66, 0.52),  # neck
        (0.80, 0.25, 0.55),  # left_collar
        (0.32, 0.25, 0.75),  # right_collar
        (0.92, 0.76, 0.62),  # head: face
        (0.88, 0.18, 0.62),  # left_shoulder: upper arm, magenta
        (0.42, 0.20, 0.88),  # right_shoulder: upper arm, violet
        (0.98, 0.52, 0.70),  # left_elbow: forearm, pink
        (0.45, 0.62, 0.98),  # right_elbow: forearm, light blue
        (0.98, 0.80, 0.62),  # left_wrist: peach
        (0.62, 0.95, 0.75),  # right_wrist: mint
        (0.98, 0.80, 0.62),  # left_hand
        (0.62, 0.95, 0.75),  # right_hand
    ]
)
_TORSO = (0, 3, 6, 9)
_HEAD = 15
_BACK_TORSO = np.array((0.22, 0.22, 0.27))
_BACK_HEAD = np.array((0.28, 0.18, 0.10))  # hair
_WARM = np.array((0.10, -0.02, -0.08))  # tints of the torso's left and right halves
_COOL = np.array((-0.08, -0.02, 0.10))


def part_colors(
    lbs_weights: np.ndarray, rest_vertices: np.ndarray, rest_normals: np.ndarray
) -> np.ndarray:
    """Per-vertex body-part colours (see the module docstring).

    Args:
        lbs_weights: (M, 24) skinning weights, SMPL joint order.
        rest_vertices: (M, 3) rest-pose vertices, SMPL frame (left = +x, facing +z), metres.
        rest_normals: (M, 3) rest-pose unit vertex normals.

    Returns:
        (M, 3) float32 RGB in [0, 1].
    """
    part = np.asarray(lbs_weights).argmax(axis=1)  # (M,) dominant joint
    front = _FRONT[part].copy()  # (M, 3)
    back = 0.38 * front + 0.08  # darker and duller
    torso = np.isin(part, _TORSO)
    back[torso] = _BACK_TORSO
    back[part == _HEAD] = _BACK_HEAD
    # the torso's own left/right cue: warm on +x, cool on -x, fading at the midline
    side = np.clip(rest_vertices[:, 0] / 0.08, -1.0, 1.0)[:, None]
    tint = np.where(side > 0, _WARM, _COOL) * np.abs(side)
    front[torso] += tint[torso]
    back[torso] += 0.5 * tint[torso]
    # front weight from the rest normal's z: 1 facing forward, 0 facing backward
    w = np.clip((rest_normals[:, 2] + 0.2) / 0.4, 0.0, 1.0)[:, None]
    out: np.ndarray = np.clip(w * front + (1.0 - w) * back, 0.0, 1.0).astype(np.float32)
    return out


def _random_color(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(0.0, 255.0, size=3).astype(np.float32)


@lru_cache(maxsize=8)
def _grid(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (x, y), each (H, W) float32, divided by the longer side."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32) / max(width, height)
    xx.setflags(write=False)
    yy.setflags(write=False)
    return xx, yy


def random_background(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A procedural background: smooth blobs, a gradient, stripes or a wall/floor split.

    Returns:
        (height, width, 3) uint8 RGB.
    """
    import cv2

    kind = int(rng.integers(4))
    xx, yy = _grid(width, height)
    if kind == 0:  # smooth colour blobs: a coarse random grid, bicubically enlarged
        cells = int(rng.integers(2, 9))
        grid = rng.uniform(0.0, 255.0, size=(cells, cells, 3)).astype(np.float32)
        out = cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)
    elif kind == 1:  # linear gradient between two colours
        angle = rng.uniform(0.0, 2.0 * np.pi)
        ramp = np.float32(np.cos(angle)) * xx + np.float32(np.sin(angle)) * yy
        ramp = (ramp - ramp.min()) / max(float(np.ptp(ramp)), 1e-6)
        a, b = _random_color(rng), _random_color(rng)
        out = a + ramp[..., None] * (b - a)
    elif kind == 2:  # stripes or a checkerboard
        angle = rng.uniform(0.0, np.pi)
        freq = rng.uniform(3.0, 25.0)
        c, s, w = (np.float32(x) for x in (np.cos(angle), np.sin(angle), 2.0 * np.pi * freq))
        pattern = np.sin(w * (c * xx + s * yy))
        if rng.random() < 0.5:
            pattern = pattern * np.sin(w * (c * yy - s * xx))
        mix = (pattern > 0).astype(np.float32) if rng.random() < 0.5 else 0.5 + 0.5 * pattern
        a, b = _random_color(rng), _random_color(rng)
        out = a + mix[..., None] * (b - a)
    else:  # a wall above a floor, split by a near-horizontal line
        horizon = np.float32(rng.uniform(0.3, 0.8) * height / max(width, height))
        slope = np.float32(rng.uniform(-0.2, 0.2))
        floor = (yy > horizon + slope * (xx - 0.5)).astype(np.float32)[..., None]
        wall, ground = _random_color(rng), _random_color(rng)
        shade = 1.0 - np.float32(0.4 * rng.uniform(0.0, 1.0)) * yy[..., None]
        out = (wall * (1.0 - floor) + ground * floor) * shade
    grain = rng.standard_normal((height, width, 1), dtype=np.float32) * rng.uniform(0.0, 10.0)
    return np.clip(out + grain, 0.0, 255.0).astype(np.uint8)


def draw_shapes(
    rng: np.random.Generator,
    image: np.ndarray,
    count: int,
    size_range: tuple[float, float],
) -> np.ndarray:
    """Draw `count` random filled ellipses, rectangles, polygons or thick lines, in place.

    Args:
        image: (H, W, 3) uint8 RGB, modified and returned.
        size_range: shape extent as a fraction of the image's longer side, uniform range.
    """
    import cv2

    height, width = image.shape[:2]
    side = max(width, height)
    for _ in range(count):
        color = tuple(float(c) for c in _random_color(rng))
        cx, cy = rng.uniform(0, width), rng.uniform(0, height)
        extent = rng.uniform(*size_range) * side
        kind = int(rng.integers(4))
        if kind == 0:
            axes = (max(1, int(extent / 2)), max(1, int(extent * rng.uniform(0.2, 0.6))))
            cv2.ellipse(image, (int(cx), int(cy)), axes, rng.uniform(0, 180), 0, 360, color, -1,
                        cv2.LINE_AA)
        elif kind == 1:
            w, h = extent * rng.uniform(0.3, 1.0), extent * rng.uniform(0.3, 1.0)
            box = cv2.boxPoints(((cx, cy), (w, h), rng.uniform(0, 90)))
            cv2.fillPoly(image, [box.astype(np.int32)], color, cv2.LINE_AA)
        elif kind == 2:
            n = int(rng.integers(3, 7))
            angles = np.sort(rng.uniform(0, 2 * np.pi, n))
            radii = extent / 2 * rng.uniform(0.4, 1.0, n)
            pts = np.stack([cx + radii * np.cos(angles), cy + radii * np.sin(angles)], 1)
            cv2.fillPoly(image, [pts.astype(np.int32)], color, cv2.LINE_AA)
        else:
            angle = rng.uniform(0, np.pi)
            dx, dy = np.cos(angle) * extent / 2, np.sin(angle) * extent / 2
            thickness = max(1, int(extent * rng.uniform(0.05, 0.2)))
            cv2.line(image, (int(cx - dx), int(cy - dy)), (int(cx + dx), int(cy + dy)), color,
                     thickness, cv2.LINE_AA)
    return image


def random_lighting(rng: np.random.Generator, config: AppearanceConfig) -> Lighting:
    """A light from the camera's side of the body, mostly from above, with a slight tint."""
    azimuth = rng.uniform(-0.5 * np.pi, 0.5 * np.pi)  # around the optical axis, 0 = above
    tilt = rng.uniform(0.15 * np.pi, 0.45 * np.pi)  # away from the optical axis
    direction = (
        np.sin(tilt) * np.sin(azimuth),
        -np.sin(tilt) * np.cos(azimuth),  # camera y points down: up is -y
        -np.cos(tilt),  # towards the camera
    )
    tint = 1.0 + rng.uniform(-config.light_tint, config.light_tint, size=3)
    return Lighting(
        direction=tuple(float(d) for d in direction),  # type: ignore[arg-type]
        ambient=float(rng.uniform(*config.ambient)),
        diffuse=float(rng.uniform(*config.diffuse)),
        specular=float(rng.uniform(*config.specular)),
        shininess=float(rng.uniform(8.0, 32.0)),
        color=tuple(float(c) for c in np.clip(tint, 0.0, 1.0)),  # type: ignore[arg-type]
    )


def photometric_jitter(
    rng: np.random.Generator, image: np.ndarray, config: AppearanceConfig
) -> np.ndarray:
    """Brightness/contrast jitter, sensor noise and an occasional blur.

    Args:
        image: (H, W, 3) uint8 RGB.

    Returns:
        (H, W, 3) uint8 RGB, a new array.
    """
    import cv2

    j = config.color_jitter
    contrast = rng.uniform(1.0 - j, 1.0 + j)
    brightness = rng.uniform(-j, j) * 255.0
    values = (image.astype(np.float32) - 128.0) * contrast + 128.0 + brightness
    sigma = rng.uniform(*config.noise_std)
    if sigma > 0:
        values += rng.standard_normal(values.shape, dtype=np.float32) * np.float32(sigma)
    out: np.ndarray = np.clip(values, 0.0, 255.0).astype(np.uint8)
    if rng.random() < config.blur_prob:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.5, 1.2))
    return out


def count_in_range(rng: np.random.Generator, bounds: Sequence[int]) -> int:
    """An integer uniform in the inclusive range ``bounds = (low, high)``."""
    return int(rng.integers(bounds[0], bounds[1] + 1))
