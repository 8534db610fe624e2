"""The embedded default body: size, frame, T-pose, shape space, regressors, no anny at run time."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from model.body.files import read_model_file
from model.body.joints import SMPL_FLIP, SMPL_JOINT_NAMES
from model.body.smpl import DEFAULT_BODY_PATH, SMPL, load_body_model, load_default_body

REPO = Path(__file__).resolve().parents[3]
J = {name: i for i, name in enumerate(SMPL_JOINT_NAMES)}


@pytest.fixture(scope="module")
def body() -> SMPL:
    return load_default_body()


def _rest(model: SMPL, betas: torch.Tensor | None = None):
    betas = torch.zeros(1, 10) if betas is None else betas
    n = betas.shape[0]
    eye = torch.eye(3)
    return model(betas, eye.expand(n, 23, 3, 3), eye.expand(n, 3, 3))


def test_loads_without_anny() -> None:
    code = (
        "import sys; sys.modules['anny'] = None\n"  # any `import anny` now raises
        "from model.body.smpl import load_default_body\n"
        "m = load_default_body(); assert m.num_vertices > 0\n"
        "assert 'anny' not in [k.split('.')[0] for k, v in sys.modules.items() if v]\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True, timeout=120)


def test_size_and_layout(body: SMPL) -> None:
    assets = DEFAULT_BODY_PATH.parent
    assert sum(p.stat().st_size for p in assets.iterdir()) <= 10 * 2**20
    assert (assets / "CREDITS").is_file()
    assert 5000 <= body.num_vertices <= 15000
    assert body.faces.shape[1] == 3 and int(body.faces.max()) < body.num_vertices
    assert body.posedirs is None  # zero pose correctives are not stored
    assert load_body_model(None).num_vertices == body.num_vertices


def test_weights_and_regressors_are_normalised(body: SMPL) -> None:
    for name in ("lbs_weights",):
        w = getattr(body, name)
        assert (w >= 0).all()
        torch.testing.assert_close(w.sum(dim=1), torch.ones(body.num_vertices))
    for name in ("J_regressor", "h36m_regressor"):
        r = getattr(body, name)
        assert (r >= 0).all()
        torch.testing.assert_close(r.sum(dim=1), torch.ones(r.shape[0]))
        assert ((r > 0).sum(dim=1) <= 0.05 * body.num_vertices).all()  # local, sparse rows


def test_canonical_frame_and_t_pose(body: SMPL) -> None:
    out = _rest(body)
    joints, verts = out.joints[0], out.vertices[0]
    # y up: head above neck above pelvis above knees above ankles
    chain = ["head", "neck", "spine3", "pelvis", "left_knee", "left_ankle"]
    heights = [float(joints[J[n], 1]) for n in chain]
    assert heights == sorted(heights, reverse=True)
    # arms horizontal along +x (left) and -x (right), at shoulder height and depth
    for side, sign in (("left", 1.0), ("right", -1.0)):
        arm = joints[[J[f"{side}_{p}"] for p in ("shoulder", "elbow", "wrist", "hand")]]
        assert (sign * arm[1:, 0] > sign * arm[:-1, 0] + 0.05).all()
        assert (arm[1:, 1:] - arm[0, 1:]).abs().max() < 0.01
    # facing +z: toes ahead of the ankles, the nose tip ahead of the head joint, on the midline
    for side in ("left", "right"):
        assert joints[J[f"{side}_foot"], 2] > joints[J[f"{side}_ankle"], 2] + 0.08
    head = verts[verts[:, 1] > joints[J["neck"], 1] + 0.05]
    tip = head[head[:, 2].argmax()]
    assert abs(float(tip[0])) < 0.01 and tip[2] > joints[J["head"], 2] + 0.05
    # metres: an adult's height
    assert 1.5 < float(verts[:, 1].max() - verts[:, 1].min()) < 1.9


def test_left_right_symmetry(body: SMPL) -> None:
    joints = _rest(body).joints[0]
    mirrored = joints[list(SMPL_FLIP)] * torch.tensor([-1.0, 1.0, 1.0])
    assert (mirrored - joints).abs().max() < 2e-3


def test_betas_give_realistic_adults(body: SMPL) -> None:
    gen = torch.Generator().manual_seed(0)
    betas = torch.randn(64, 10, generator=gen).clamp(-2, 2)
    betas[:2] = 0.0
    betas[0, 0], betas[1, 0] = -2.0, 2.0
    verts = _rest(body, betas).vertices
    heights = verts[..., 1].amax(dim=1) - verts[..., 1].amin(dim=1)
    assert heights.min() > 1.4 and heights.max() < 2.0
    assert abs(float(heights[1] - heights[0])) > 0.15  # the first component carries height
    # components are ordered by variance
    size = body.shapedirs.square().sum(dim=(0, 1))  # the variance along each component
    assert (size[:-1] >= size[1:]).all()


def test_joints_follow_shape(body: SMPL) -> None:
    betas = torch.zeros(2, 10)
    betas[0, 0], betas[1, 0] = -2.0, 2.0
    joints = _rest(body, betas).joints
    tall, short = joints[1], joints[0]
    spread = lambda j: float(j[J["head"], 1] - j[J["left_ankle"], 1])  # noqa: E731
    assert spread(tall) - spread(short) > 0.1


def test_file_matches_loaded_buffers(body: SMPL) -> None:
    arrays = read_model_file(DEFAULT_BODY_PATH)
    assert np.allclose(arrays["v_template"], body.v_template.numpy())
    assert "J_regressor_h36m" in arrays and "build_info" in arrays
