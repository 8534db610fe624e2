import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from model.config import RigConfig
from model.data.rig import RIGS, RigError, load_rig, look_at, sample_cameras

CENTER = np.array([0.1, -0.2, 0.05])
# a body-sized point cloud around CENTER: 1.8 m tall, 0.6 m wide
BODY = CENTER + np.random.default_rng(0).uniform([-0.3, -0.9, -0.15], [0.3, 0.9, 0.15], (200, 3))


def _still(**changes: object) -> RigConfig:
    """A rig without randomness in the aim, principal point and roll."""
    base = RigConfig(aim_jitter_m=0.0, principal_jitter_px=0.0, roll_deg=(0.0, 0.0))
    return dataclasses.replace(base, **changes)  # type: ignore[arg-type]


def test_look_at_is_an_opencv_rotation_looking_at_the_target() -> None:
    position, target = np.array([1.0, 2.0, 5.0]), np.array([0.0, 0.5, 0.0])
    r = look_at(position, target, roll_rad=0.3)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    forward = (target - position) / np.linalg.norm(target - position)
    np.testing.assert_allclose(r[2], forward, atol=1e-12)  # camera z looks at the target
    upright = look_at(position, target)
    assert upright[1] @ np.array([0.0, 1.0, 0.0]) < 0  # camera y points down the world


def test_cameras_aim_at_the_body_and_keep_it_in_the_image() -> None:
    rig = _still(num_views=(3, 7))
    rng = np.random.default_rng(1)
    for _ in range(5):
        cams = sample_cameras(rng, rig, CENTER, BODY)
        assert 3 <= len(cams) <= 7
        for cam in cams:
            uv, depth = cam.project(CENTER[None])
            np.testing.assert_allclose(uv[0], cam.k[:2, 2], atol=1e-6)  # at the principal point
            dist = np.linalg.norm(cam.center - CENTER)
            assert rig.distance_m[0] - 1e-9 <= dist <= rig.distance_m[1] + 1e-9
            assert rig.focal_px[0] <= cam.k[0, 0] <= rig.focal_px[1]
            uv, depth = cam.project(BODY)
            w, h = cam.image_size
            assert (depth > 0).all() and (uv >= 0).all() and (uv[:, 0] <= w - 1).all()
            assert (uv[:, 1] <= h - 1).all()


def test_azimuth_and_elevation_place_the_camera() -> None:
    rng = np.random.default_rng(2)
    front = sample_cameras(rng, _still(num_views=(1, 1), azimuth_deg=(0.0, 0.0),
                                       elevation_deg=(0.0, 0.0)), CENTER, BODY)[0]
    offset = front.center - CENTER
    assert offset[2] > 0 and abs(offset[0]) < 1e-9 and abs(offset[1]) < 1e-9  # in front (+z)
    # facing the body: camera right = the body's left (+x), down = -y: Rx(pi)
    np.testing.assert_allclose(front.rotation, np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    left = sample_cameras(rng, _still(num_views=(1, 1), azimuth_deg=(90.0, 90.0),
                                      elevation_deg=(0.0, 0.0)), CENTER, BODY)[0]
    assert (left.center - CENTER)[0] > 0  # the body's left is +x
    high = sample_cameras(rng, _still(num_views=(1, 1), elevation_deg=(60.0, 60.0)),
                          CENTER, BODY)[0]
    assert (high.center - CENTER)[1] == pytest.approx(
        np.sin(np.radians(60)) * np.linalg.norm(high.center - CENTER))
    # world up appears as image up (smaller v) for an unrolled camera
    uv, _ = high.project(np.stack([CENTER, CENTER + [0.0, 0.3, 0.0]]))
    assert uv[1, 1] < uv[0, 1]


def test_ring_layout_spreads_cameras_evenly() -> None:
    rig = _still(num_views=(6, 6), layout="ring", azimuth_jitter_deg=0.0,
                 elevation_deg=(0.0, 0.0))
    cams = sample_cameras(np.random.default_rng(3), rig, CENTER, BODY)
    az = np.sort([np.arctan2(*(c.center - CENTER)[[0, 2]]) for c in cams])
    np.testing.assert_allclose(np.diff(az), np.pi / 3, atol=1e-9)


def test_seeded() -> None:
    a = sample_cameras(np.random.default_rng(4), RigConfig(), CENTER, BODY)
    b = sample_cameras(np.random.default_rng(4), RigConfig(), CENTER, BODY)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.k, y.k)
        np.testing.assert_array_equal(x.rotation, y.rotation)


def test_presets_and_json_rigs(tmp_path: Path) -> None:
    assert load_rig("train") == RigConfig()
    assert load_rig("high").elevation_deg[0] > RigConfig().elevation_deg[1]  # unseen elevations
    assert load_rig("ring4").num_views == (4, 4)
    path = tmp_path / "studio.json"
    path.write_text(json.dumps({"num_views": [2, 3], "elevation_deg": [60, 70]}))
    rig = load_rig(str(path))
    assert rig.name == "studio" and rig.num_views == (2, 3) and rig.distance_m == (2.5, 7.0)
    assert set(RIGS) >= {"train", "high", "low", "ring4", "ring8", "heldout"}


@pytest.mark.parametrize("bad", [
    {"num_views": (0, 3)}, {"num_views": (5, 2)}, {"layout": "grid"},
    {"elevation_deg": (10.0, 90.0)}, {"distance_m": (3.0, 2.0)}, {"focal_px": (-5.0, 10.0)},
])
def test_impossible_rigs_are_refused(bad: dict[str, object], tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    with pytest.raises(RigError):
        load_rig(str(path))


def test_unknown_rigs_say_what_exists(tmp_path: Path) -> None:
    with pytest.raises(RigError, match="ring4"):
        load_rig("nope")
    path = tmp_path / "wheels.json"
    path.write_text(json.dumps({"wheels": 4}))
    with pytest.raises(RigError, match="not a rig"):
        load_rig(str(path))


def test_close_up_cameras_cut_the_body_at_the_visible_height() -> None:
    from model.data.rig import BodyHeight

    crown = CENTER + np.array([0.0, 0.9, 0.0])
    body = BodyHeight(crown, 1.8)
    rig = dataclasses.replace(RigConfig(), num_views=(6, 6), visible_height=(0.45, 0.75))
    rng = np.random.default_rng(5)
    fractions = []
    for _ in range(3):
        for cam in sample_cameras(rng, rig, CENTER, BODY, body):
            w, h = cam.image_size
            assert 0.45 <= cam.visible_height <= 0.75
            fractions.append(cam.visible_height)
            shown = cam.visible_height * 1.8
            upper = BODY[BODY[:, 1] >= crown[1] - 0.75 * shown]
            axis = (upper.min(axis=0) + upper.max(axis=0)) / 2.0
            cut = np.array([axis[0], crown[1] - shown, axis[2]])
            uv, _ = cam.project(cut[None])
            assert uv[0, 1] == pytest.approx(h - 0.5, abs=1e-6)  # the bottom edge cuts there
            uv, depth = cam.project(crown[None])
            assert depth[0] > 0 and 0 <= uv[0, 1] < h - 1  # the crown is in the image
            below, _ = cam.project(BODY[BODY[:, 1] < crown[1] - shown - 0.2])
            assert (below[:, 1] > h - 1).mean() > 0.9  # most of the rest is below the frame
    assert np.ptp(fractions) > 0.1  # drawn per view


def test_close_up_rigs_are_checked() -> None:
    with pytest.raises(RigError, match="visible_height"):
        sample_cameras(np.random.default_rng(0), RigConfig(visible_height=(0.8, 0.5)),
                       CENTER, BODY)
    with pytest.raises(RigError, match="visible_height"):
        sample_cameras(np.random.default_rng(0), RigConfig(visible_height=(0.5, 1.2)),
                       CENTER, BODY)
    with pytest.raises(RigError, match="crown"):
        sample_cameras(np.random.default_rng(0), RigConfig(visible_height=(0.5, 0.7)),
                       CENTER, BODY)

