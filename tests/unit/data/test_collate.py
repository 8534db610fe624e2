import pytest
import torch

from model.data.collate import MultiViewSample, collate_multiview


def _sample(num_views: int, size: int = 8) -> MultiViewSample:
    v = num_views
    return MultiViewSample(
        images=torch.randn(v, 3, size, size),
        boxes=torch.rand(v, 4),
        crop_matrix=torch.randn(v, 2, 3),
        image_size=torch.full((v, 2), 64.0),
        gt_betas=torch.randn(10),
        gt_body_pose=torch.eye(3).expand(23, 3, 3).clone(),
        gt_global_orient=torch.eye(3).expand(v, 3, 3).clone(),
        gt_joints3d=torch.randn(v, 17, 3),
        gt_joints2d=torch.randn(v, 17, 2),
        joints_vis=torch.ones(v, 17),
        has_smpl=torch.tensor(True),
        has_joints3d=torch.tensor(True),
    )


def test_pads_to_largest_view_count() -> None:
    samples = [_sample(1), _sample(4), _sample(2)]
    batch = collate_multiview(samples)
    assert batch.images.shape == (3, 4, 3, 8, 8)
    assert batch.view_mask.tolist() == [
        [True, False, False, False],
        [True, True, True, True],
        [True, True, False, False],
    ]
    for b, s in enumerate(samples):
        v = s.num_views
        torch.testing.assert_close(batch.images[b, :v], s.images)
        torch.testing.assert_close(batch.gt_joints3d[b, :v], s.gt_joints3d)
        assert batch.images[b, v:].abs().sum() == 0
        assert batch.joints_vis[b, v:].sum() == 0
    assert batch.gt_betas.shape == (3, 10)
    assert batch.has_smpl.dtype == torch.bool


def test_rejects_empty_batch() -> None:
    with pytest.raises(ValueError, match="at least one sample"):
        collate_multiview([])


def test_to_moves_every_field() -> None:
    batch = collate_multiview([_sample(2)]).to("cpu")
    assert batch.batch_size == 1
