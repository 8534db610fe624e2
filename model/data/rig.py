"""Random pinhole camera rigs around a body, and the named presets of `uhmr synth --rig`.

World frame = the SMPL model frame: metres, y up, the body facing +z. A camera at azimuth a
and elevation e sits at ``aim + d (cos e sin a, sin e, cos e cos a)`` (a = 0 in front of the
body, a = 90 deg on the body's left), looks at a jittered aim point and is rolled about its
optical axis. Camera frames are OpenCV's (x right, y down, z forward): ``X_cam = R X + t``.

A close-up (`RigConfig.visible_height` below 1) shows only the top fraction h of the standing
body's height: the cut lies ``h x standing height`` below the posed body's crown, the camera
aims above the middle of the part shown, and its focal is solved so that the image's bottom
edge passes exactly through the cut (at the body's axis): at the rig's distances a close-up
is a longer lens, as a photo's framing is.
"""

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from model.config import RigConfig, from_dict

_MAX_ELEVATION_DEG = 85.0  # the look-at frame needs a horizontal right axis
_UP = np.array([0.0, 1.0, 0.0])


class RigError(ValueError):
    """A rig description that cannot be used (unknown preset, impossible ranges)."""


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking at the body.

    Attributes:
        k: (3, 3) intrinsics, full-image pixels (OpenCV: integer values at pixel centres).
        rotation: (3, 3) world -> camera rotation.
        translation: (3,) world -> camera translation, metres.
        image_size: (W, H) of the full image, pixels.
    """

    k: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    image_size: tuple[int, int]
    visible_height: float = 1.0  # the fraction of the standing body the view was framed on

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> camera frame (N, 3), metres."""
        out: np.ndarray = points @ self.rotation.T + self.translation
        return out

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) -> (pixels (N, 2), depth (N,) metres)."""
        cam = self.to_camera(points)
        depth = cam[:, 2]
        uvw = cam @ self.k.T
        return uvw[:, :2] / np.maximum(depth, 1e-9)[:, None], depth

    @property
    def center(self) -> np.ndarray:
        """(3,) optical centre in the world, metres."""
        out: np.ndarray = -self.rotation.T @ self.translation
        return out


def look_at(position: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """World -> camera rotation (3, 3) of an OpenCV camera at `position` looking at `target`."""
    z = target - position
    z = z / np.linalg.norm(z)
    x = np.cross(z, _UP)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)  # points down in the image for an upright camera
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    roll = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    out: np.ndarray = roll @ np.stack([x, y, z])
    return out


def validate_rig(rig: RigConfig) -> None:
    """Raise `RigError` for ranges that cannot produce cameras."""
    lo, hi = rig.num_views
    if not 1 <= lo <= hi:
        raise RigError(f"rig {rig.name!r}: num_views must satisfy 1 <= low <= high, got {lo, hi}")
    if rig.layout not in ("random", "ring"):
        raise RigError(f"rig {rig.name!r}: layout must be 'random' or 'ring', got {rig.layout!r}")
    for name in ("azimuth_deg", "elevation_deg", "distance_m", "focal_px", "roll_deg"):
        low, high = getattr(rig, name)
        if low > high:
            raise RigError(f"rig {rig.name!r}: {name} range is reversed: {low, high}")
    if max(abs(e) for e in rig.elevation_deg) > _MAX_ELEVATION_DEG:
        raise RigError(f"rig {rig.name!r}: |elevation| must be <= {_MAX_ELEVATION_DEG} deg")
    if rig.distance_m[0] <= 0.5 or rig.focal_px[0] <= 0:
        raise RigError(f"rig {rig.name!r}: distances must exceed 0.5 m and focals be positive")
    if min(rig.image_size) < 16:
        raise RigError(f"rig {rig.name!r}: image_size {rig.image_size} is too small")
    low, high = rig.visible_height
    if not 0.1 <= low <= high <= 1.0:
        raise RigError(f"rig {rig.name!r}: visible_height must satisfy 0.1 <= low <= high <= 1, "
                       f"got {low, high}")


@dataclass(frozen=True)
class BodyHeight:
    """Where a close-up's cut is measured from.

    Attributes:
        crown: (3,) the top of the head in the posed body (world), metres.
        standing_m: the height of the same body standing (rest pose), metres.
    """

    crown: np.ndarray
    standing_m: float


def is_close_up(rig: RigConfig) -> bool:
    """Whether the rig frames (some) views on part of the body."""
    return tuple(rig.visible_height) != (1.0, 1.0)


def _azimuths(rng: np.random.Generator, rig: RigConfig, count: int) -> np.ndarray:
    low, high = np.radians(rig.azimuth_deg)
    if rig.layout == "random":
        return rng.uniform(low, high, size=count)
    start = rng.uniform(low, high)
    ring: npt.NDArray[np.float64] = start + 2.0 * np.pi * np.arange(count) / count
    jitter: npt.NDArray[np.float64] = rng.normal(0.0, np.radians(rig.azimuth_jitter_deg),
                                                 size=count)
    return ring + jitter


def _draw_camera(rng: np.random.Generator, rig: RigConfig, azimuth: float, aim: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, float]:
    """(rotation, position, focal) of one draw: elevation, distance, focal, roll; the aim
    point is jittered here."""
    width, height = rig.image_size
    elevation = np.radians(rng.uniform(*rig.elevation_deg))
    distance = rng.uniform(*rig.distance_m)
    focal = rng.uniform(*rig.focal_px)
    roll = np.radians(rng.uniform(*rig.roll_deg))
    aim = aim + rng.normal(0.0, rig.aim_jitter_m, size=3)
    offset = np.array([np.cos(elevation) * np.sin(azimuth), np.sin(elevation),
                       np.cos(elevation) * np.cos(azimuth)])
    position = aim + distance * offset
    return look_at(position, aim, roll), position, focal


def _intrinsics(focal: float, principal: np.ndarray) -> np.ndarray:
    return np.array([[focal, 0.0, principal[0]], [0.0, focal, principal[1]], [0.0, 0.0, 1.0]])


def _inside(camera: Camera, points: np.ndarray) -> bool:
    width, height = camera.image_size
    uv, depth = camera.project(points)
    return bool(((depth > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] <= width - 1)
                 & (uv[:, 1] >= 0) & (uv[:, 1] <= height - 1)).all())


def _whole_camera(rng: np.random.Generator, rig: RigConfig, azimuth: float, center: np.ndarray,
                  fit_points: np.ndarray) -> Camera:
    """A camera that sees every fit point (redrawn up to ``rig.fit_tries`` times)."""
    width, height = rig.image_size
    camera = None
    for _ in range(max(1, rig.fit_tries)):
        rotation, position, focal = _draw_camera(rng, rig, azimuth, center)
        principal = (np.array([width, height]) - 1.0) / 2.0 + rng.normal(
            0.0, rig.principal_jitter_px, size=2)
        camera = Camera(k=_intrinsics(focal, principal), rotation=rotation,
                        translation=-rotation @ position, image_size=(width, height))
        if _inside(camera, fit_points):
            break
    assert camera is not None  # fit_tries >= 1
    return camera


def _close_up_camera(rng: np.random.Generator, rig: RigConfig, azimuth: float,
                     fraction: float, body: BodyHeight, fit_points: np.ndarray) -> Camera:
    """A camera whose image's bottom edge cuts the body `fraction` of its standing height
    below the crown (module docstring); redrawn up to ``rig.fit_tries`` times until the crown
    and the upper three quarters of the part shown lie inside the image."""
    width, height = rig.image_size
    shown = fraction * body.standing_m
    cut_y = float(body.crown[1]) - shown
    upper = np.vstack([fit_points[fit_points[:, 1] >= cut_y + 0.25 * shown], body.crown])
    axis = (upper.min(axis=0) + upper.max(axis=0)) / 2.0  # x, z: the part shown's middle
    cut = np.array([axis[0], cut_y, axis[2]])
    camera = None
    for _ in range(max(1, rig.fit_tries)):
        aim = cut + np.array([0.0, rng.uniform(0.52, 0.6) * shown, 0.0])
        rotation, position, _ = _draw_camera(rng, rig, azimuth, aim)
        principal = (np.array([width, height]) - 1.0) / 2.0 + rng.normal(
            0.0, rig.principal_jitter_px, size=2)
        below = rotation @ (cut - position)  # the cut in the camera frame
        slope = below[1] / max(below[2], 1e-9)
        # f * slope + c_y = H - 0.5: the bottom edge of the last pixel row
        focal = (height - 0.5 - principal[1]) / slope if slope > 1e-6 else rig.focal_px[1]
        camera = Camera(k=_intrinsics(focal, principal), rotation=rotation,
                        translation=-rotation @ position, image_size=(width, height),
                        visible_height=fraction)
        if slope > 1e-6 and _inside(camera, upper):
            break
    assert camera is not None  # fit_tries >= 1
    return camera


def sample_cameras(
    rng: np.random.Generator, rig: RigConfig, center: np.ndarray, fit_points: np.ndarray,
    body: BodyHeight | None = None,
) -> list[Camera]:
    """Draw the cameras of one sample.

    Each camera draws azimuth (from the layout), elevation, distance, focal, roll, principal
    point and aim jitter; everything but the azimuth is redrawn (up to ``rig.fit_tries``
    times) until every fit point lies in front of the camera and inside the image. In a
    close-up rig each camera first draws its visible height h from ``rig.visible_height``;
    below 1 it is framed on the top h of the body instead (`_close_up_camera`, its focal
    solved).

    Args:
        rng: the sample's random generator.
        rig: ranges of the rig.
        center: (3,) body centre in the world (the aim point before jitter), metres.
        fit_points: (N, 3) world points that should be in view, e.g. a subset of vertices.
        body: the crown and standing height; needed by a close-up rig.

    Returns:
        Between ``rig.num_views[0]`` and ``rig.num_views[1]`` cameras.
    """
    validate_rig(rig)
    close_up = is_close_up(rig)
    if close_up and body is None:
        raise RigError(f"rig {rig.name!r}: a close-up rig needs the body's crown and height")
    count = int(rng.integers(rig.num_views[0], rig.num_views[1] + 1))
    cameras = []
    for azimuth in _azimuths(rng, rig, count):
        fraction = float(rng.uniform(*rig.visible_height)) if close_up else 1.0
        if fraction < 1.0 and body is not None:
            cameras.append(_close_up_camera(rng, rig, azimuth, fraction, body, fit_points))
        else:
            cameras.append(_whole_camera(rng, rig, azimuth, center, fit_points))
    return cameras


RIGS: dict[str, RigConfig] = {
    # the training distribution: 1..16 cameras anywhere around, a moderate elevation band
    "train": RigConfig(),
    # unseen elevations: every camera looks down steeply from above the training band
    "high": RigConfig(name="high", elevation_deg=(50.0, 75.0)),
    # unseen elevations from below the training band (ground-level cameras looking up)
    "low": RigConfig(name="low", elevation_deg=(-35.0, -15.0), distance_m=(3.0, 7.0)),
    # a fixed studio-like layout: 4 cameras on a ring, as in Human3.6M
    "ring4": RigConfig(name="ring4", num_views=(4, 4), layout="ring", azimuth_deg=(-45.0, 45.0),
                       azimuth_jitter_deg=5.0, elevation_deg=(5.0, 20.0), distance_m=(4.0, 6.0),
                       focal_px=(1100.0, 1200.0), roll_deg=(-2.0, 2.0)),
    # 8 evenly spaced cameras, for the error-vs-views evaluation
    "ring8": RigConfig(name="ring8", num_views=(8, 8), layout="ring", azimuth_jitter_deg=8.0),
    # held out from "train" in everything: far telephoto cameras, strong roll, high band
    "heldout": RigConfig(name="heldout", elevation_deg=(40.0, 60.0), distance_m=(7.0, 10.0),
                         focal_px=(1500.0, 2200.0), roll_deg=(-25.0, 25.0)),
}


def load_rig(spec: str) -> RigConfig:
    """A preset name from `RIGS`, or a JSON file of `RigConfig` fields (missing = default)."""
    if spec in RIGS:
        rig = RIGS[spec]
    elif spec.endswith(".json") and Path(spec).is_file():
        data = json.loads(Path(spec).read_text())
        try:
            rig = from_dict(RigConfig, data)
        except (TypeError, ValueError) as exc:
            raise RigError(f"{spec}: not a rig description: {exc}") from exc
        if "name" not in data:
            rig = dataclasses.replace(rig, name=Path(spec).stem)
    else:
        raise RigError(f"unknown rig {spec!r}: use one of {sorted(RIGS)} or a .json file of "
                       "RigConfig fields")
    validate_rig(rig)
    return rig
