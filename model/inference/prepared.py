"""A request after preparation: each view's crop and what maps results back to its image."""

from dataclasses import dataclass

import torch

from model.data.crop import CropTransform
from model.inference.boxes import Box
from model.inference.outputs import BoxSource, ViewKeypoints


@dataclass(frozen=True)
class PreparedView:
    """One view after cropping: what the network reads plus what maps results back."""

    crop: torch.Tensor  # (3, S, S) float32, ImageNet-normalised
    transform: CropTransform  # square crop box in the full image
    box: Box  # person box used, full-image pixels (x1, y1, x2, y2)
    box_source: BoxSource
    image_size: tuple[int, int]  # full image (W, H), pixels, EXIF orientation applied
    keypoints: ViewKeypoints | None = None  # the keypoint model's, full-image pixels
    truncated: bool = False  # the body runs past the image's edge (a close-up)
    people_detected: int | None = None  # people the detector found; None: it did not run


@dataclass(frozen=True)
class PreparedRequest:
    """The views of one person, ready for `Predictor.run`."""

    views: tuple[PreparedView, ...]
    refine: bool = False  # fit the estimate to the views' keypoints after the forward pass

    @property
    def num_views(self) -> int:
        return len(self.views)
