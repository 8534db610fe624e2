"""The detector's pre/post-processing against hand-computed values (no model run)."""

import math

import numpy as np
import pytest

from model.keypoints.detector import (
    COORD_SCALE,
    NUM_BOXES,
    Detection,
    decode_detections,
    letterbox,
    remove_letterbox,
    ssd_anchors,
    weighted_nms,
)
from model.keypoints.landmarks import Roi, roi_from_alignment, roi_matrix


def test_anchor_count_and_centres() -> None:
    anchors = ssd_anchors()
    assert anchors.shape == (NUM_BOXES, 2) == (2254, 2)
    # stride 8: a 28x28 map, 2 anchors per cell, row-major
    np.testing.assert_allclose(anchors[0], [0.5 / 28, 0.5 / 28], rtol=1e-6)
    np.testing.assert_allclose(anchors[1], anchors[0])
    np.testing.assert_allclose(anchors[2], [1.5 / 28, 0.5 / 28], rtol=1e-6)
    np.testing.assert_allclose(anchors[2 * 28], [0.5 / 28, 1.5 / 28], rtol=1e-6)
    # stride 16: a 14x14 map from index 28*28*2 = 1568
    np.testing.assert_allclose(anchors[1568], [0.5 / 14, 0.5 / 14], rtol=1e-6)
    np.testing.assert_allclose(anchors[1567], [27.5 / 28, 27.5 / 28], rtol=1e-6)
    # the three stride-32 layers share one 7x7 map: 6 anchors per cell from 1568 + 392
    start = 1568 + 14 * 14 * 2
    np.testing.assert_allclose(anchors[start:start + 6], np.tile([0.5 / 7, 0.5 / 7], (6, 1)),
                               rtol=1e-6)
    np.testing.assert_allclose(anchors[start + 6], [1.5 / 7, 0.5 / 7], rtol=1e-6)
    np.testing.assert_allclose(anchors[-1], [6.5 / 7, 6.5 / 7], rtol=1e-6)


def _raw(anchors: np.ndarray, entries: dict[int, tuple[float, tuple[float, ...]]]
         ) -> tuple[np.ndarray, np.ndarray]:
    """A detector output with logit -20 everywhere but at the given anchors, whose box centre,
    size and keypoints are given normalised (centre and keypoints absolute)."""
    boxes = np.zeros((NUM_BOXES, 12), np.float32)
    scores = np.full((NUM_BOXES, 1), -20.0, np.float32)
    for i, (logit, (cx, cy, w, h, *kps)) in entries.items():
        scores[i] = logit
        rel = np.array([cx, cy, w, h, *kps], np.float64)
        rel[[0, 1]] -= anchors[i]
        rel[4::2] -= anchors[i, 0]
        rel[5::2] -= anchors[i, 1]
        boxes[i] = rel * COORD_SCALE
    return boxes, scores


def test_decode_hand_built_output() -> None:
    anchors = ssd_anchors()
    kps = (0.5, 0.6, 0.5, 0.3, 0.5, 0.4, 0.5, 0.2)
    boxes, scores = _raw(anchors, {100: (2.0, (0.5, 0.25, 0.1, 0.2, *kps)),
                                   2000: (0.1, (0.2, 0.2, 0.1, 0.1, *kps))})
    s, b, k = decode_detections(boxes, scores, anchors)
    # sigmoid(2) = 0.88 and sigmoid(0.1) = 0.52 pass the 0.5 threshold, sigmoid(-20) does not
    assert s.shape == (2,) and s[0] > s[1]
    np.testing.assert_allclose(b[1], [0.15, 0.15, 0.25, 0.25], atol=1e-5)
    s, b, k = decode_detections(boxes, scores, anchors, min_score=0.6)
    assert len(s) == 1
    np.testing.assert_allclose(s[0], 1 / (1 + math.exp(-2.0)), rtol=1e-6)
    np.testing.assert_allclose(b[0], [0.45, 0.15, 0.55, 0.35], atol=1e-5)
    np.testing.assert_allclose(k[0], np.reshape(kps, (4, 2)), atol=1e-5)


def test_weighted_nms_merges_overlaps_by_score() -> None:
    scores = np.array([0.9, 0.6, 0.8])
    boxes = np.array([[0.0, 0.0, 1.0, 1.0], [0.1, 0.0, 1.1, 1.0], [5.0, 5.0, 6.0, 6.0]])
    keypoints = np.stack([np.full((4, 2), 1.0), np.full((4, 2), 2.0), np.full((4, 2), 9.0)])
    out = weighted_nms(scores, boxes, keypoints)
    assert [d.score for d in out] == [0.9, 0.8]
    w = np.array([0.9, 0.6]) / 1.5
    np.testing.assert_allclose(out[0].box, w @ boxes[:2])
    np.testing.assert_allclose(out[0].keypoints, np.full((4, 2), w @ [1.0, 2.0]))
    np.testing.assert_allclose(out[1].box, boxes[2])


def test_letterbox_round_trip() -> None:
    image = np.zeros((100, 200, 3), np.uint8)
    image[:, :100] = 255
    tensor, padding = letterbox(image)
    assert tensor.shape == (1, 224, 224, 3)
    np.testing.assert_allclose(padding, [0.0, 0.25, 0.0, 0.25])
    assert tensor[0, 0, 0, 0] == -1.0 and tensor[0, 112, 10, 0] == 1.0  # pad, white half
    # the point (150, 50) of the image is at (0.75, 0.5) of the letterboxed input
    det = Detection(0.9, np.array([0.5, 0.25, 1.0, 0.75]), np.full((4, 2), [0.75, 0.5]))
    back = remove_letterbox(det, padding, 200, 100)
    np.testing.assert_allclose(back.box, [100.0, 0.0, 200.0, 100.0])
    np.testing.assert_allclose(back.keypoints, np.full((4, 2), [150.0, 50.0]))


@pytest.mark.parametrize(("direction", "rotation"), [((0, -1), 0.0), ((1, 0), math.pi / 2),
                                                     ((-1, 0), -math.pi / 2)])
def test_roi_from_alignment_puts_the_scale_point_on_top(direction: tuple[int, int],
                                                        rotation: float) -> None:
    hip = np.array([300.0, 200.0])
    scale_point = hip + 80.0 * np.asarray(direction)
    roi = roi_from_alignment(hip, scale_point)
    assert roi.size == pytest.approx(2 * 80 * 1.25)
    assert roi.rotation == pytest.approx(rotation)
    m = roi_matrix(roi, 256)
    # the hip is the crop's centre, the scale point straight above it at 1/2.5 of the side
    inv = np.linalg.inv(np.vstack([m, [0, 0, 1]]))
    np.testing.assert_allclose(inv[:2] @ [*hip, 1], [128.0, 128.0], atol=1e-9)
    np.testing.assert_allclose(inv[:2] @ [*scale_point, 1], [128.0, 128.0 - 256 / 2.5],
                               atol=1e-9)


def test_roi_matrix_maps_crop_corners() -> None:
    m = roi_matrix(Roi((50.0, 60.0), 20.0, 0.0), 256)
    np.testing.assert_allclose(m @ [0, 0, 1], [40.0, 50.0])
    np.testing.assert_allclose(m @ [256, 256, 1], [60.0, 70.0])
