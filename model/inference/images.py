"""Image bytes -> pixels, the one decode path of the service and `uhmr reconstruct`.

The format is sniffed from the bytes (never a filename or a Content-Type) and Pillow opens only
that format. The header is read first, so the pixel cap and the minimum side are checked before
any pixel is decoded. The EXIF orientation is applied; every mode Pillow reads (grey, palette,
RGBA, 16-bit, CMYK, ...) becomes 8-bit RGB; an animated file gives its first frame. A large JPEG
can be decoded at a reduced DCT scale (1/2, 1/4, 1/8) when the caller does not need every pixel
(`Predictor.decode_scale`).
"""

from __future__ import annotations

import io
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from model.inference.errors import InferenceError

MIN_IMAGE_SIDE_PX = 32  # shorter side of an image, after EXIF orientation
MIN_BOX_SIDE_PX = 16  # shorter side of a person box, full-image pixels

_JPEG = b"\xff\xd8\xff"
_PNG = b"\x89PNG\r\n\x1a\n"
_SWAPS_AXES = (5, 6, 7, 8)  # EXIF orientations that turn the image by 90 degrees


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

    ``pixels`` may be a reduced decode (JPEG DCT scaling); ``size`` is always the full
    image's (W, H), the frame of boxes, cameras and keypoints.
    """

    pixels: np.ndarray  # (h, w, 3) uint8 RGB, h <= H and w <= W
    format: str
    size: tuple[int, int]  # (W, H) of the full-resolution image, EXIF orientation applied

    @property
    def reduced(self) -> bool:
        return (int(self.pixels.shape[1]), int(self.pixels.shape[0])) != self.size


def _orientation(im: object) -> int:
    """The EXIF orientation tag (1 when absent or not a valid 1..8)."""
    value = im.getexif().get(0x0112, 1)  # type: ignore[attr-defined]
    return value if isinstance(value, int) and 1 <= value <= 8 else 1


def _to_rgb(im: object) -> np.ndarray:
    """Any Pillow mode -> (H, W, 3) uint8 RGB; 16- and 32-bit grey keep their top 8 bits."""
    mode = im.mode  # type: ignore[attr-defined]
    if mode.startswith("I;16") or mode in ("I", "F"):
        grey = np.asarray(im, dtype=np.float64)
        scale = 256.0 if mode.startswith("I;16") else max(1.0, float(np.nanmax(grey)) / 255.0)
        grey8 = np.clip(np.nan_to_num(grey / scale), 0, 255).astype(np.uint8)
        return np.repeat(grey8[..., None], 3, axis=2)
    if mode in ("RGBA", "LA", "PA") or (mode == "P" and "transparency" in im.info):  # type: ignore[attr-defined]
        im = im.convert("RGBA")  # type: ignore[attr-defined]
    return np.asarray(im.convert("RGB"), dtype=np.uint8)  # type: ignore[attr-defined]


def decode_image(
    data: bytes,
    max_pixels: int,
    reduction: Callable[[tuple[int, int]], float] | None = None,
    view: int | None = None,
) -> DecodedImage:
    """Validate and decode one image file.

    Args:
        data: the file's bytes.
        max_pixels: cap on width x height, checked from the header before decoding.
        reduction: given the full (W, H), the smallest scale the caller can use (0 < f <= 1);
            a JPEG is then decoded at the smallest DCT scale (1/2, 1/4, 1/8) at or above it.
            PNG and WebP always decode in full.
        view: the view's index, carried by the error.

    Raises:
        InferenceError: ``unsupported_image_type`` (not JPEG, PNG or WebP by its bytes),
            ``image_too_large`` (over `max_pixels`), ``image_too_small`` (a side under
            `MIN_IMAGE_SIDE_PX`), ``corrupt_image`` (truncated or broken data).
    """
    from PIL import Image, ImageOps

    fmt = sniff_format(data)
    if fmt is None:
        raise InferenceError("not a JPEG, PNG or WebP image (judged from its bytes)",
                             "unsupported_image_type", view)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data), formats=[fmt]) as im:
                w, h = im.size
                if w * h > max_pixels:
                    raise InferenceError(
                        f"image is {w}x{h} = {w * h} pixels; the limit is {max_pixels}",
                        "image_too_large", view)
                orientation = _orientation(im)
                full = (h, w) if orientation in _SWAPS_AXES else (w, h)
                if min(full) < MIN_IMAGE_SIDE_PX:
                    raise InferenceError(
                        f"image is {full[0]}x{full[1]} pixels; both sides must be at least "
                        f"{MIN_IMAGE_SIDE_PX}", "image_too_small", view)
                if fmt == "JPEG" and reduction is not None:
                    f = min(1.0, max(float(reduction(full)), 1e-3))
                    if f < 1.0:
                        im.draft("RGB", (math.ceil(w * f), math.ceil(h * f)))
                im.load()  # decode now: truncated data raises here
                pixels = _to_rgb(ImageOps.exif_transpose(im) if orientation != 1 else im)
    except InferenceError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
        raise InferenceError(str(e), "image_too_large", view) from e
    except MemoryError:
        raise
    except Exception as e:  # Pillow's parsers raise OSError, SyntaxError, struct.error, ...
        raise InferenceError(f"the {fmt} image could not be decoded: {e}", "corrupt_image",
                             view) from e
    if pixels.ndim != 3 or pixels.shape[2] != 3 or min(pixels.shape[:2]) < 1:
        raise InferenceError("the image has no pixels", "corrupt_image", view)
    return DecodedImage(np.ascontiguousarray(pixels), fmt, full)
