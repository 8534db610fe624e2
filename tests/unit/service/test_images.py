"""Image sniffing, decoding (EXIF orientation, pixel cap, truncation) and box checks."""

import io

import numpy as np
import pytest
from PIL import Image

from service.errors import ServiceError
from service.images import check_box, decode_image, parse_boxes, sniff_format


def _encode(image: Image.Image, fmt: str, **kw: object) -> bytes:
    buf = io.BytesIO()
    image.save(buf, format=fmt, **kw)
    return buf.getvalue()


def _picture(w: int = 40, h: int = 30) -> Image.Image:
    rng = np.random.default_rng(0)
    return Image.fromarray(rng.integers(0, 255, (h, w, 3), dtype=np.uint8))


@pytest.mark.parametrize("fmt", ["JPEG", "PNG", "WEBP"])
def test_formats_are_sniffed_from_bytes_and_decoded(fmt: str) -> None:
    data = _encode(_picture(), fmt)
    assert sniff_format(data) == fmt
    decoded = decode_image(data, "images[0]", max_pixels=10_000)
    assert decoded.size == (40, 30) and decoded.pixels.dtype == np.uint8
    assert decoded.pixels.shape == (30, 40, 3)


@pytest.mark.parametrize("data", [b"GIF89a" + b"\0" * 40, b"%PDF-1.7 ...", b"hello", b""])
def test_non_images_are_415(data: bytes) -> None:
    with pytest.raises(ServiceError) as e:
        decode_image(data, "images[1]", max_pixels=10_000)
    assert e.value.status == 415 and e.value.field == "images[1]"


def test_a_gif_with_a_jpeg_name_is_still_not_an_image() -> None:
    data = _encode(_picture(), "GIF")  # the name is never consulted; the bytes say GIF
    with pytest.raises(ServiceError) as e:
        decode_image(data, "images[0]", max_pixels=10_000)
    assert e.value.code == "unsupported_image_type"


@pytest.mark.parametrize("fmt", ["JPEG", "PNG", "WEBP"])
def test_truncated_files_are_400(fmt: str) -> None:
    data = _encode(_picture(64, 64), fmt)
    with pytest.raises(ServiceError) as e:
        decode_image(data[: len(data) // 2], "images[0]", max_pixels=10_000)
    assert e.value.status == 400 and e.value.code == "corrupt_image"


def test_pixel_cap_is_checked_from_the_header() -> None:
    data = _encode(Image.new("RGB", (300, 200)), "PNG")
    decode_image(data, "images[0]", max_pixels=60_000)
    with pytest.raises(ServiceError) as e:
        decode_image(data, "images[0]", max_pixels=59_999)
    assert e.value.status == 413 and e.value.code == "image_too_large"


def test_exif_orientation_is_applied() -> None:
    image = _picture(40, 30)
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise on display
    data = _encode(image, "JPEG", exif=exif.tobytes())
    decoded = decode_image(data, "images[0]", max_pixels=10_000)
    assert decoded.size == (30, 40)  # W and H swap once the orientation is applied


def test_boxes_parse_and_validate() -> None:
    assert parse_boxes(None, 2, 1000) is None
    assert parse_boxes("[[1, 2, 30, 40], null]", 2, 1000) == [(1.0, 2.0, 30.0, 40.0), None]
    cases = {
        "[[1, 2, 3, 4]": (400, "invalid_json"),
        '{"a": 1}': (422, "boxes_not_a_list"),
        "[[1, 2, 3, 4]]": (422, "boxes_wrong_count"),
        "[[1, 2, 3], null]": (422, "box_wrong_shape"),
        '[["1", 2, 3, 4], null]': (422, "box_wrong_shape"),
        "[[true, 2, 3, 4], null]": (422, "box_wrong_shape"),
        "[[5, 2, 3, 4], null]": (422, "box_wrong_order"),
        "[[1, 2, 3, 2], null]": (422, "box_wrong_order"),
        "[[NaN, 2, 3, 4], null]": (422, "box_not_finite"),
        "[[1, 2, 1e999, 4], null]": (422, "box_not_finite"),
        "[" + " " * 2000 + "]": (413, "boxes_too_large"),
    }
    for text, (status, code) in cases.items():
        with pytest.raises(ServiceError) as e:
            parse_boxes(text, 2, 1000)
        assert (e.value.status, e.value.code) == (status, code), text


def test_boxes_must_lie_inside_the_image() -> None:
    check_box((0.0, 0.0, 40.0, 30.0), (40, 30), "boxes[0]")
    for box in [(-1.0, 0.0, 10.0, 10.0), (0.0, 0.0, 41.0, 10.0), (0.0, 5.0, 10.0, 31.0)]:
        with pytest.raises(ServiceError) as e:
            check_box(box, (40, 30), "boxes[0]")
        assert e.value.code == "box_outside_image" and e.value.field == "boxes[0]"


def test_large_jpegs_decode_at_a_reduced_scale_but_report_the_full_size() -> None:
    image = Image.fromarray(np.asarray(_picture(64, 48).resize((640, 480))))
    data = _encode(image, "JPEG")
    decoded = decode_image(data, "images[0]", 10**7, reduction=lambda size: 0.3)
    assert decoded.size == (640, 480) and decoded.reduced
    assert decoded.pixels.shape == (240, 320, 3)  # the smallest DCT scale >= 0.3 is 1/2
    full = decode_image(data, "images[0]", 10**7)
    assert full.pixels.shape == (480, 640, 3) and not full.reduced
    # a reduced decode looks like the full image downscaled
    small = np.asarray(Image.fromarray(full.pixels).resize((320, 240), Image.BOX), np.float32)
    assert np.abs(decoded.pixels.astype(np.float32) - small).mean() < 4.0
    png = decode_image(_encode(image, "PNG"), "images[0]", 10**7, reduction=lambda size: 0.3)
    assert png.pixels.shape == (480, 640, 3)  # only JPEG has DCT scaling


def test_reduced_decode_of_a_rotated_jpeg_reports_the_rotated_full_size() -> None:
    exif = Image.Exif()
    exif[0x0112] = 6
    data = _encode(Image.fromarray(np.asarray(_picture(64, 48).resize((640, 480)))), "JPEG",
                   exif=exif.tobytes())
    seen = []
    decoded = decode_image(data, "images[0]", 10**7,
                           reduction=lambda size: seen.append(size) or 0.25)  # type: ignore[func-returns-value]
    assert seen == [(480, 640)]  # the reduction is asked with the oriented full size
    assert decoded.size == (480, 640) and decoded.pixels.shape == (160, 120, 3)
