"""The landmark model's decoding against a hand-built output (no model run)."""

import math

import numpy as np

from model.keypoints.landmarks import Roi, decode_landmarks, refine_from_heatmap


def _outputs(xy_crop: tuple[float, float], world: tuple[float, float, float]
             ) -> list[np.ndarray]:
    raw = np.zeros((39, 5), np.float32)
    raw[:, 0], raw[:, 1] = xy_crop
    raw[:, 2] = 32.0  # z, crop px
    raw[:, 3] = 0.0  # visibility logit -> 0.5
    raw[:, 4] = 3.0  # presence logit
    heatmap = np.full((1, 64, 64, 39), -20.0, np.float32)  # no refinement
    return [raw.reshape(1, 195), np.array([[0.9]], np.float32),
            np.zeros((1, 256, 256, 1), np.float32), heatmap,
            np.tile(np.asarray(world, np.float32), 39).reshape(1, 117)]


def test_decode_maps_the_crop_back_through_a_rotated_region() -> None:
    roi = Roi((100.0, 100.0), 50.0, math.pi / 2)
    lm = decode_landmarks(_outputs((128.0, 64.0), (0.1, 0.2, 0.3)), roi)
    # crop (0.5, 0.25) is 12.5 px above the centre; the region's "up" is the image's +x
    np.testing.assert_allclose(lm.keypoints, np.tile([112.5, 100.0], (33, 1)), atol=1e-4)
    np.testing.assert_allclose(lm.auxiliary, np.tile([112.5, 100.0], (2, 1)), atol=1e-4)
    np.testing.assert_allclose(lm.visibility, 0.5, atol=1e-6)
    np.testing.assert_allclose(lm.presence, 1 / (1 + math.exp(-3.0)), atol=1e-6)
    np.testing.assert_allclose(lm.depth, 32.0 / 256 * 50.0, atol=1e-5)
    # world x, y rotated by the region's rotation: (c x - s y, s x + c y), z kept
    np.testing.assert_allclose(lm.world, np.tile([-0.2, 0.1, 0.3], (33, 1)), atol=1e-6)
    assert lm.score == np.float32(0.9)


def test_heatmap_refinement_moves_confident_points_only() -> None:
    heatmap = np.full((64, 64, 2), -20.0)
    heatmap[30, 40, 0] = 10.0  # a confident peak near landmark 0
    heatmap[10, 10, 1] = -1.0  # a weak one (sigmoid 0.27 < 0.5) near landmark 1
    xy = np.array([[41.5 / 64, 31.2 / 64], [10.5 / 64, 10.5 / 64]])
    out = refine_from_heatmap(xy, heatmap)
    np.testing.assert_allclose(out[0], [40 / 64, 30 / 64], atol=1e-6)  # cell index / size
    np.testing.assert_allclose(out[1], xy[1])
    # a point outside the heatmap stays where it is
    np.testing.assert_allclose(refine_from_heatmap(np.array([[1.2, 0.5]]), heatmap[..., :1]),
                               [[1.2, 0.5]])


def _refine_one_by_one(xy: np.ndarray, heatmap: np.ndarray) -> np.ndarray:
    """The window mean written landmark by landmark, as MediaPipe's C++ loops (the oracle)."""
    hm_h, hm_w, _ = heatmap.shape
    out = xy.copy()
    for i, (x, y) in enumerate(xy):
        if not (np.isfinite(x) and np.isfinite(y)) or x < 0 or y < 0:
            continue
        col, row = int(x * hm_w), int(y * hm_h)
        if not (col < hm_w and row < hm_h):
            continue
        r0, r1, c0, c1 = max(0, row - 3), min(hm_h, row + 4), max(0, col - 3), min(hm_w, col + 4)
        conf = 1.0 / (1.0 + np.exp(-heatmap[r0:r1, c0:c1, i].astype(np.float64)))
        if conf.max() >= 0.5 and conf.sum() > 0:
            rows, cols = np.mgrid[r0:r1, c0:c1]
            out[i] = [(cols * conf).sum() / hm_w / conf.sum(),
                      (rows * conf).sum() / hm_h / conf.sum()]
    return out


def test_heatmap_refinement_equals_the_landmark_by_landmark_window_mean() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        heatmap = rng.normal(-2.0, 3.0, (64, 64, 39)).astype(np.float32)
        xy = rng.uniform(-0.1, 1.1, (39, 2))  # some outside, many at the edges' windows
        xy[rng.integers(39)] = np.nan
        np.testing.assert_allclose(refine_from_heatmap(xy, heatmap),
                                   _refine_one_by_one(xy, heatmap), rtol=0, atol=1e-12)
