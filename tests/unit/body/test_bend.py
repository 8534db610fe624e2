"""The default body bent 90 degrees at knees, hips, elbows, shoulders: no tearing or collapse."""

import pytest
import torch

from model.body.quality import BENDS, bend_metrics
from model.body.smpl import SMPL, load_default_body

# Limits: hard (unblended) weights stretch edges 6-11x at these bends; a collapsing joint
# loses most of its local volume. The default body measures 1.5-2.4x and 0.63-0.84.
MAX_STRETCH = 3.0
MIN_VOLUME = 0.6
MAX_FLIPPED = 10


@pytest.fixture(scope="module")
def body() -> SMPL:
    return load_default_body().double()


@pytest.mark.parametrize(("joint", "aa"), BENDS[::2], ids=[f"{j}{a}" for j, a in BENDS[::2]])
def test_ninety_degree_bends(body: SMPL, joint: str, aa: tuple[float, float, float]) -> None:
    m = bend_metrics(body, joint, aa)
    assert m.edge_ratio_max < MAX_STRETCH, m
    assert m.edge_ratio_min > 0.02, m
    assert m.volume_ratio > MIN_VOLUME, m
    assert m.flipped_faces <= MAX_FLIPPED, m


def test_bends_are_mirror_symmetric(body: SMPL) -> None:
    left, right = bend_metrics(body, *BENDS[4]), bend_metrics(body, *BENDS[5])
    assert abs(left.volume_ratio - right.volume_ratio) < 0.02


def test_the_measure_flags_unblended_weights(body: SMPL) -> None:
    hard = torch.nn.functional.one_hot(body.lbs_weights.argmax(dim=1), 24).double()
    torn = SMPL(body.v_template, body.shapedirs, body.J_regressor, hard, body.faces,
                body.h36m_regressor)  # fmt: skip
    assert bend_metrics(torn, "left_knee", (90, 0, 0)).edge_ratio_max > MAX_STRETCH
