"""A built-in person detector for views sent without a box: OpenCV's HOG people detector.

Dalal-Triggs HOG + linear SVM (`cv2.HOGDescriptor_getDefaultPeopleDetector`): no weights to
download and a few tens of milliseconds on a CPU at the working resolution below. It finds
upright, mostly unoccluded people; when it finds nobody the caller falls back to the full image.
cv2 is imported inside the detector so that importing `model` stays cheap.
"""

from __future__ import annotations

import threading
from typing import Protocol

import numpy as np

from model.inference.boxes import Box
from model.inference.choices import DETECTORS, DetectorName


class PersonDetector(Protocol):
    """Anything that maps an (H, W, 3) uint8 RGB image to one person box or None."""

    def __call__(self, image: np.ndarray) -> Box | None: ...


class Pose(Protocol):
    """One person's keypoints as `model.keypoints.PoseResult` gives them (image pixels)."""

    @property
    def box(self) -> Box: ...
    @property
    def extent(self) -> Box: ...  # the box not clipped to the image (the whole body)
    @property
    def people(self) -> int | None: ...  # people the detector found; None: a box was given
    @property
    def score(self) -> float: ...
    @property
    def detector_score(self) -> float | None: ...
    @property
    def keypoints(self) -> np.ndarray: ...  # (K, 2)
    @property
    def visibility(self) -> np.ndarray: ...  # (K,)
    @property
    def presence(self) -> np.ndarray: ...  # (K,)


class KeypointDetector(Protocol):
    """Person box and keypoints of an image, inside a given box when there is one
    (`model.keypoints.BlazePose`)."""

    def __call__(self, image: np.ndarray, box: Box | None = None) -> Pose | None: ...


KEYPOINT_MAX_SIDE = 1280  # without a box, the keypoint model reads the image at this size


def build_detectors(name: DetectorName) -> tuple[PersonDetector | None, KeypointDetector | None]:
    """(person detector, keypoint model) for a detector name.

    ``blazepose``: MediaPipe's BlazePose (`model.keypoints`, trained on real photographs) finds
    the person and its 33 keypoints; ``hog``: OpenCV's HOG people detector, box only;
    ``none``: views without a box use the whole image.
    """
    if name == "blazepose":
        from model.keypoints import BlazePose

        return None, BlazePose()
    if name == "hog":
        return HogPersonDetector(), None
    if name == "none":
        return None, None
    raise ValueError(f"unknown detector {name!r}; choose one of {', '.join(DETECTORS)}")


class HogPersonDetector:
    """The most confident HOG person detection, as a box around the person.

    The image is downscaled (speed) and padded with a replicated border so that people at
    the image edge fit the 64x128 detection window. A HOG window holds its person with a
    margin (Dalal and Triggs: about 16 px around a 96-px-tall person), which is trimmed off.
    Defaults were tuned on the project's synthetic renders (640x480): 40 of 48 views found,
    mean IoU of the resulting square crop with the true one 0.52, against 0.20 for the full
    image.

    Args:
        max_side: the image is downscaled so that its longer side is at most this, pixels.
        win_stride: detection window step, pixels of the downscaled image.
        scale: pyramid step of `detectMultiScale`.
        border: replicated border added around the downscaled image, pixels.
        margin_x: fraction of the window width trimmed from each side.
        margin_y: fraction of the window height trimmed from top and bottom.
    """

    WINDOW = (64, 128)  # (width, height) of the default people detector's window, pixels

    def __init__(self, max_side: int = 360, win_stride: int = 4, scale: float = 1.05,
                 border: int = 32, margin_x: float = 0.15, margin_y: float = 0.1) -> None:
        self.max_side = max_side
        self.win_stride = win_stride
        self.scale = scale
        self.border = border
        self.margin_x = margin_x
        self.margin_y = margin_y
        self._local = threading.local()  # one HOGDescriptor per thread

    def _hog(self) -> object:
        hog = getattr(self._local, "hog", None)
        if hog is None:
            import cv2

            hog = cv2.HOGDescriptor()
            people = np.asarray(cv2.HOGDescriptor.getDefaultPeopleDetector(), np.float32)
            hog.setSVMDetector(people)
            self._local.hog = hog
        return hog

    def __call__(self, image: np.ndarray) -> Box | None:
        """Args: image (H, W, 3) uint8 RGB. Returns the box (x1, y1, x2, y2) px, or None."""
        import cv2

        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            return None
        h, w = image.shape[:2]
        s = min(1.0, self.max_side / max(h, w, 1))
        sw, sh = round(w * s), round(h * s)
        b = self.border
        # OpenCV's detectMultiScale crashes the process (SIGSEGV) on an image smaller than
        # its window, and resize refuses a zero side: such images hold no findable person.
        if min(sw, sh) < 1 or sw + 2 * b < self.WINDOW[0] or sh + 2 * b < self.WINDOW[1]:
            return None
        small = image
        if s < 1.0:
            small = cv2.resize(image, (sw, sh), interpolation=cv2.INTER_AREA)
        small = cv2.copyMakeBorder(small, b, b, b, b, cv2.BORDER_REPLICATE)
        gray = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
        rects, weights = self._hog().detectMultiScale(  # type: ignore[attr-defined]
            gray, winStride=(self.win_stride, self.win_stride), padding=(8, 8),
            scale=self.scale,
        )
        if len(rects) == 0:
            return None
        best = int(np.argmax(np.asarray(weights, dtype=np.float64).reshape(-1)))
        x, y, bw, bh = (float(v) for v in rects[best])
        x1 = max(0.0, (x - b + self.margin_x * bw) / s)
        y1 = max(0.0, (y - b + self.margin_y * bh) / s)
        x2 = min(float(w), (x - b + (1.0 - self.margin_x) * bw) / s)
        y2 = min(float(h), (y - b + (1.0 - self.margin_y) * bh) / s)
        if x2 - x1 < 2 or y2 - y1 < 2:
            return None
        return (x1, y1, x2, y2)
