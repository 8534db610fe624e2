"""Each view's single-view body against the fused one (`model.inference.disagreement`): zero
for a request of one view, NaN at padded views, a request's values its own whatever its batch,
and computed by the Predictor only where a refinement may judge its views."""

import dataclasses

import numpy as np
import pytest
import torch

from model.inference import Predictor
from model.inference.batch import pack
from model.inference.disagreement import forward_with_disagreement
from tests.support.keypoints import fake_keypoints
from tests.support.service import TINY_NETWORK, write_tiny_body


@pytest.fixture(scope="module")
def predictor(tmp_path_factory: pytest.TempPathFactory) -> Predictor:
    body = write_tiny_body(tmp_path_factory.mktemp("body") / "tiny_body.npz")
    plain = Predictor.from_files(body_model=body, network_config=TINY_NETWORK)
    return Predictor(plain.loaded, keypoints=fake_keypoints)


def _images(n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 255, (120, 100, 3), dtype=np.uint8) for _ in range(n)]


def _box() -> list[float]:
    return [5.0, 5.0, 95.0, 115.0]


@torch.inference_mode()
def test_one_view_agrees_with_itself_and_padding_is_nan(predictor: Predictor) -> None:
    requests = [predictor.prepare(_images(v, seed=v), [_box()] * v) for v in (1, 3)]
    batch = pack(requests, predictor.input_size)
    out, apart = forward_with_disagreement(predictor.network, batch.images, batch.view_mask,
                                           predictor.body)
    assert apart.shape == (2, 3) and apart.dtype == torch.float64
    assert float(apart[0, 0]) < 1e-2  # mm: the one view is the fused body
    assert bool(apart[0, 1:].isnan().all()) and bool(apart[1].isfinite().all())
    plain = predictor.network(batch.images, batch.view_mask)
    torch.testing.assert_close(out.betas, plain.betas)
    torch.testing.assert_close(out.body_pose, plain.body_pose)


@torch.inference_mode()
def test_a_requests_disagreement_does_not_depend_on_its_batch(predictor: Predictor) -> None:
    target = predictor.prepare(_images(3, seed=7), [_box()] * 3)
    other = predictor.prepare(_images(4, seed=9), [_box()] * 4)
    alone = predictor.forward(pack([target], predictor.input_size), disagreement=True)
    both = predictor.forward(pack([other, target], predictor.input_size), disagreement=True)
    assert alone.disagreement_mm is not None and both.disagreement_mm is not None
    # the network's float32 output moves with the batch (oneDNN's kernels) by ~1e-6
    torch.testing.assert_close(both.disagreement_mm[1, :3], alone.disagreement_mm[0],
                               atol=1e-2, rtol=1e-3)
    assert bool(both.disagreement_mm[1, 3].isnan())


def test_only_a_refinement_that_may_judge_its_views_asks_for_it(predictor: Predictor) -> None:
    def request(views: int, refine: bool):  # noqa: ANN202
        return predictor.prepare(_images(views, seed=views), [_box()] * views, refine=refine)

    least = predictor.refiner.refiner.config.consistency_min_views if predictor.refiner else 0
    assert least == 3
    assert predictor.judges_views([request(3, True)])
    assert not predictor.judges_views([request(2, True), request(4, False)])
    plain = predictor.forward(pack([request(3, False)], predictor.input_size))
    assert plain.disagreement_mm is None
    fit = predictor.refiner.refiner if predictor.refiner else None
    assert fit is not None
    shipped = fit.config
    try:  # settings that do not weigh the disagreement do not pay for it
        fit.config = dataclasses.replace(shipped, consistency_disagreement=(0.0, 1.0))
        assert not predictor.judges_views([request(3, True)])
        fit.config = dataclasses.replace(shipped, consistency_thresholds=())
        assert not predictor.judges_views([request(3, True)])
    finally:
        fit.config = shipped


@torch.inference_mode()
def test_a_head_built_for_one_view_count_gives_no_reading(predictor: Predictor) -> None:
    from model.networks.uhmr import UHMR
    from tests.support.networks import IMAGE_SIZE, tiny_config

    network = UHMR(tiny_config(head="concat_mlp", num_views=3)).eval()
    images = torch.zeros(2, 3, 3, IMAGE_SIZE, IMAGE_SIZE)
    mask = torch.ones(2, 3, dtype=torch.bool)
    out, apart = forward_with_disagreement(network, images, mask, predictor.body)
    assert bool(apart.isnan().all()) and apart.shape == (2, 3)
    torch.testing.assert_close(out.betas, network(images, mask).betas)
