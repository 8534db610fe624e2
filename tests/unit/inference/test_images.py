"""Image sniffing and decoding (EXIF orientation, pixel cap, minimum side, truncation) and box
checks of `model.inference`, the one decode path of the service and the CLI."""

import io

import numpy as np
import pytest
from PIL import Image

from model.inference import MIN_BOX_SIDE_PX, MIN_IMAGE_SIDE_PX, InferenceError, decode_image
from model.inference.boxes import check_box
from model.inference.images import sniff_format


def _encode(image: Image.Image, fmt: str, **kw: object) -> bytes:
    buf = io.BytesIO()
    image.save(buf, format=fmt, **kw)
    return buf.getvalue()


def _picture(w: int = 64, h: int = 48) -> Image.Image:
    rng = np.random.default_rng(0)
    return Image.fromarray(rng.integers(0, 255, (h, w, 3), dtype=np.uint8))


@pytest.mark.parametrize("fmt", ["JPEG", "PNG", "WEBP"])
def test_formats_are_sniffed_from_bytes_and_decoded(fmt: str) -> None:
    data = _encode(_picture(), fmt)
    assert sniff_format(data) == fmt
    decoded = decode_image(data, max_pixels=10_000)
    assert decoded.size == (64, 48) and decoded.pixels.dtype == np.uint8
    assert decoded.pixels.shape == (48, 64, 3)


@pytest.mark.parametrize("data", [b"GIF89a" + b"\0" * 40, b"%PDF-1.7 ...", b"hello", b""])
def test_non_images_are_415(data: bytes) -> None:
    with pytest.raises(InferenceError) as e:
        decode_image(data, max_pixels=10_000, view=1)
    assert e.value.code == "unsupported_image_type" and e.value.view == 1


def test_a_gif_with_a_jpeg_name_is_still_not_an_image() -> None:
    data = _encode(_picture(), "GIF")  # the name is never consulted; the bytes say GIF
    with pytest.raises(InferenceError) as e:
        decode_image(data, max_pixels=10_000)
    assert e.value.code == "unsupported_image_type"


@pytest.mark.parametrize("fmt", ["JPEG", "PNG", "WEBP"])
def test_truncated_files_are_400(fmt: str) -> None:
    data = _encode(_picture(64, 64), fmt)
    with pytest.raises(InferenceError) as e:
        decode_image(data[: len(data) // 2], max_pixels=10_000)
    assert e.value.code == "corrupt_image"


def test_pixel_cap_is_checked_from_the_header() -> None:
    data = _encode(Image.new("RGB", (300, 200)), "PNG")
    decode_image(data, max_pixels=60_000)
    with pytest.raises(InferenceError) as e:
        decode_image(data, max_pixels=59_999)
    assert e.value.code == "image_too_large"


def test_exif_orientation_is_applied() -> None:
    image = _picture(64, 48)
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise on display
    data = _encode(image, "JPEG", exif=exif.tobytes())
    decoded = decode_image(data, max_pixels=10_000)
    assert decoded.size == (48, 64)  # W and H swap once the orientation is applied


def test_boxes_must_lie_inside_the_image() -> None:
    check_box((0.0, 0.0, 40.0, 30.0), (40, 30), 0)
    for box in [(-1.0, 0.0, 10.0, 10.0), (0.0, 0.0, 41.0, 10.0), (0.0, 5.0, 10.0, 31.0)]:
        with pytest.raises(InferenceError) as e:
            check_box(box, (40, 30), 2)
        assert e.value.code == "box_outside_image" and (e.value.view, e.value.part) == (2, "box")


def test_boxes_below_the_minimum_side_are_refused() -> None:
    check_box((0.0, 0.0, MIN_BOX_SIDE_PX, MIN_BOX_SIDE_PX), (40, 30), 0)
    for box in [(0.0, 0.0, MIN_BOX_SIDE_PX - 0.5, 20.0), (3.0, 4.0, 30.0, 4.0 + 1)]:
        with pytest.raises(InferenceError) as e:
            check_box(box, (40, 30), 0)
        assert e.value.code == "box_too_small"


@pytest.mark.parametrize("size", [(1, 1), (16, 16), (MIN_IMAGE_SIDE_PX - 1, 400), (3000, 1)])
@pytest.mark.parametrize("fmt", ["PNG", "WEBP", "JPEG"])
def test_images_below_the_minimum_side_are_refused_from_the_header(
        size: tuple[int, int], fmt: str) -> None:
    data = _encode(Image.new("RGB", size), fmt)
    with pytest.raises(InferenceError) as e:
        decode_image(data, max_pixels=10**7, view=3)
    assert e.value.code == "image_too_small" and e.value.view == 3
    decode_image(_encode(Image.new("RGB", (MIN_IMAGE_SIDE_PX, MIN_IMAGE_SIDE_PX)), fmt), 10**7)


@pytest.mark.parametrize("mode", ["L", "LA", "P", "RGBA", "I;16", "I", "F", "1", "CMYK"])
def test_every_mode_decodes_to_8_bit_rgb(mode: str) -> None:
    rng = np.random.default_rng(0)
    rgb8 = rng.integers(0, 255, (40, 50, 3), dtype=np.uint8)
    grey16 = rgb8[..., 0].astype(np.uint16) * 257  # full 16-bit range
    if mode == "I;16":
        data = _encode(Image.fromarray(grey16), "PNG")
    elif mode in ("I", "F"):  # no JPEG/PNG/WebP holds these: the conversion itself
        from model.inference.images import _to_rgb

        image = Image.fromarray(grey16.astype(np.int32 if mode == "I" else np.float32))
        assert image.mode == mode
        rgb = _to_rgb(image)
        data = b""
    else:
        fmt = "JPEG" if mode == "CMYK" else "PNG"
        data = _encode(Image.fromarray(rgb8).convert(mode), fmt)
    if data:
        rgb = decode_image(data, 10**7).pixels
    assert rgb.shape == (40, 50, 3) and rgb.dtype == np.uint8
    assert rgb.std() > 10  # the picture survived (16-bit grey is not clipped to white)


def test_large_jpegs_decode_at_a_reduced_scale_but_report_the_full_size() -> None:
    image = Image.fromarray(np.asarray(_picture(64, 48).resize((640, 480))))
    data = _encode(image, "JPEG")
    decoded = decode_image(data, 10**7, reduction=lambda size: 0.3)
    assert decoded.size == (640, 480) and decoded.reduced
    assert decoded.pixels.shape == (240, 320, 3)  # the smallest DCT scale >= 0.3 is 1/2
    full = decode_image(data, 10**7)
    assert full.pixels.shape == (480, 640, 3) and not full.reduced
    # a reduced decode looks like the full image downscaled
    small = np.asarray(Image.fromarray(full.pixels).resize((320, 240), Image.BOX), np.float32)
    assert np.abs(decoded.pixels.astype(np.float32) - small).mean() < 4.0
    png = decode_image(_encode(image, "PNG"), 10**7, reduction=lambda size: 0.3)
    assert png.pixels.shape == (480, 640, 3)  # only JPEG has DCT scaling


def test_reduced_decode_of_a_rotated_jpeg_reports_the_rotated_full_size() -> None:
    exif = Image.Exif()
    exif[0x0112] = 6
    data = _encode(Image.fromarray(np.asarray(_picture(64, 48).resize((640, 480)))), "JPEG",
                   exif=exif.tobytes())
    seen = []
    decoded = decode_image(data, 10**7,
                           reduction=lambda size: seen.append(size) or 0.25)  # type: ignore[func-returns-value]
    assert seen == [(480, 640)]  # the reduction is asked with the oriented full size
    assert decoded.size == (480, 640) and decoded.pixels.shape == (160, 120, 3)
