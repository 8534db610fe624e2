"""BlazePose end to end on a committed render of the default body, and its guards."""

import ast
import json
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from model.keypoints.blazepose import BlazePose, KeypointConfig, KeypointInputError, PoseResult
from model.keypoints.detector import box_iou
from model.keypoints.joint_map import BLAZEPOSE_TO_H36M

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "keypoints"
# the 12 limb points (shoulders, elbows, wrists, hips, knees, ankles) against the projected
# H36M joints of the same name, 256 px image of a 170 px tall bending body; the hips and
# shoulders sit 3-4 cm from the joints (assets/JOINT_MAP.md), hence the bounds
LIMBS = [b for b in BLAZEPOSE_TO_H36M if b != 0]


@pytest.fixture(scope="module")
def model() -> BlazePose:
    return BlazePose()


@pytest.fixture(scope="module")
def render() -> tuple[np.ndarray, dict]:
    image = cv2.cvtColor(cv2.imread(str(FIXTURES / "render.png")), cv2.COLOR_BGR2RGB)
    return image, json.loads((FIXTURES / "render.json").read_text())


def _limb_errors(result: PoseResult, meta: dict) -> np.ndarray:
    gt = np.asarray(meta["h36m_joints_px"])
    return np.array([np.linalg.norm(result.keypoints[b] - gt[BLAZEPOSE_TO_H36M[b]])
                     for b in LIMBS])


def test_full_path_finds_the_body(model: BlazePose, render: tuple[np.ndarray, dict]) -> None:
    image, meta = render
    result = model(image)
    assert result is not None
    assert result.keypoints.shape == (33, 2) and result.keypoints.dtype == np.float32
    assert result.visibility.shape == result.presence.shape == (33,)
    assert result.world_landmarks.shape == (33, 3)
    assert result.detector_score is not None and result.detector_score > 0.5
    err = _limb_errors(result, meta)
    assert np.median(err) < 5.0 and err.max() < 10.0, err
    iou = box_iou(np.asarray(result.box), np.asarray([meta["person_box_px"]]))[0]
    assert iou > 0.75
    assert result.box == model.person_box(image)
    # world landmarks are metres around the hips: a body is 1-2 m tall
    extent = np.ptp(result.world_landmarks, axis=0)
    assert 0.8 < extent.max() < 2.2
    np.testing.assert_allclose(result.world_landmarks[[23, 24]].mean(axis=0), 0.0, atol=0.05)


def test_given_box_skips_the_detector(model: BlazePose, render: tuple[np.ndarray, dict]
                                      ) -> None:
    image, meta = render
    box = tuple(meta["person_box_px"])
    one_pass = BlazePose(KeypointConfig(refine_passes=0))(image, box)
    assert one_pass is not None and one_pass.detector_score is None
    assert one_pass.roi.rotation == 0.0  # the box's upright square
    assert one_pass.roi.center == ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
    err = _limb_errors(one_pass, meta)
    assert np.median(err) < 8.0 and err.max() < 20.0, err
    refined = model(image, box)
    assert refined is not None and refined.detector_score is None
    err = _limb_errors(refined, meta)
    assert np.median(err) < 8.0 and err.max() < 16.0, err


def test_blank_image_has_no_person(model: BlazePose) -> None:
    assert model(np.full((240, 320, 3), 128, np.uint8)) is None
    assert model.person_box(np.zeros((256, 256, 3), np.uint8)) is None


@pytest.mark.parametrize("shape", [(1, 1, 3), (1, 3000, 3), (3000, 1, 3), (20, 20, 3),
                                   (40, 3000, 3)])
def test_tiny_or_degenerate_images_give_none(model: BlazePose, shape: tuple[int, ...]) -> None:
    image = np.full(shape, 200, np.uint8)
    assert model(image) is None
    assert model(image, (0.0, 0.0, float(shape[1]), float(shape[0]))) is None
    assert model.person_box(image) is None


def test_degenerate_boxes_give_none(model: BlazePose, render: tuple[np.ndarray, dict]) -> None:
    image, _ = render
    assert model(image, (10.0, 10.0, 10.0, 50.0)) is None  # no width
    assert model(image, (500.0, 500.0, 600.0, 600.0)) is None  # outside the image
    with pytest.raises(KeypointInputError):
        model(image, (0.0, float("nan"), 10.0, 10.0))


def test_bad_inputs_raise(model: BlazePose) -> None:
    with pytest.raises(KeypointInputError):
        model(np.zeros((64, 64), np.uint8))
    with pytest.raises(KeypointInputError):
        model(np.zeros((64, 64, 3), np.float32))


def test_threads_get_their_own_interpreters(model: BlazePose,
                                            render: tuple[np.ndarray, dict]) -> None:
    image, _ = render
    expected = model(image)
    assert expected is not None
    results: list[PoseResult | None] = [None] * 4

    def work(i: int) -> None:
        results[i] = model(image)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for r in results:
        assert r is not None
        np.testing.assert_array_equal(r.keypoints, expected.keypoints)


def test_litert_is_imported_inside_functions_only() -> None:
    """Importing `model` must not import ai_edge_litert: no module-level import of it."""
    package = Path(__file__).resolve().parents[3] / "model"
    offenders = []
    for path in package.rglob("*.py"):
        for node in ast.parse(path.read_text()).body:  # module level only
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n.split(".")[0] == "ai_edge_litert" for n in names):
                offenders.append(str(path))
    assert offenders == []
    assert "ai_edge_litert" in (package / "keypoints" / "runtime.py").read_text()


def test_tile_search_finds_a_small_person(model: BlazePose,
                                          render: tuple[np.ndarray, dict]) -> None:
    """The render pasted into a 1280 px canvas: too small for the whole-image pass."""
    image, meta = render
    canvas = np.full((1280, 1280, 3), 90, np.uint8)
    x0, y0 = 900, 200
    canvas[y0:y0 + 256, x0:x0 + 256] = image
    assert BlazePose(KeypointConfig(tile_search=False))(canvas) is None
    result = model(canvas)
    assert result is not None
    shifted = {**meta, "h36m_joints_px": (np.asarray(meta["h36m_joints_px"]) + [x0, y0]).tolist()}
    err = _limb_errors(result, shifted)
    assert np.median(err) < 6.0 and err.max() < 15.0, err
