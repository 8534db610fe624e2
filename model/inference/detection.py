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

Box = tuple[float, float, float, float]


class PersonDetector(Protocol):
    """Anything that maps an (H, W, 3) uint8 RGB image to one person box or None."""

    def __call__(self, image: np.ndarray) -> Box | None: ...


class HogPersonDetector:
    """The most confident HOG person detection, padded and clipped to the image.

    Args:
        max_side: the image is downscaled so that its longer side is at most this (speed).
        padding: each side of the detection grows by this fraction of its width / height
            (HOG windows are tight at the head and feet).
        min_score: SVM score below which a detection is ignored.
    """

    def __init__(self, max_side: int = 480, padding: float = 0.1, min_score: float = 0.3) -> None:
        self.max_side = max_side
        self.padding = padding
        self.min_score = min_score
        self._local = threading.local()  # one HOGDescriptor per thread

    def _hog(self) -> object:
        hog = getattr(self._local, "hog", None)
        if hog is None:
            import cv2

            hog = cv2.HOGDescriptor()
            hog.setSVMDetector(np.asarray(cv2.HOGDescriptor.getDefaultPeopleDetector(), np.float32))
            self._local.hog = hog
        return hog

    def __call__(self, image: np.ndarray) -> Box | None:
        """Args: image (H, W, 3) uint8 RGB. Returns the box (x1, y1, x2, y2) px, or None."""
        import cv2

        h, w = image.shape[:2]
        scale = min(1.0, self.max_side / max(h, w))
        small = image
        if scale < 1.0:
            small = cv2.resize(image, (round(w * scale), round(h * scale)),
                               interpolation=cv2.INTER_AREA)
        # A person filling the frame is cut by the 64x128 window; a grey border lets HOG see
        # the whole silhouette.
        border = 16
        small = cv2.copyMakeBorder(small, border, border, border, border, cv2.BORDER_REPLICATE)
        if small.shape[0] < 128 or small.shape[1] < 64:
            return None
        gray = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
        rects, weights = self._hog().detectMultiScale(  # type: ignore[attr-defined]
            gray, winStride=(8, 8), padding=(8, 8), scale=1.05
        )
        if len(rects) == 0:
            return None
        scores = np.asarray(weights, dtype=np.float64).reshape(-1)
        best = int(np.argmax(scores))
        if scores[best] < self.min_score:
            return None
        x, y, bw, bh = (float(v) for v in rects[best])
        x1 = (x - border - self.padding * bw) / scale
        y1 = (y - border - self.padding * bh) / scale
        x2 = (x - border + (1.0 + self.padding) * bw) / scale
        y2 = (y - border + (1.0 + self.padding) * bh) / scale
        x1, y1 = max(0.0, x1), max(0.0, y1)
        x2, y2 = min(float(w), x2), min(float(h), y2)
        if x2 - x1 < 2 or y2 - y1 < 2:
            return None
        return (x1, y1, x2, y2)
