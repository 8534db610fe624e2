"""The multipart fields in the service's terms: the ``boxes`` JSON field, and the mapping of
the model's `InferenceError` codes (decode, image and box checks of `model.inference`) to HTTP.

Images are decoded and boxes checked against them by `Predictor.prepare_files`, the same path
as `uhmr reconstruct`; this module only names the statuses.
"""

import json
import math
from typing import TYPE_CHECKING, Any

from service.errors import ServiceError

if TYPE_CHECKING:
    from model.inference import InferenceError

# InferenceError.code -> HTTP status (anything else a view did wrong: 422)
_STATUS = {
    "unsupported_image_type": 415,
    "image_too_large": 413,
    "corrupt_image": 400,
}


def view_error(e: "InferenceError") -> ServiceError:
    """The model's refusal of a view as a service error naming the field."""
    field = "images"
    if e.part == "box":
        field = "boxes" if e.view is None else f"boxes[{e.view}]"
    elif e.view is not None:
        field = f"images[{e.view}]"
    return ServiceError(_STATUS.get(e.code, 422), e.code, e.message, field)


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
        try:
            values = tuple(float(v) for v in box)
        except OverflowError:  # an integer too large for a float
            values = (math.inf,)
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
