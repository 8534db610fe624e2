"""The service's multipart fields: the boxes JSON, and model refusals mapped to HTTP."""

import pytest

from model.inference import InferenceError
from service.errors import ServiceError
from service.images import parse_boxes, view_error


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


def test_huge_integers_in_boxes_are_not_finite() -> None:
    with pytest.raises(ServiceError) as e:
        parse_boxes("[[1, 2, 3" + "0" * 400 + ", 4]]", 1, 1000)
    assert (e.value.status, e.value.code, e.value.field) == (422, "box_not_finite", "boxes[0]")


def test_view_errors_name_the_field_and_the_status() -> None:
    cases = [
        (InferenceError("m", "unsupported_image_type", 1), 415, "images[1]"),
        (InferenceError("m", "image_too_large", 0), 413, "images[0]"),
        (InferenceError("m", "corrupt_image", 2), 400, "images[2]"),
        (InferenceError("m", "image_too_small", 2), 422, "images[2]"),
        (InferenceError("m", "box_too_small", 4, "box"), 422, "boxes[4]"),
        (InferenceError("m", "boxes_wrong_count", None, "box"), 422, "boxes"),
    ]
    for error, status, field in cases:
        mapped = view_error(error)
        assert (mapped.status, mapped.code, mapped.field) == (status, error.code, field)
