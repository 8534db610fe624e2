"""BlazePose's person detector around the model: letterbox, SSD anchors, decoding, weighted NMS.

Written for this project from the options in MediaPipe's graph
`mediapipe/modules/pose_detection/pose_detection_cpu.pbtxt` (google/mediapipe) and the
calculators it names (`ssd_anchors_calculator.cc`, `tensors_to_detections_calculator.cc`,
`non_max_suppression_calculator.cc`, `detection_letterbox_removal_calculator.cc`). The model
predicts, per anchor, a face box and 4 alignment keypoints: 0 the mid-hip centre, 1 a point
whose distance and direction from it give the full body's size and rotation (2 and 3 do the
same for the upper body). Coordinates here are normalised to the 224x224 letterboxed input
until `remove_letterbox` maps them to image pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# ImageToTensorCalculatorOptions in pose_detection_cpu.pbtxt
INPUT_SIZE = 224
INPUT_RANGE = (-1.0, 1.0)  # output_tensor_float_range; border_mode BORDER_ZERO (pixel 0 -> -1)
# SsdAnchorsCalculatorOptions in pose_detection_cpu.pbtxt
ANCHOR_STRIDES = (8, 16, 32, 32, 32)  # num_layers 5; min/max_scale unused: fixed_anchor_size
ANCHOR_OFFSET = 0.5  # anchor_offset_x, anchor_offset_y
ANCHORS_PER_CELL = 2  # aspect_ratios [1.0] + the interpolated scale (default ratio 1.0)
# TensorsToDetectionsCalculatorOptions in pose_detection_cpu.pbtxt
NUM_BOXES = 2254
NUM_COORDS = 12  # box (x_center, y_center, w, h) then 4 keypoints (x, y): reverse_output_order
NUM_KEYPOINTS = 4
COORD_SCALE = 224.0  # x_scale, y_scale, w_scale, h_scale
SCORE_CLIP = 100.0  # score_clipping_thresh, applied before the sigmoid
MIN_SCORE = 0.5  # min_score_thresh
# NonMaxSuppressionCalculatorOptions in pose_detection_cpu.pbtxt: WEIGHTED, IoU
NMS_IOU = 0.3  # min_suppression_threshold


@dataclass(frozen=True)
class Detection:
    """One detected person.

    Attributes:
        score: sigmoid of the model's logit, in (0, 1).
        box: (4,) x1, y1, x2, y2 of the face box (the detector boxes the face).
        keypoints: (4, 2) x, y of the alignment keypoints (mid-hip, full-body scale point,
            mid-shoulder, upper-body scale point).
    """

    score: float
    box: np.ndarray
    keypoints: np.ndarray


def ssd_anchors() -> np.ndarray:
    """The 2254 anchor centres of the pose detector, normalised to the input.

    `SsdAnchorsCalculator` walks the layers; consecutive layers with the same stride share
    one feature map, whose cells get every such layer's anchors (here 2 each: the aspect
    ratio 1.0 and the interpolated scale). With `fixed_anchor_size` every anchor is 1 x 1, so
    only the centres ((x + 0.5) / fw, (y + 0.5) / fh) matter. Order: layer group, row, column,
    anchor.

    Returns:
        (2254, 2) float32 x, y in [0, 1].
    """
    centres = []
    layer = 0
    while layer < len(ANCHOR_STRIDES):
        stride = ANCHOR_STRIDES[layer]
        same = 0
        while layer + same < len(ANCHOR_STRIDES) and ANCHOR_STRIDES[layer + same] == stride:
            same += 1
        size = int(np.ceil(INPUT_SIZE / stride))
        ys, xs = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
        grid = (np.stack([xs, ys], axis=-1).reshape(-1, 2) + ANCHOR_OFFSET) / size  # (S*S, 2)
        centres.append(np.repeat(grid, ANCHORS_PER_CELL * same, axis=0))
        layer += same
    return np.concatenate(centres).astype(np.float32)


def letterbox(image: np.ndarray, size: int = INPUT_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """Fit the image into a size x size square, keeping its aspect ratio, zero-padded.

    Args:
        image: (H, W, 3) uint8 RGB, H and W >= 1.
        size: output side, pixels.

    Returns:
        tensor: (1, size, size, 3) float32 in INPUT_RANGE, the image centred.
        padding: (4,) left, top, right, bottom padding as fractions of the output side.
    """
    import cv2

    h, w = image.shape[:2]
    scale = min(size / w, size / h)
    nw, nh = max(1, round(w * scale)), max(1, round(h * scale))
    resized = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA if scale < 1
                         else cv2.INTER_LINEAR)
    canvas = np.zeros((size, size, 3), np.uint8)
    left, top = (size - nw) // 2, (size - nh) // 2
    canvas[top:top + nh, left:left + nw] = resized
    lo, hi = INPUT_RANGE
    tensor = canvas.astype(np.float32) * ((hi - lo) / 255.0) + lo
    padding = np.array([left, top, size - nw - left, size - nh - top], np.float64) / size
    return tensor[None], padding


def decode_detections(raw_boxes: np.ndarray, raw_scores: np.ndarray, anchors: np.ndarray,
                      min_score: float = MIN_SCORE
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Anchor-relative model outputs -> scored boxes and keypoints above `min_score`.

    x = raw / 224 * anchor_w + anchor_x (anchor_w = 1), likewise y; w = raw_w / 224.

    Args:
        raw_boxes: (2254, 12) float32, the detector's first output without its batch axis.
        raw_scores: (2254, 1) or (2254,) float32 logits.
        anchors: (2254, 2) from `ssd_anchors`.
        min_score: keep anchors whose sigmoid score is at least this.

    Returns:
        scores: (N,) float64; boxes: (N, 4) x1, y1, x2, y2; keypoints: (N, 4, 2) x, y; all
        normalised to the letterboxed input, in descending score order.
    """
    logits = np.clip(raw_scores.reshape(-1).astype(np.float64), -SCORE_CLIP, SCORE_CLIP)
    scores = 1.0 / (1.0 + np.exp(-logits))
    keep = np.nonzero(scores >= min_score)[0]
    keep = keep[np.argsort(-scores[keep], kind="stable")]
    raw = raw_boxes[keep].astype(np.float64) / COORD_SCALE  # (N, 12)
    centre = raw[:, :2] + anchors[keep]
    half = raw[:, 2:4] / 2.0
    boxes = np.concatenate([centre - half, centre + half], axis=1)
    keypoints = raw[:, 4:].reshape(-1, NUM_KEYPOINTS, 2) + anchors[keep][:, None]
    return scores[keep], boxes, keypoints


def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one box (4,) with each of boxes (N, 4), all x1, y1, x2, y2. Returns (N,)."""
    lo = np.maximum(box[:2], boxes[:, :2])
    hi = np.minimum(box[2:], boxes[:, 2:])
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=1)
    area = np.prod(np.clip(box[2:] - box[:2], 0.0, None))
    areas = np.prod(np.clip(boxes[:, 2:] - boxes[:, :2], 0.0, None), axis=1)
    union = area + areas - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def weighted_nms(scores: np.ndarray, boxes: np.ndarray, keypoints: np.ndarray,
                 iou_threshold: float = NMS_IOU) -> list[Detection]:
    """MediaPipe's WEIGHTED non-maximum suppression.

    The best remaining detection gathers every remaining one whose IoU with it exceeds the
    threshold (itself included); its box corners and keypoints become their score-weighted
    means, its score stays the best one. Repeat on the rest.

    Args:
        scores: (N,) in descending order; boxes: (N, 4); keypoints: (N, K, 2).
        iou_threshold: the overlap above which detections merge.

    Returns:
        The merged detections, best first.
    """
    out = []
    remaining = np.arange(len(scores))
    while len(remaining):
        best = remaining[0]
        iou = box_iou(boxes[best], boxes[remaining])
        group = remaining[iou > iou_threshold]
        if len(group) == 0:  # a degenerate (zero-area) best box overlaps nothing
            group = remaining[:1]
        w = scores[group] / scores[group].sum()
        out.append(Detection(
            score=float(scores[best]),
            box=(w[:, None] * boxes[group]).sum(axis=0),
            keypoints=(w[:, None, None] * keypoints[group]).sum(axis=0),
        ))
        remaining = np.setdiff1d(remaining, group, assume_unique=True)  # still score order
    return out


def remove_letterbox(detection: Detection, padding: np.ndarray, width: int, height: int
                     ) -> Detection:
    """Letterboxed-input coordinates -> image pixels.

    Args:
        detection: normalised to the letterboxed input.
        padding: (4,) from `letterbox`.
        width: image width, pixels.
        height: image height, pixels.
    """
    left, top, right, bottom = padding
    scale = np.array([width / (1.0 - left - right), height / (1.0 - top - bottom)])
    offset = np.array([left, top])
    box = ((detection.box.reshape(2, 2) - offset) * scale).reshape(4)
    keypoints = (detection.keypoints - offset) * scale
    return Detection(detection.score, box, keypoints)
