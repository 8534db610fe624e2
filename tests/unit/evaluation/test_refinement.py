"""`uhmr eval --refine gt|detector` on a tiny rendered dataset with a tiny network."""

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from model.body.smpl import SMPL, load_default_body
from model.config import EvalConfig, RigConfig, SynthConfig
from model.data.collate import collate_multiview
from model.data.crop import apply_affine
from model.data.shards import SyntheticMultiView
from model.data.synthetic import write_dataset
from model.evaluation.evaluate import eval_plans, evaluate_views
from model.evaluation.refinement import (
    DetectorKeypointRefiner,
    GtKeypointRefiner,
    KeypointNoise,
    crop_keypoints,
    gt_keypoints,
    keypoint_draws,
    swapped_sides,
)
from model.evaluation.report import markdown_report, plot_views
from model.networks.uhmr import UHMR
from model.training.sampling import load_views
from tests.support.training import tiny_experiment

TINY = SynthConfig(num_samples=4, samples_per_shard=4, crop_size=64, seed=3,
                   rig=RigConfig(num_views=(3, 3), image_size=(320, 240),
                                 focal_px=(250.0, 400.0), distance_m=(3.0, 5.0)))
VIEWS = (1, 3)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "tiny"
    write_dataset(out, TINY, progress=False)
    return out


@pytest.fixture(scope="module")
def body() -> SMPL:
    return load_default_body()


@pytest.fixture(scope="module")
def model() -> UHMR:
    torch.manual_seed(0)
    return UHMR(tiny_experiment().model)


def _dataset(data_dir: Path, model: UHMR) -> SyntheticMultiView:
    return SyntheticMultiView(data_dir, image_size=model.config.image_size)


def test_gt_keypoints_without_noise_lower_the_error(data_dir: Path, body: SMPL,
                                                    model: UHMR) -> None:
    refiner = GtKeypointRefiner(body, KeypointNoise(noise_px=0.0, dropout=0.0))
    results = evaluate_views(model, body, _dataset(data_dir, model), VIEWS,
                             EvalConfig(batch_size=4), progress=False, refiner=refiner)
    for n in VIEWS:
        m = results[n]
        assert m["keypoint_views"] == 100.0 and m["refined_views"] > 0.0
        assert m["reproj_after_px"] < m["reproj_before_px"]
        assert m["refined_pa_mpjpe_mm"] < m["pa_mpjpe_mm"]
        # exact joints pull the untrained network's body (8 iterations from a wild start)
        assert m["refined_mpjpe_mm"] < 0.9 * m["mpjpe_mm"]


def test_noise_and_dropout_are_seeded_and_nested() -> None:
    counts = [3, 3, 2]
    three, two = eval_plans(counts, 3, seed=0), eval_plans(counts, 2, seed=0)
    noise3, drop3 = keypoint_draws(three, counts, seed=7)
    again3, again_drop3 = keypoint_draws(three, counts, seed=7)
    torch.testing.assert_close(noise3, again3)
    torch.testing.assert_close(drop3, again_drop3)
    noise2, drop2 = keypoint_draws(two, counts, seed=7)
    # the 2-view input of a sample gets the draws of its first two views of the 3-view input
    for i, p in enumerate(three):
        j = [q.index for q in two].index(p.index)
        torch.testing.assert_close(noise2[j], noise3[i, :2])
        torch.testing.assert_close(drop2[j], drop3[i, :2])
    other, _ = keypoint_draws(three, counts, seed=8)
    assert not torch.equal(other, noise3)


def test_gt_keypoints_are_the_true_joints_spoiled_as_asked(data_dir: Path, model: UHMR
                                                           ) -> None:
    dataset = _dataset(data_dir, model)
    plans = eval_plans([3] * 4, 3, seed=0)
    batch = collate_multiview([load_views(dataset, p.index, p.views) for p in plans])
    noise, drop = keypoint_draws(plans, [3] * 4, seed=7)
    exact, conf = gt_keypoints(batch, noise, drop, noise_px=0.0, dropout=0.0)
    # the true joints in crop pixels, mapped to the full image by the crop's transform
    crop_px = (batch.gt_joints2d + 0.5) * batch.images.shape[-1]
    torch.testing.assert_close(apply_affine(exact, batch.crop_matrix), crop_px,
                               atol=1e-3, rtol=0.0)
    torch.testing.assert_close(conf, batch.joints_vis.float())
    noisy, dropped = gt_keypoints(batch, noise, drop, noise_px=2.0, dropout=0.5)
    size = batch.boxes[..., 2] - batch.boxes[..., 0]
    torch.testing.assert_close(noisy - exact, noise * (2.0 * size / 256.0)[..., None, None])
    assert torch.equal(dropped > 0, (batch.joints_vis > 0) & (drop >= 0.5))
    assert 0.3 < float((dropped == 0).float().mean()) < 0.7


def test_evaluation_with_noisy_gt_keypoints_repeats(data_dir: Path, body: SMPL,
                                                    model: UHMR) -> None:
    def run() -> dict[int, dict[str, float]]:
        return evaluate_views(model, body, _dataset(data_dir, model), (3,),
                              EvalConfig(batch_size=4), progress=False,
                              refiner=GtKeypointRefiner(body, KeypointNoise()))

    first, second = run(), run()
    assert first[3]["refined_mpjpe_mm"] == second[3]["refined_mpjpe_mm"]
    assert first[3]["keypoint_views"] == 100.0


def test_detector_keypoints_come_back_to_the_full_image(data_dir: Path) -> None:
    sample = load_views(SyntheticMultiView(data_dir), 0, [1])
    full = torch.tensor([[100.0, 80.0], [210.5, 133.25]], dtype=torch.float64)
    matrix = sample.crop_matrix[0].double()
    crop_px = apply_affine(full, matrix)
    zoom = 4.0
    read = (crop_px + 0.5) * zoom - 0.5  # where an upscaled crop shows those points
    pose = _Pose(keypoints=read.numpy(), visibility=np.ones(2), presence=np.ones(2))
    back = crop_keypoints(pose, matrix, zoom)
    np.testing.assert_allclose(back.points, full.numpy(), atol=1e-6)
    assert back.score == 0.9 and back.detector_score == 0.8


@dataclass(frozen=True)
class _Pose:
    """What a keypoint model returns (`model.inference.detection.Pose`)."""

    keypoints: np.ndarray
    visibility: np.ndarray
    presence: np.ndarray
    box: tuple[float, float, float, float] = (0.0, 0.0, 1.0, 1.0)
    score: float = 0.9
    detector_score: float | None = 0.8


class _Nobody:
    """A keypoint model that never finds anyone; counts its calls."""

    def __init__(self) -> None:
        self.calls = 0
        self.sides: list[int] = []

    def __call__(self, image: np.ndarray, box: object = None) -> None:
        self.calls += 1
        self.sides.append(int(image.shape[0]))
        return None


def test_without_detections_the_refined_rows_are_the_network(data_dir: Path, body: SMPL,
                                                             model: UHMR,
                                                             tmp_path: Path) -> None:
    dataset = _dataset(data_dir, model)
    nobody = _Nobody()
    refiner = DetectorKeypointRefiner(body, nobody, dataset, SyntheticMultiView(data_dir))
    results = evaluate_views(model, body, dataset, VIEWS, EvalConfig(batch_size=4),
                             progress=False, refiner=refiner)
    assert nobody.calls == 4 * 3  # every view read once, whatever the view counts
    assert set(nobody.sides) == {256}  # the 64 px crops upscaled
    for m in results.values():
        assert m["keypoint_views"] == 0.0 and m["refined_views"] == 0.0
        assert "keypoint_error_px_median" not in m  # nothing to measure
        assert m["refined_mpjpe_mm"] == pytest.approx(m["mpjpe_mm"], abs=1e-3)
        assert m["refined_root_error_deg_median"] == pytest.approx(
            m["root_error_deg_median"], abs=1e-3)
    report = markdown_report({"tiny": results}, "t", "refined, detector keypoints")
    assert "| 3 | refined, detector keypoints |" in report
    assert "No view had keypoints: the refined rows are the network's estimate." in report
    plot_views({"tiny": results}, tmp_path / "views.png", "t", "refined")
    assert (tmp_path / "views.png").read_bytes()[:4] == b"\x89PNG"


def test_cli_refine_detector_on_a_tiny_set(data_dir: Path, tmp_path: Path) -> None:
    """`uhmr eval --refine detector` end to end, with BlazePose on the tiny renders."""
    pytest.importorskip("ai_edge_litert")
    from model.cli import main as cli_main
    from model.training.support import save_model_checkpoint

    config = tiny_experiment()
    torch.manual_seed(0)
    checkpoint = tmp_path / "tiny.safetensors"
    save_model_checkpoint(checkpoint, UHMR(config.model), config, 0, {})
    out = tmp_path / "eval"
    code = cli_main(["eval", "--checkpoint", str(checkpoint), "--data", f"tiny={data_dir}",
                     "--views", "1", "2", "--max-samples", "1", "--refine", "detector",
                     "--out", str(out), "--no-progress", "--threads", "1"])
    assert code == 0
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["refine"] == "detector"
    rows = summary["results"]["tiny"]
    for m in rows.values():
        assert 0.0 <= m["keypoint_views"] <= 100.0
        if m["keypoint_views"] == 0.0:  # BlazePose found nobody on these tiny renders
            assert m["refined_mpjpe_mm"] == pytest.approx(m["mpjpe_mm"], abs=1e-3)
        else:
            assert m["keypoint_error_px_median"] >= 0.0
    assert "refined, detector keypoints" in (out / "report.md").read_text()


def test_swapped_sides_sees_a_limb_pair_on_the_wrong_side() -> None:
    true = torch.tensor([[0.0, 0.0], [10.0, 0.0], [0.0, 50.0], [10.0, 50.0]])
    groups = [[(0, 1)], [(2, 3)]]  # arms (left, right), legs (left, right)
    assert not swapped_sides(true + 1.0, true, groups)
    legs = true[[0, 1, 3, 2]]  # the legs' points exchanged
    assert swapped_sides(legs, true, groups)
