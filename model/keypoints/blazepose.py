"""BlazePose on one image: person box, 33 keypoints and world landmarks, or None.

Two LiteRT models from MediaPipe (`assets/`, Apache-2.0): the detector finds the person and
two alignment keypoints that give a rotated region; the landmark model reads that region.
With a box given, the detector is skipped and the region is the box's upright square. Where
the detector finds several people, the largest and most central one is read (`choose_person`)
and the count is kept. Then,
by default, the landmark model runs once more on the region its own two auxiliary landmarks
give (as MediaPipe tracks a person between video frames): on the renders this lowered the
median error (assets/JOINT_MAP.md, bench/results/keypoints.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from model.inference.boxes import Box
from model.keypoints.detector import (
    INPUT_SIZE as DETECTOR_SIZE,
)
from model.keypoints.detector import (
    box_iou,
    decode_detections,
    letterbox,
    remove_letterbox,
    ssd_anchors,
    weighted_nms,
)
from model.keypoints.landmarks import (
    INPUT_SIZE as LANDMARK_SIZE,
)
from model.keypoints.landmarks import (
    Landmarks,
    Roi,
    crop_roi,
    decode_landmarks,
    roi_from_alignment,
    roi_from_box,
)
from model.keypoints.runtime import DETECTOR_PATH, LANDMARK_PATH, TfliteModel

# BlazePose landmark indices used for the crown (joint_map.BLAZEPOSE_NAMES)
_LEFT_EYE, _RIGHT_EYE, _MOUTH_LEFT, _MOUTH_RIGHT = 2, 5, 9, 10


class KeypointInputError(ValueError):
    """An image that is not (H, W, 3) uint8, or a box that is not four finite numbers."""


@dataclass(frozen=True)
class KeypointConfig:
    """BlazePose settings; the thresholds are MediaPipe's (see `detector` and `landmarks`)."""

    num_threads: int = 1  # CPU threads of each LiteRT interpreter (one interpreter per thread)
    min_detection_score: float = 0.5  # detector sigmoid score to keep an anchor
    min_pose_score: float = 0.5  # landmark model's pose flag below which there is no person
    min_image_side: int = 32  # pixels; a smaller side (a 1x1 image, a 1x3000 strip) gives None
    max_aspect: float = 8.0  # longer / shorter side above which the image gives None
    tile_search: bool = True  # when the whole image shows nobody, search half-size tiles
    doubtful_score: float = 0.7  # a whole-image detection below this score whose region
    doubtful_roi_scale: float = 3.0  # is larger than this x the image's longer side is
    # dropped (a 1000 px render of a small person gave a 0.58 detection with a 4,466 px
    # region, and the tiles then found the person; a portrait's region reaches far below the
    # frame, 3.4x for grace_hopper, but it scores 0.81)
    max_roi_scale: float = 6.0  # any region larger than this x the image's longer side is
    # dropped as degenerate
    refine_passes: int = 1  # extra landmark passes, each on the region its predecessor's
    # two auxiliary landmarks give (MediaPipe's tracking region, pose_landmarks_to_roi.pbtxt)
    box_roi_scale: float = 1.36  # landmark region side / a given box's longer side (measured:
    # the no-box path's final landmark region over the true box, median on renders; JOINT_MAP.md)
    box_margin: tuple[float, float, float, float] = (0.037, 0.088, 0.036, 0.028)
    # the person box is the keypoints' box grown by these fractions of its larger extent
    # (left, top, right, bottom): the keypoints are joints, the box holds the surface (the
    # medians measured on renders, assets/JOINT_MAP.md)


class Detected(NamedTuple):
    """The detector's answer on one image."""

    roi: Roi  # the chosen person's landmark region
    score: float  # its detector score
    people: int  # how many distinct people the detector found


@dataclass(frozen=True)
class PoseResult:
    """One person in one image.

    Attributes:
        box: x1, y1, x2, y2 of the person, full-image pixels, clipped to the image.
        extent: the same box not clipped: the whole body as BlazePose predicts it, also
            where the frame cuts it (its points outside the image are predicted too).
        people: how many people the detector found, or None when a box was given (the
            detector did not run).
        score: the landmark model's pose flag in [0, 1] (how sure it is the region holds a
            person); comparable with or without a given box.
        detector_score: the detector's sigmoid score, or None when a box was given.
        keypoints: (33, 2) float32 x, y, full-image pixels (BlazePose order, see
            `joint_map.BLAZEPOSE_NAMES`).
        visibility: (33,) float32 in (0, 1): the point is in view and not occluded.
        presence: (33,) float32 in (0, 1): the point is inside the image.
        world_landmarks: (33, 3) float32 metres, origin between the hips, x right, y down
            in the image's orientation, z away from the camera.
        roi: the region the landmark model read.
    """

    box: Box
    extent: Box
    people: int | None
    score: float
    detector_score: float | None
    keypoints: np.ndarray
    visibility: np.ndarray
    presence: np.ndarray
    world_landmarks: np.ndarray
    roi: Roi


def _check_image(image: np.ndarray) -> None:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
        shape = getattr(image, "shape", None)
        raise KeypointInputError(f"expected an (H, W, 3) RGB image, got shape {shape}")
    if image.dtype != np.uint8:
        raise KeypointInputError(f"expected a uint8 image, got {image.dtype}")


class BlazePose:
    """Person box and 2D/3D keypoints from MediaPipe's BlazePose (full) on LiteRT.

    Thread-safe: each thread that calls it gets its own pair of interpreters.

    Args:
        config: thresholds and sizes.
        detector_path: the detector's .tflite file.
        landmark_path: the landmark model's .tflite file.
    """

    def __init__(self, config: KeypointConfig | None = None,
                 detector_path: str | Path = DETECTOR_PATH,
                 landmark_path: str | Path = LANDMARK_PATH) -> None:
        self.config = config or KeypointConfig()
        self.detector = TfliteModel(detector_path, self.config.num_threads)
        self.landmark_model = TfliteModel(landmark_path, self.config.num_threads)
        self.anchors = ssd_anchors()

    def _usable(self, height: int, width: int) -> bool:
        c = self.config
        lo, hi = min(height, width), max(height, width)
        return lo >= c.min_image_side and hi <= c.max_aspect * lo

    def _detect_once(self, image: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """Every detection's alignment keypoints (4, 2) in the image's pixels and its score,
        best first; degenerate regions (or far larger than the image: not a person) left out."""
        h, w = image.shape[:2]
        tensor, padding = letterbox(image, DETECTOR_SIZE)
        raw_boxes, raw_scores = self.detector(tensor)[:2]
        scores, boxes, keypoints = decode_detections(raw_boxes[0], raw_scores[0], self.anchors,
                                                     self.config.min_detection_score)
        found = []
        for detection in weighted_nms(scores, boxes, keypoints):
            person = remove_letterbox(detection, padding, w, h)
            roi = roi_from_alignment(person.keypoints[0], person.keypoints[1])
            if 2.0 <= roi.size <= self.config.max_roi_scale * max(h, w):
                found.append((person.keypoints, person.score))
        return found

    def _tiles(self, height: int, width: int) -> list[tuple[int, int, int]]:
        """Square tiles (x0, y0, side) of half the longer side, overlapping by half."""
        side = max(height, width) // 2
        side = min(side, height, width)
        if side < self.config.min_image_side:
            return []

        def starts(extent: int) -> list[int]:
            n = int(np.ceil(max(extent - side, 0) / (side / 2))) + 1
            return sorted({round(v) for v in np.linspace(0, extent - side, n)})

        return [(x, y, side) for y in starts(height) for x in starts(width)]

    def detect(self, image: np.ndarray) -> Detected | None:
        """Run the detector alone.

        The detector reads the whole image letterboxed to 224 px, where a person under about
        a quarter of the image height is too small for it; when it finds nobody (or only
        doubtful detections, see `KeypointConfig.doubtful_score`) and `config.tile_search` is
        on, it reads overlapping square tiles of half the longer side (9 for a square image)
        and merges what they find (the same person in two tiles counts once).

        Args:
            image: (H, W, 3) uint8 RGB.

        Returns:
            The chosen person's landmark region (`choose_person`), its score and how many
            people were found, or None.
        """
        _check_image(image)
        h, w = image.shape[:2]
        if not self._usable(h, w):
            return None
        c = self.config

        def doubtful(found: tuple[np.ndarray, float]) -> bool:
            # a weak detection with a region much larger than the image
            size = roi_from_alignment(found[0][0], found[0][1]).size
            return found[1] < c.doubtful_score and size > c.doubtful_roi_scale * max(h, w)

        people = [f for f in self._detect_once(image) if not doubtful(f)]
        if not people and c.tile_search:
            for x0, y0, side in self._tiles(h, w):
                tile = self._detect_once(image[y0:y0 + side, x0:x0 + side])
                people += [(k + np.array([x0, y0]), score) for k, score in tile]
            people = distinct_people(people)
        if not people:
            return None
        rois = [roi_from_alignment(k[0], k[1]) for k, _ in people]
        best = choose_person(rois, w, h)
        return Detected(rois[best], people[best][1], len(people))

    def landmarks(self, image: np.ndarray, roi: Roi) -> Landmarks:
        """Run the landmark model on one region.

        Args:
            image: (H, W, 3) uint8 RGB.
            roi: the region.
        """
        return decode_landmarks(self.landmark_model(crop_roi(image, roi, LANDMARK_SIZE)), roi,
                                LANDMARK_SIZE)

    def _box_from_keypoints(self, lm: Landmarks, width: int, height: int
                            ) -> tuple[Box | None, Box]:
        """The person box: the keypoints' box grown by `box_margin`, its top raised to the
        crown estimated from the face; clipped to the image (None where that leaves under
        2 pixels), and not clipped.

        All 33 points count, also those predicted outside the image (a person cut by the
        frame reaches its edge). The crown is 2 x the eyes-to-mouth distance above the eyes
        (the eyes sit about halfway down the head).
        """
        points = lm.keypoints.astype(np.float64)
        lo, hi = points.min(axis=0), points.max(axis=0)
        extent = max(float(hi[1] - lo[1]), float(hi[0] - lo[0]), 1.0)
        ml, mt, mr, mb = self.config.box_margin
        eyes = points[[_LEFT_EYE, _RIGHT_EYE]].mean(axis=0)
        mouth = points[[_MOUTH_LEFT, _MOUTH_RIGHT]].mean(axis=0)
        crown = eyes[1] - 2.0 * float(np.linalg.norm(eyes - mouth))
        whole = (float(lo[0] - ml * extent), float(min(lo[1] - mt * extent, crown)),
                 float(hi[0] + mr * extent), float(hi[1] + mb * extent))
        x1, y1 = max(0.0, whole[0]), max(0.0, whole[1])
        x2, y2 = min(float(width), whole[2]), min(float(height), whole[3])
        if x2 - x1 < 2.0 or y2 - y1 < 2.0:
            return None, whole
        return (x1, y1, x2, y2), whole

    def __call__(self, image: np.ndarray, box: Box | None = None) -> PoseResult | None:
        """One person's keypoints.

        Args:
            image: (H, W, 3) uint8 RGB.
            box: optional x1, y1, x2, y2 of the person, pixels; when given the detector is
                skipped and the landmark model reads the box's upright square (then
                `config.refine_passes` more passes, as without a box).

        Returns:
            The person, or None when there is none (also for images too small or too
            elongated to read, and for boxes with no area inside the image).

        Raises:
            KeypointInputError: the image is not (H, W, 3) uint8, or the box is not four
                finite numbers.
        """
        _check_image(image)
        h, w = image.shape[:2]
        if not self._usable(h, w):
            return None
        detector_score: float | None = None
        people: int | None = None
        if box is None:
            found = self.detect(image)
            if found is None:
                return None
            roi, detector_score, people = found
        else:
            roi_or_none = self._roi_from_user_box(box, w, h)
            if roi_or_none is None:
                return None
            roi = roi_or_none
        lm = self.landmarks(image, roi)
        if not (lm.score >= self.config.min_pose_score and np.isfinite(lm.keypoints).all()):
            return None
        for _ in range(self.config.refine_passes):
            better = self._refine(image, lm)
            if better is None:
                break
            roi, lm = better
        person, whole = self._box_from_keypoints(lm, w, h)
        if person is None:
            return None
        return PoseResult(box=person, extent=whole, people=people, score=lm.score,
                          detector_score=detector_score,
                          keypoints=lm.keypoints, visibility=lm.visibility,
                          presence=lm.presence, world_landmarks=lm.world, roi=roi)

    def _refine(self, image: np.ndarray, lm: Landmarks) -> tuple[Roi, Landmarks] | None:
        """One more landmark pass on the region from `lm`'s auxiliary landmarks (hip centre and
        scale point, aligned as the detector's keypoints 0 and 1), or None when that region
        is degenerate or the new pass loses the person."""
        if not np.isfinite(lm.auxiliary).all():
            return None
        roi = roi_from_alignment(lm.auxiliary[0].astype(np.float64),
                                 lm.auxiliary[1].astype(np.float64))
        if not roi.size >= 2.0:
            return None
        new = self.landmarks(image, roi)
        if not (new.score >= self.config.min_pose_score and np.isfinite(new.keypoints).all()):
            return None
        return roi, new

    def _roi_from_user_box(self, box: Box, width: int, height: int) -> Roi | None:
        try:
            x1, y1, x2, y2 = (float(v) for v in box)
        except (TypeError, ValueError) as exc:
            raise KeypointInputError(f"a box is four numbers x1, y1, x2, y2, got {box!r}") from exc
        if not all(np.isfinite([x1, y1, x2, y2])):
            raise KeypointInputError(f"the box {box!r} has a non-finite coordinate")
        x1, x2 = max(0.0, min(x1, x2)), min(float(width), max(x1, x2))
        y1, y2 = max(0.0, min(y1, y2)), min(float(height), max(y1, y2))
        if x2 - x1 < 2.0 or y2 - y1 < 2.0:
            return None
        return roi_from_box((x1, y1, x2, y2), self.config.box_roi_scale)

    def person_box(self, image: np.ndarray) -> Box | None:
        """The person box alone: a drop-in `model.inference.detection.PersonDetector`.

        Args:
            image: (H, W, 3) uint8 RGB.

        Returns:
            x1, y1, x2, y2 in pixels, or None when nobody is found.
        """
        result = self(image)
        return None if result is None else result.box


def distinct_people(found: Sequence[tuple[np.ndarray, float]], iou: float = 0.3
                    ) -> list[tuple[np.ndarray, float]]:
    """Detections (alignment keypoints (4, 2), score) with those of one person merged (their
    regions' upright squares overlap by more than `iou`): the best-scoring one of each kept,
    best first."""
    kept: list[tuple[np.ndarray, float]] = []
    squares: list[np.ndarray] = []
    for keypoints, score in sorted(found, key=lambda f: -f[1]):
        roi = roi_from_alignment(keypoints[0], keypoints[1])
        half = roi.size / 2.0
        square = np.array([roi.center[0] - half, roi.center[1] - half,
                           roi.center[0] + half, roi.center[1] + half])
        if squares and float(box_iou(square, np.stack(squares)).max()) > iou:
            continue
        kept.append((keypoints, score))
        squares.append(square)
    return kept


def choose_person(rois: Sequence[Roi], width: int, height: int) -> int:
    """Which of several people to read: the largest and most central.

    Each region's side (a fraction of the image's longer side) counts down linearly with the
    distance of its centre (the mid-hip) from the image's centre, to half at a corner.

    Returns:
        The index into `rois`.
    """
    half_diagonal = 0.5 * float(np.hypot(width, height))
    centre = np.array([width / 2.0, height / 2.0])

    def rank(roi: Roi) -> float:
        off = float(np.linalg.norm(np.asarray(roi.center) - centre)) / half_diagonal
        return roi.size / max(width, height) * (1.0 - 0.5 * min(off, 1.0))

    return int(np.argmax([rank(r) for r in rois]))
