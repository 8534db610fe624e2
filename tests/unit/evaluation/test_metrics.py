import math

import pytest
import torch

from model.evaluation.metrics import (
    MetricAccumulator,
    auc,
    joint_errors_mm,
    pa_joint_errors_mm,
    pck,
    pck_thresholds_mm,
)
from model.geometry.rotation import axis_angle_to_matrix


def _skeleton(n: int = 3) -> torch.Tensor:
    return torch.randn(n, 17, 3, dtype=torch.float64) * 0.3


def test_translation_is_free_for_mpjpe() -> None:
    gt = _skeleton()
    pred = gt + torch.tensor([0.5, -2.0, 3.0], dtype=torch.float64)
    torch.testing.assert_close(joint_errors_mm(pred, gt), torch.zeros(3, 17, dtype=torch.float64))


def test_one_joint_off_by_10cm() -> None:
    gt = _skeleton(1)
    pred = gt.clone()
    pred[0, 5, 0] += 0.1
    acc = MetricAccumulator()
    acc.update(pred, gt)
    assert math.isclose(acc.summary()["mpjpe_mm"], 100.0 / 17, rel_tol=1e-9)


def test_pelvis_off_moves_every_other_joint() -> None:
    gt = _skeleton(1)
    pred = gt.clone()
    pred[0, 0, 1] += 0.017  # the pelvis is the anchor: the other 16 joints are 17 mm off
    acc = MetricAccumulator()
    acc.update(pred, gt)
    assert math.isclose(acc.summary()["mpjpe_mm"], 16 * 17.0 / 17, rel_tol=1e-9)


def test_visibility_weights_mpjpe_but_not_pa() -> None:
    gt = _skeleton(1)
    pred = gt.clone()
    pred[0, 5, 0] += 0.1
    vis = torch.ones(1, 17)
    vis[0, 5] = 0.0
    acc = MetricAccumulator()
    acc.update(pred, gt, vis)
    assert acc.summary()["mpjpe_mm"] == pytest.approx(0.0, abs=1e-9)
    assert acc.summary()["pa_mpjpe_mm"] > 1.0


def test_similarity_is_free_for_pa_mpjpe() -> None:
    gt = _skeleton(4)
    rot = axis_angle_to_matrix(torch.tensor([[0.3, -1.0, 0.5]], dtype=torch.float64))
    pred = 1.7 * gt @ rot.transpose(-1, -2) + torch.tensor([0.1, 0.2, 5.0], dtype=torch.float64)
    zeros = torch.zeros(4, 17, dtype=torch.float64)
    torch.testing.assert_close(pa_joint_errors_mm(pred, gt), zeros, atol=1e-6, rtol=0)
    acc = MetricAccumulator()
    acc.update(pred, gt)
    summary = acc.summary()
    assert summary["pa_mpjpe_mm"] < 1e-6
    assert summary["mpjpe_mm"] > 10.0


def test_pck_and_auc_hand_computed() -> None:
    errors = torch.tensor([0.0, 10.0, 100.0, 160.0], dtype=torch.float64)
    assert pck(errors, 150.0) == pytest.approx(75.0)
    # thresholds 0, 5 -> 1/4; 10..95 (18 thresholds) -> 2/4; 100..150 (11 thresholds) -> 3/4
    assert auc(errors) == pytest.approx((2 * 25 + 18 * 50 + 11 * 75) / 31)
    assert len(pck_thresholds_mm()) == 31


def test_accumulator_matches_functions_and_perfect_scores_100() -> None:
    gt = _skeleton(5)
    pred = gt + torch.randn_like(gt) * 0.05
    acc = MetricAccumulator()
    acc.update(pred[:2], gt[:2])
    acc.update(pred[2:], gt[2:])
    s = acc.summary()
    err = joint_errors_mm(pred, gt)
    assert s["mpjpe_mm"] == pytest.approx(float(err.mean()))
    assert s["pa_mpjpe_mm"] == pytest.approx(float(pa_joint_errors_mm(pred, gt).mean()))
    assert s["pck"] == pytest.approx(pck(err))
    assert s["auc"] == pytest.approx(auc(err))
    assert s["instances"] == 5
    perfect = MetricAccumulator()
    perfect.update(gt, gt)
    assert perfect.summary()["auc"] == pytest.approx(100.0)
    assert perfect.summary()["pck"] == pytest.approx(100.0)


def test_empty_summary_raises() -> None:
    with pytest.raises(ValueError):
        MetricAccumulator().summary()
