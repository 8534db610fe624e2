"""Box -> square crop at the network's input size, with the affine transform kept.

The crop is a similarity of the full image without rotation: a square box with centre ``c``
and side ``b`` (full-image pixels) is scaled onto ``S x S`` crop pixels,

    u_crop = (x_full - c) * S / b + S / 2,

the SimpleBaselines / official U-HMR convention (`get_affine_transform` with rotation 0: the
box centre goes to ``(S/2, S/2)``, the box side onto the crop side). Pixel coordinates follow
OpenCV: integer values at pixel centres, so images (``cv2.warpAffine``) and points use the
same matrix. Normalised crop coordinates are ``u_crop / S - 0.5 = (x_full - c) / b`` and do
not depend on ``S``; the crop camera of `model.geometry.camera` seen in the full image has
focal ``f b / 256`` and principal point ``c`` (`crop_intrinsics_in_full_image` takes
`CropTransform.center` and `CropTransform.size`).

Used by the datasets, the synthetic renderer, evaluation and the service alike.
"""

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import torch

IMAGENET_MEAN = (0.485, 0.456, 0.406)  # RGB, for images in [0, 1]
IMAGENET_STD = (0.229, 0.224, 0.225)
SIMPLEBASELINES_PIXEL_STD = 200.0  # the record format's ``scale`` is box size / 200
PAD_VALUE = 124  # grey beyond the image in the service's crops and the close-ups' (about the
# ImageNet mean, ~0 after normalisation; on close-ups 8% lower 4-view MPJPE than black:
# bench/results/truncation.md)

Points = TypeVar("Points", np.ndarray, torch.Tensor)


class CropError(ValueError):
    """A box or image that cannot be cropped (empty box, wrong shape or dtype)."""


@dataclass(frozen=True)
class CropTransform:
    """A square box of the full image mapped onto an ``output_size`` square crop.

    Attributes:
        center: (x, y) box centre, full-image pixels.
        size: box side, full-image pixels (> 0).
        output_size: crop side S, crop pixels.
    """

    center: tuple[float, float]
    size: float
    output_size: int

    def __post_init__(self) -> None:
        if not np.isfinite(self.size) or self.size <= 0:
            raise CropError(f"crop box side must be a positive number of pixels, got {self.size}")
        if not all(np.isfinite(v) for v in self.center):
            raise CropError(f"crop box centre must be finite, got {self.center}")
        if self.output_size <= 0:
            raise CropError(f"crop output size must be positive, got {self.output_size}")

    @property
    def zoom(self) -> float:
        """Crop pixels per full-image pixel, ``S / b``."""
        return self.output_size / self.size

    @property
    def box_xyxy(self) -> tuple[float, float, float, float]:
        """The square box as (x1, y1, x2, y2), full-image pixels."""
        cx, cy = self.center
        half = self.size / 2.0
        return (cx - half, cy - half, cx + half, cy + half)

    @property
    def matrix(self) -> np.ndarray:
        """(2, 3) float64 affine full-image pixels -> crop pixels."""
        k = self.zoom
        half = self.output_size / 2.0
        cx, cy = self.center
        return np.array([[k, 0.0, half - k * cx], [0.0, k, half - k * cy]], dtype=np.float64)

    @property
    def inverse_matrix(self) -> np.ndarray:
        """(2, 3) float64 affine crop pixels -> full-image pixels."""
        k = self.size / self.output_size
        cx, cy = self.center
        half = self.size / 2.0
        return np.array([[k, 0.0, cx - half], [0.0, k, cy - half]], dtype=np.float64)

    def with_output_size(self, output_size: int) -> "CropTransform":
        """The same box read at another crop resolution."""
        return CropTransform(self.center, self.size, output_size)


def square_box(
    box_xyxy: Sequence[float], output_size: int, expand: float = 1.2
) -> CropTransform:
    """The square crop enclosing a person box, padded: what the service uses.

    Args:
        box_xyxy: (x1, y1, x2, y2) person box, full-image pixels.
        output_size: crop side S, pixels.
        expand: side = ``expand * max(w, h)``; 1.0 gives the tightest enclosing square.

    Returns:
        The crop, centred on the box centre.
    """
    if len(box_xyxy) != 4:
        raise CropError(f"a box is (x1, y1, x2, y2), got {len(box_xyxy)} numbers")
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    w, h = x2 - x1, y2 - y1
    if not (w > 0 and h > 0):
        raise CropError(
            f"box (x1, y1, x2, y2) = {tuple(box_xyxy)} has no area; need x2 > x1 and y2 > y1"
        )
    if not expand > 0:
        raise CropError(f"box expansion must be positive, got {expand}")
    return CropTransform(((x1 + x2) / 2.0, (y1 + y2) / 2.0), expand * max(w, h), output_size)


def center_scale_box(
    center: Sequence[float], scale: Sequence[float] | float, output_size: int
) -> CropTransform:
    """The record format's box: ``center`` (2,) px and ``scale`` = box size / 200.

    As SimpleBaselines' `get_affine_transform`, only the width ``scale[0] * 200`` sets the
    square crop's side.
    """
    sx = float(np.asarray(scale, dtype=np.float64).reshape(-1)[0])
    c = np.asarray(center, dtype=np.float64).reshape(-1)
    if c.shape != (2,):
        raise CropError(f"a box centre is (x, y), got shape {tuple(c.shape)}")
    return CropTransform((float(c[0]), float(c[1])), sx * SIMPLEBASELINES_PIXEL_STD, output_size)


def crop_image(
    image: np.ndarray, transform: CropTransform, border_value: int = 0
) -> np.ndarray:
    """Warp the box of a full image into the crop; parts outside the image get `border_value`.

    Enlarging (zoom >= 1) is bilinear. Shrinking is anti-aliased: the box's region is first
    area-averaged (``cv2.INTER_AREA``) to the crop's scale, then the small remaining similarity
    (a scale within one pixel of 1 and the sub-pixel shift) is bilinear. Plain bilinear
    shrinking would sample the image, not average it, and alias fine texture.

    Args:
        image: (H, W, 3) uint8 RGB full image.
        transform: the crop.
        border_value: constant for crop pixels outside the image, 0..255.

    Returns:
        (S, S, 3) uint8 RGB crop.
    """
    import cv2  # not at module level: importing `model` must not import cv2

    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or image.size == 0:
        raise CropError(
            f"crop_image needs an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}"
        )
    s = transform.output_size
    matrix = transform.matrix
    if transform.zoom < 1.0:
        image, matrix = _area_reduce(image, transform)
    crop: np.ndarray = cv2.warpAffine(
        image, matrix, (s, s), flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT, borderValue=(border_value,) * 3,
    )
    return crop


def inside_image(transform: CropTransform, image_size: tuple[int, int]) -> np.ndarray:
    """(S, S) bool: the crop pixels whose centre falls inside the (W, H) full image."""
    m = transform.inverse_matrix
    centres = np.arange(transform.output_size, dtype=np.float64)
    width, height = image_size
    x = m[0, 0] * centres + m[0, 2]
    y = m[1, 1] * centres + m[1, 2]
    inside: np.ndarray = (((y >= -0.5) & (y <= height - 0.5))[:, None]
                          & ((x >= -0.5) & (x <= width - 0.5))[None, :])
    return inside


def points_in_image(points: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(N,) bool: full-image points (N, 2), pixels, inside the (W, H) image."""
    width, height = image_size
    inside: np.ndarray = ((points >= -0.5)
                          & (points <= np.array([width, height]) - 0.5)).all(axis=-1)
    return inside


def _area_reduce(image: np.ndarray, transform: CropTransform) -> tuple[np.ndarray, np.ndarray]:
    """The crop box's region (plus a margin) area-averaged to about the crop's scale.

    Returns the reduced region and the (2, 3) affine from its pixels to crop pixels. A region
    pixel i averages full-image pixels [x0 + i / f, x0 + (i + 1) / f) for the actual factor f,
    so its centre is at full-image x = x0 + (i + 0.5) / f - 0.5.
    """
    import cv2

    h, w = image.shape[:2]
    k = transform.zoom
    margin = 2.0 / k  # two crop pixels of context for the bilinear step
    x1, y1, x2, y2 = transform.box_xyxy
    ix1, iy1 = max(0, int(np.floor(x1 - margin))), max(0, int(np.floor(y1 - margin)))
    ix2, iy2 = min(w, int(np.ceil(x2 + margin))), min(h, int(np.ceil(y2 + margin)))
    if ix2 <= ix1 or iy2 <= iy1:  # the box misses the image: nothing but border
        return image[:1, :1], np.array([[1.0, 0.0, -1e6], [0.0, 1.0, -1e6]])
    region = image[iy1:iy2, ix1:ix2]
    out_w = max(1, round((ix2 - ix1) * k))
    out_h = max(1, round((iy2 - iy1) * k))
    small = cv2.resize(region, (out_w, out_h), interpolation=cv2.INTER_AREA)
    fx, fy = out_w / (ix2 - ix1), out_h / (iy2 - iy1)
    m = transform.matrix  # full -> crop: u = k x + m[0, 2]
    # full x of small pixel i: ix1 + (i + 0.5) / fx - 0.5
    matrix = np.array([
        [k / fx, 0.0, k * (ix1 + 0.5 / fx - 0.5) + m[0, 2]],
        [0.0, k / fy, k * (iy1 + 0.5 / fy - 0.5) + m[1, 2]],
    ])
    return small, matrix


def _affine(points: Points, zoom: float, offset: tuple[float, float]) -> Points:
    if points.shape[-1] != 2:
        raise CropError(f"points must be (..., 2) pixels, got shape {tuple(points.shape)}")
    if isinstance(points, torch.Tensor):
        return points * zoom + torch.tensor(offset, dtype=points.dtype, device=points.device)
    dtype = np.result_type(points.dtype, np.float32)
    out: np.ndarray = points * zoom + np.asarray(offset, dtype=dtype)
    return out


def points_to_crop(points: Points, transform: CropTransform) -> Points:
    """Full-image pixels (..., 2) -> crop pixels (..., 2); numpy or torch, dtype kept."""
    m = transform.matrix
    return _affine(points, transform.zoom, (float(m[0, 2]), float(m[1, 2])))


def points_to_full(points: Points, transform: CropTransform) -> Points:
    """Crop pixels (..., 2) -> full-image pixels (..., 2); numpy or torch, dtype kept."""
    m = transform.inverse_matrix
    return _affine(points, float(m[0, 0]), (float(m[0, 2]), float(m[1, 2])))


def to_normalised(points: Points, output_size: int) -> Points:
    """Crop pixels (..., 2) -> normalised crop coordinates ``px / S - 0.5`` (official 2D GT)."""
    if isinstance(points, torch.Tensor):
        return points / output_size - 0.5
    out: np.ndarray = points / output_size - 0.5
    return out


def from_normalised(points: Points, output_size: int) -> Points:
    """Normalised crop coordinates (..., 2) -> crop pixels, inverse of `to_normalised`."""
    if isinstance(points, torch.Tensor):
        return (points + 0.5) * output_size
    out: np.ndarray = (points + 0.5) * output_size
    return out


def full_to_normalised(points: Points, transform: CropTransform) -> Points:
    """Full-image pixels (..., 2) -> normalised crop coordinates ``(x - c) / b``."""
    return _affine(points, 1.0 / transform.size,
                   (-transform.center[0] / transform.size, -transform.center[1] / transform.size))


def normalised_to_full(points: Points, transform: CropTransform) -> Points:
    """Normalised crop coordinates (..., 2) -> full-image pixels ``c + b n``."""
    return _affine(points, transform.size, transform.center)


def normalise_image(crop: np.ndarray) -> torch.Tensor:
    """uint8 RGB (..., H, W, 3) -> float32 (..., 3, H, W), ImageNet mean/std normalised."""
    if crop.shape[-1] != 3 or crop.dtype != np.uint8:
        raise CropError(
            f"normalise_image needs (..., H, W, 3) uint8, got {crop.shape} {crop.dtype}"
        )
    x = torch.from_numpy(np.ascontiguousarray(crop)).to(torch.float32).div_(255.0)
    x = (x - torch.tensor(IMAGENET_MEAN)) / torch.tensor(IMAGENET_STD)
    return x.movedim(-1, -3).contiguous()  # (..., 3, H, W)


def denormalise_image(images: torch.Tensor) -> np.ndarray:
    """Inverse of `normalise_image` for pictures: (..., 3, H, W) -> uint8 RGB (..., H, W, 3)."""
    if images.dim() < 3 or images.shape[-3] != 3:
        raise CropError(f"denormalise_image needs (..., 3, H, W), got {tuple(images.shape)}")
    x = images.detach().to("cpu", torch.float32).movedim(-3, -1)  # (..., H, W, 3)
    x = x * torch.tensor(IMAGENET_STD) + torch.tensor(IMAGENET_MEAN)
    return (x * 255.0).round().clamp(0, 255).to(torch.uint8).numpy()


def apply_affine(points: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
    """Batched ``A p + t``: points (..., J, 2) and matrices (..., 2, 3) -> (..., J, 2).

    For `MultiViewBatch.crop_matrix` (full -> crop pixels) and its `invert_affine`.
    """
    return points @ matrix[..., :, :2].transpose(-1, -2) + matrix[..., None, :, 2]


def invert_affine(matrix: torch.Tensor) -> torch.Tensor:
    """Inverse of 2D affine maps (..., 2, 3) -> (..., 2, 3)."""
    a_inv = torch.linalg.inv(matrix[..., :, :2])
    t = -(a_inv @ matrix[..., :, 2:])
    return torch.cat([a_inv, t], dim=-1)
