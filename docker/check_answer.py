"""Check a POST /reconstruct answer saved by docker/verify.sh (standard library only).

    python3 docker/check_answer.py answer.json N_VIEWS

Exits non-zero naming the first field that is missing, mis-shaped or not finite; prints a
one-line summary otherwise.
"""

import base64
import json
import logging
import math
import sys
from typing import Any

logger = logging.getLogger("check_answer")


class AnswerError(ValueError):
    """The answer does not have the documented shape."""


def _shape(value: Any, shape: tuple[int, ...], where: str) -> None:
    """Require a nested list of finite numbers with exactly this shape."""
    if not shape:
        if not isinstance(value, int | float) or not math.isfinite(value):
            raise AnswerError(f"{where}: expected a finite number, got {value!r}")
        return
    if not isinstance(value, list) or len(value) != shape[0]:
        got = len(value) if isinstance(value, list) else type(value).__name__
        raise AnswerError(f"{where}: expected a list of {shape[0]}, got {got}")
    for i, item in enumerate(value):
        _shape(item, shape[1:], f"{where}[{i}]")


def check_answer(answer: dict[str, Any], n_views: int) -> str:
    """Validate the response body of a successful /reconstruct; return a summary line."""
    _shape(answer.get("betas"), (10,), "betas")
    _shape(answer.get("body_pose_aa"), (23, 3), "body_pose_aa")
    _shape(answer.get("body_pose_rotmat"), (23, 3, 3), "body_pose_rotmat")
    _shape(answer.get("joints_3d_body"), (17, 3), "joints_3d_body")
    views = answer.get("views")
    if not isinstance(views, list) or len(views) != n_views:
        got = len(views) if isinstance(views, list) else views
        raise AnswerError(f"views: expected a list of {n_views}, got {got}")
    for v, view in enumerate(views):
        where = f"views[{v}]"
        _shape(view.get("box"), (4,), f"{where}.box")
        if view.get("box_source") not in ("given", "detected", "full_image"):
            raise AnswerError(f"{where}.box_source: {view.get('box_source')!r}")
        _shape(view.get("weak_cam"), (3,), f"{where}.weak_cam")
        _shape(view.get("global_orient_rotmat"), (3, 3), f"{where}.global_orient_rotmat")
        _shape(view.get("keypoints_2d"), (17, 2), f"{where}.keypoints_2d")
        _shape(view.get("joints_3d"), (17, 3), f"{where}.joints_3d")
        for camera in ("crop_camera", "full_image_camera"):
            _shape(view.get(camera, {}).get("intrinsics"), (3, 3), f"{where}.{camera}.intrinsics")
            _shape(view.get(camera, {}).get("translation"), (3,), f"{where}.{camera}.translation")
    glb = answer.get("mesh_glb_base64")
    if glb is not None and base64.b64decode(glb)[:4] != b"glTF":
        raise AnswerError("mesh_glb_base64: not a binary glTF")
    timing = answer.get("timing", {})
    batch = answer.get("batch", {})
    return (
        f"{len(views)} views, box sources {[view['box_source'] for view in views]}, "
        f"betas[:3] {[round(b, 3) for b in answer['betas'][:3]]}, "
        f"GLB {len(base64.b64decode(glb)) if glb else 0} bytes, "
        f"timing {timing}, batch {batch}, model {answer.get('model')}"
    )


def main(argv: list[str]) -> int:
    logging.basicConfig(level=logging.INFO, format="[check_answer] %(message)s")
    if len(argv) != 3:
        logger.error("usage: check_answer.py ANSWER_JSON N_VIEWS")
        return 2
    with open(argv[1], encoding="utf-8") as f:
        answer = json.load(f)
    try:
        logger.info("%s", check_answer(answer, int(argv[2])))
    except AnswerError as e:
        logger.error("%s", e)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
