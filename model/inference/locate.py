"""Where the person is in a view: the given box, a detection, or the whole image, with the
keypoint model's points when it ran; and boxes and keypoints between the frames of a view.

A body cut by the frame (a close-up): the keypoint model predicts its points outside the
image too, and its whole-body box (`Pose.extent`) runs past the edge. The crop follows that
whole-body box (padded grey beyond the image, `model.data.crop.PAD_VALUE`), so the network sees the
part shown at a whole body's scale; the points outside the image get presence 0, so that the
refinement does not fit them (its confidence is visibility x presence), and the view is
`truncated` when a body point lies outside the image.

A view may be a reduced decode (JPEG DCT scaling) of its full image: detectors read the
decoded pixels, while boxes and keypoints always come back in full-image pixels (what the API
speaks). Pixel centres scale about -0.5: a 2:1 decode averages full pixels 2i and 2i+1 into i.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from model.inference.boxes import Box, as_box, check_box
from model.inference.outputs import BoxSource, ViewKeypoints

if TYPE_CHECKING:
    from model.inference.detection import KeypointDetector, PersonDetector, Pose


BODY_POINTS = range(11, 33)  # BlazePose's shoulders to feet (joint_map.BLAZEPOSE_NAMES)
TRUNCATION_MARGIN = 0.02  # a body point this far (x the body box's longer side) outside the
# image makes the view truncated; nearer, it is the edge's rounding (a heel on the border)


@dataclass(frozen=True)
class Located:
    """Where the person of one view is."""

    box: Box  # the person box, full-image pixels, inside the image
    source: BoxSource
    keypoints: ViewKeypoints | None  # the keypoint model's points, if it ran and found one
    crop_box: Box  # what the crop is drawn around: the whole body's box where it was detected
    truncated: bool  # the keypoint model's body points run past the image's edge
    people: int | None  # people the detector found; None where none ran on the whole image


def locate_person(
    image: np.ndarray,
    given: Sequence[float] | None,
    size: tuple[int, int],
    view: int,
    keypoints: KeypointDetector | None,
    detector: PersonDetector | None,
    with_keypoints: bool,
) -> Located:
    """The view's person box (given, detected or the whole image) and its keypoints.

    Args:
        image: (h, w, 3) uint8 RGB, possibly a reduced decode of the full image.
        given: the caller's box in full-image pixels, or None to detect.
        size: the full image's (W, H), pixels.
        view: the view's index, for errors.
        keypoints: the keypoint model; it is the detector of a view without a box, and reads
            a given box too when `with_keypoints`.
        detector: the person detector of a view without a box where no keypoint model runs.
        with_keypoints: run the keypoint model inside a given box too.

    Returns:
        The box and where it came from, full-image pixels, the keypoints (or None), the box
        the crop follows (the whole body's, past the image edge, when the keypoint model
        detected it), whether the body is cut by the frame, and how many people were found.

    Raises:
        InferenceError: a given box that is malformed or does not fit its image.
    """
    w, h = size
    sx, sy = image.shape[1] / w, image.shape[0] / h  # decoded pixels per full pixel
    box: Box | None = None
    source: BoxSource = "full_image"
    if given is not None:
        box, source = as_box(given, view), "given"
        check_box(box, size, view)
    seen = None
    crop_box: Box | None = None
    people: int | None = None
    if keypoints is not None and (given is None or with_keypoints):
        inside = None if box is None else box_to_decoded(box, sx, sy)
        pose = keypoints(image, inside)
        people = 0 if given is None else None
        if pose is not None:
            seen = within_image(keypoints_to_full(pose, sx, sy), size)
            people = pose.people
            if box is None:
                box, source = box_to_full(as_box(pose.box, view, " (keypoints)"), sx, sy,
                                          w, h), "detected"
                crop_box = box_to_full(as_box(pose.extent, view, " (keypoints)"), sx, sy)
    elif box is None and detector is not None:
        found = detector(image)
        if found is not None:
            box, source = box_to_full(as_box(found, view, " (detector)"), sx, sy, w, h), \
                "detected"
    if box is None or min(box[2] - box[0], box[3] - box[1]) < 1.0:
        box, source, crop_box = (0.0, 0.0, float(w), float(h)), "full_image", None
    return Located(box, source, seen, box if crop_box is None else crop_box,
                   seen is not None and is_truncated(seen, size), people)


def within_image(seen: ViewKeypoints, size: tuple[int, int]) -> ViewKeypoints:
    """`seen` with presence 0 for the points outside the (W, H) image: they are guesses of
    where a cut-off body part lies, and are not fitted."""
    w, h = size
    x, y = seen.points[:, 0], seen.points[:, 1]
    inside = (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5)
    return replace(seen, presence=np.where(inside, seen.presence, 0.0))


def is_truncated(seen: ViewKeypoints, size: tuple[int, int]) -> bool:
    """Whether a body point (shoulders to feet) lies outside the (W, H) image by more than
    `TRUNCATION_MARGIN` of the points' extent."""
    body = seen.points[list(BODY_POINTS)]
    extent = float(np.max(body.max(axis=0) - body.min(axis=0)))
    margin = TRUNCATION_MARGIN * max(extent, 1.0)
    w, h = size
    lo, hi = body.min(axis=0), body.max(axis=0)
    return bool(lo[0] < -margin or lo[1] < -margin or hi[0] > w + margin or hi[1] > h + margin)


def box_to_decoded(box: Box, sx: float, sy: float) -> Box:
    """A full-image box in the pixels of a reduced decode (inverse of `box_to_full`)."""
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
        world=world_landmarks(pose),
    )


def world_landmarks(pose: Pose) -> np.ndarray | None:
    """The keypoint model's world landmarks (K, 3) float64 metres, where it gives them (as
    `model.keypoints.PoseResult.world_landmarks`), else None; their axes do not depend on the
    image's scale, so a reduced decode or an upscaled crop keeps them."""
    world = getattr(pose, "world_landmarks", None)
    return None if world is None else np.asarray(world, dtype=np.float64)


def box_to_full(box: Box, sx: float, sy: float, w: int | None = None, h: int | None = None
                ) -> Box:
    """A box in decoded-image pixels -> full-image pixels, clipped to the (w, h) image when
    its size is given."""
    x1, y1, x2, y2 = box
    out = ((x1 + 0.5) / sx - 0.5, (y1 + 0.5) / sy - 0.5, (x2 + 0.5) / sx - 0.5,
           (y2 + 0.5) / sy - 0.5)
    if w is None or h is None:
        return out
    return (max(0.0, out[0]), max(0.0, out[1]), min(float(w), out[2]), min(float(h), out[3]))
