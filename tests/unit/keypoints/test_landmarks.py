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
