"""Person boxes and keypoints between the frames of a view: full-image pixels (what the API
speaks) and the pixels of a reduced decode (JPEG DCT scaling), and the checks a given box must
pass. Pixel centres scale about -0.5: a 2:1 decode averages full pixels 2i and 2i+1 into i.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from model.inference.errors import InferenceError
from model.inference.images import MIN_BOX_SIDE_PX
from model.inference.outputs import Box, ViewKeypoints

if TYPE_CHECKING:
    from model.inference.detection import Pose


def as_box(box: Sequence[float], view: int, where: str = "") -> Box:
    """Four finite numbers with x2 > x1 and y2 > y1, or `InferenceError` naming view `view`."""
    try:
        values = [float(v) for v in box]
    except (TypeError, ValueError):
        values = []
    if len(values) != 4 or not all(np.isfinite(values)):
        raise InferenceError(f"a box{where} is 4 finite numbers [x1, y1, x2, y2], got {box}",
                             "box_wrong_shape", view, "box")
    x1, y1, x2, y2 = values
    if not (x2 > x1 and y2 > y1):
        raise InferenceError(f"box{where} {values} needs x2 > x1 and y2 > y1",
                             "box_wrong_order", view, "box")
    return (x1, y1, x2, y2)


def check_box(box: Box, size: tuple[int, int], view: int) -> None:
    """A given box must lie inside its image and be at least `MIN_BOX_SIDE_PX` on each side.

    Raises:
        InferenceError: ``box_outside_image`` or ``box_too_small``.
    """
    w, h = size
    x1, y1, x2, y2 = box
    if x1 < 0 or y1 < 0 or x2 > w or y2 > h:
        raise InferenceError(
            f"box {list(box)} leaves the {w}x{h} image (EXIF orientation applied)",
            "box_outside_image", view, "box")
    if min(x2 - x1, y2 - y1) < MIN_BOX_SIDE_PX:
        raise InferenceError(
            f"box {list(box)} is {x2 - x1:g}x{y2 - y1:g} pixels; both sides must be at least "
            f"{MIN_BOX_SIDE_PX}", "box_too_small", view, "box")


def box_to_decoded(box: Box, sx: float, sy: float) -> Box:
    """A full-image box in the pixels of a reduced decode (inverse of `_box_to_full`)."""
    x1, y1, x2, y2 = box
    return ((x1 + 0.5) * sx - 0.5, (y1 + 0.5) * sy - 0.5,
            (x2 + 0.5) * sx - 0.5, (y2 + 0.5) * sy - 0.5)


def keypoints_to_full(pose: Pose, sx: float, sy: float) -> ViewKeypoints:
    """A keypoint model's result on a reduced decode (sx, sy decoded px per full px)."""
    points = np.asarray(pose.keypoints, dtype=np.float64)
    scale = np.array([sx, sy])
    return ViewKeypoints(
        points=(points + 0.5) / scale - 0.5,
        visibility=np.asarray(pose.visibility, dtype=np.float64),
        presence=np.asarray(pose.presence, dtype=np.float64),
        score=float(pose.score),
        detector_score=None if pose.detector_score is None else float(pose.detector_score),
    )


def box_to_full(box: Box, sx: float, sy: float, w: int, h: int) -> Box:
    """A box in decoded-image pixels -> full-image pixels, clipped to the image."""
    x1, y1, x2, y2 = box
    return (max(0.0, (x1 + 0.5) / sx - 0.5), max(0.0, (y1 + 0.5) / sy - 0.5),
            min(float(w), (x2 + 0.5) / sx - 0.5), min(float(h), (y2 + 0.5) / sy - 0.5))
