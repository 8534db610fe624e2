"""The BlazePose joint map: shapes, its rows, and its points on the committed render."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from model.body.smpl import load_default_body
from model.keypoints.blazepose import BlazePose
from model.keypoints.joint_map import (
    BLAZEPOSE_FLIP,
    BLAZEPOSE_NAMES,
    JointMapError,
    blazepose_regressor,
    load_joint_map,
)

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "keypoints"


def test_flip_pairs_left_and_right() -> None:
    assert len(BLAZEPOSE_NAMES) == 33
    assert BLAZEPOSE_FLIP[BLAZEPOSE_NAMES.index("left_hip")] == BLAZEPOSE_NAMES.index("right_hip")
    assert BLAZEPOSE_FLIP[BLAZEPOSE_NAMES.index("mouth_left")] == BLAZEPOSE_NAMES.index(
        "mouth_right")
    assert BLAZEPOSE_FLIP[0] == 0
    assert all(BLAZEPOSE_FLIP[BLAZEPOSE_FLIP[i]] == i for i in range(33))


def test_regressor_rows_are_convex_weights() -> None:
    body = load_default_body()
    jm = load_joint_map(num_vertices=body.num_vertices)
    k = len(jm.indices)
    assert jm.regressor.shape == (k, body.num_vertices)
    assert (jm.regressor >= 0).all()
    torch.testing.assert_close(jm.regressor.sum(dim=1), torch.ones(k), atol=1e-5, rtol=0)
    assert jm.weights.shape == jm.sigma_px.shape == (k,)
    assert (jm.weights > 0).all() and (jm.weights <= 1).all()
    regressor, indices = blazepose_regressor()
    assert indices == list(jm.indices) and regressor.shape == jm.regressor.shape
    with pytest.raises(JointMapError):
        load_joint_map(num_vertices=6890)


def test_regressed_points_land_on_blazepose_output() -> None:
    """The fitted points of the true body, projected, sit on what BlazePose finds."""
    image = cv2.cvtColor(cv2.imread(str(FIXTURES / "render.png")), cv2.COLOR_BGR2RGB)
    meta = json.loads((FIXTURES / "render.json").read_text())
    body = load_default_body()
    with torch.inference_mode():
        out = body(torch.tensor(meta["betas"])[None], torch.tensor(meta["body_pose"])[None],
                   torch.tensor(meta["global_orient"])[None], None)
    vertices = out.vertices[0].double().numpy() + np.asarray(meta["cam_t"])
    jm = load_joint_map(num_vertices=body.num_vertices)
    points = jm.regressor.double().numpy() @ vertices  # (K, 3) camera frame
    uvw = points @ np.asarray(meta["k"]).T
    uv = uvw[:, :2] / uvw[:, 2:]
    result = BlazePose()(image)
    assert result is not None
    err = np.linalg.norm(uv - result.keypoints[list(jm.indices)], axis=1)
    assert np.median(err) < 4.5 and err.max() < 12.0, err
