"""Image and box validation: sniff the format from bytes, cap pixels before decoding, decode
with the EXIF orientation applied, and check boxes against the decoded image.

The filename and the part's Content-Type are never trusted. Pillow opens only the sniffed
format (no other decoder gets the bytes) and reads the header lazily, so the pixel cap is
checked before any pixel is decoded.
"""

import io
import json
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from PIL import Image, ImageOps

from service.errors import ServiceError

# magic bytes -> Pillow format name
_JPEG = b"\xff\xd8\xff"
_PNG = b"\x89PNG\r\n\x1a\n"


def sniff_format(data: bytes) -> str | None:
    """``"JPEG"``, ``"PNG"``, ``"WEBP"`` or None, from the first bytes only."""
    if data.startswith(_JPEG):
        return "JPEG"
    if data.startswith(_PNG):
        return "PNG"
    if len(data) >= 12 and data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "WEBP"
    return None


@dataclass(frozen=True)
class DecodedImage:
    """A decoded view with the EXIF orientation applied.

    ``pixels`` may be a reduced decode (JPEG DCT scaling, see `decode_image`); ``size`` is
    always the full image's (W, H), the frame of boxes, cameras and keypoints.
    """

    pixels: np.ndarray  # (h, w, 3) uint8 RGB, h <= H and w <= W
    format: str
    size: tuple[int, int]  # (W, H) of the full-resolution image, EXIF orientation applied

    @property
    def reduced(self) -> bool:
        return (int(self.pixels.shape[1]), int(self.pixels.shape[0])) != self.size


_SWAPS_AXES = (5, 6, 7, 8)  # EXIF orientations that turn the image by 90 degrees


def decode_image(
    data: bytes,
    field: str,
    max_pixels: int,
    reduction: Callable[[tuple[int, int]], float] | None = None,
) -> DecodedImage:
    """Validate and decode one uploaded image.

    Args:
        data: the file's bytes.
        field: the form field, for error messages (``images[i]``).
        max_pixels: cap on width x height, checked from the header before decoding.
        reduction: given the full (W, H), the smallest scale the caller can use (0 < f <= 1);
            a JPEG is then decoded at the smallest DCT scale (1/2, 1/4, 1/8) at or above it,
            which is several times faster and smaller for large photos. PNG and WebP always
            decode in full.

    Raises:
        ServiceError: 415 for anything that is not JPEG, PNG or WebP by its bytes; 413 above
            `max_pixels`; 400 for truncated or corrupt files.
    """
    fmt = sniff_format(data)
    if fmt is None:
        raise ServiceError(415, "unsupported_image_type",
                           "not a JPEG, PNG or WebP image (judged from its bytes)", field)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data), formats=[fmt]) as im:
                w, h = im.size
                if w * h > max_pixels:
                    raise ServiceError(
                        413, "image_too_large",
                        f"image is {w}x{h} = {w * h} pixels; the limit is {max_pixels}", field)
                swap = im.getexif().get(0x0112, 1) in _SWAPS_AXES
                full = (h, w) if swap else (w, h)
                if fmt == "JPEG" and reduction is not None:
                    f = min(1.0, max(float(reduction(full)), 1e-3))
                    if f < 1.0:
                        im.draft("RGB", (math.ceil(w * f), math.ceil(h * f)))
                im.load()  # decode now: truncated data raises here
                oriented = ImageOps.exif_transpose(im)
                rgb = oriented.convert("RGB")
    except ServiceError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
        raise ServiceError(413, "image_too_large", str(e), field) from e
    except (OSError, SyntaxError, ValueError) as e:  # Pillow's "truncated", "broken data", ...
        raise ServiceError(400, "corrupt_image",
                           f"the {fmt} image could not be decoded: {e}", field) from e
    pixels = np.asarray(rgb, dtype=np.uint8)
    if pixels.ndim != 3 or pixels.shape[2] != 3 or min(pixels.shape[:2]) < 1:
        raise ServiceError(400, "corrupt_image", "the image has no pixels", field)
    return DecodedImage(np.ascontiguousarray(pixels), fmt, full)


Box = tuple[float, float, float, float]


def parse_boxes(text: str | None, num_images: int, max_bytes: int) -> list[Any] | None:
    """The ``boxes`` form field: a JSON array with one entry per image (a box or null).

    Shapes and order only; each box is checked against its image by `check_box`.
    """
    if text is None or text.strip() == "":
        return None
    if len(text.encode()) > max_bytes:
        raise ServiceError(413, "boxes_too_large",
                           f"the boxes field is over {max_bytes} bytes", "boxes")
    try:
        # NaN / Infinity are not JSON; refuse them at parse time too
        boxes = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as e:
        raise ServiceError(400, "invalid_json", f"boxes is not valid JSON: {e}", "boxes") from e
    except ValueError as e:
        raise ServiceError(422, "box_not_finite", str(e), "boxes") from e
    if not isinstance(boxes, list):
        raise ServiceError(422, "boxes_not_a_list",
                           "boxes must be a JSON array with one entry per image", "boxes")
    if len(boxes) != num_images:
        raise ServiceError(422, "boxes_wrong_count",
                           f"got {len(boxes)} boxes for {num_images} images", "boxes")
    out: list[Box | None] = []
    for i, box in enumerate(boxes):
        field = f"boxes[{i}]"
        if box is None:
            out.append(None)
            continue
        if (not isinstance(box, list) or len(box) != 4
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in box)):
            raise ServiceError(422, "box_wrong_shape",
                               "a box is [x1, y1, x2, y2] (4 numbers) or null", field)
        values = tuple(float(v) for v in box)
        if not all(math.isfinite(v) for v in values):
            raise ServiceError(422, "box_not_finite", "box values must be finite", field)
        x1, y1, x2, y2 = values
        if not (x2 > x1 and y2 > y1):
            raise ServiceError(422, "box_wrong_order",
                               "a box is [x1, y1, x2, y2] with x2 > x1 and y2 > y1", field)
        out.append((x1, y1, x2, y2))
    return out


def _reject_constant(name: str) -> float:
    raise ValueError(f"boxes contain {name}, which is not a finite number")


def check_box(box: Box, size: tuple[int, int], field: str) -> None:
    """A box must lie inside its image (pixels of the image as decoded, EXIF applied)."""
    w, h = size
    x1, y1, x2, y2 = box
    if x1 < 0 or y1 < 0 or x2 > w or y2 > h:
        raise ServiceError(
            422, "box_outside_image",
            f"box {list(box)} leaves the {w}x{h} image (EXIF orientation applied)", field)
