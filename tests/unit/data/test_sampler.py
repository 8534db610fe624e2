import pytest
import torch
from torch.utils.data import DataLoader

from model.data.collate import MultiViewSample, RandomViews, collate_multiview, select_views


def _sample(num_views: int, tag: float = 0.0) -> MultiViewSample:
    """Per-view tensors hold their view index, so a selection can be read back."""
    v = torch.arange(num_views, dtype=torch.float32)
    return MultiViewSample(
        images=v[:, None, None, None].expand(num_views, 3, 4, 4).clone(),
        boxes=v[:, None].expand(num_views, 4).clone(),
        crop_matrix=v[:, None, None].expand(num_views, 2, 3).clone(),
        image_size=torch.full((num_views, 2), 100.0),
        gt_betas=torch.full((10,), tag),
        gt_body_pose=torch.eye(3).expand(23, 3, 3).clone(),
        gt_global_orient=torch.eye(3).expand(num_views, 3, 3).clone(),
        gt_joints3d=v[:, None, None].expand(num_views, 17, 3).clone(),
        gt_joints2d=v[:, None, None].expand(num_views, 17, 2).clone(),
        joints_vis=torch.ones(num_views, 17),
        has_smpl=torch.tensor(True),
        has_joints3d=torch.tensor(True),
    )


class Plain(torch.utils.data.Dataset[MultiViewSample]):
    def __init__(self, counts: list[int]) -> None:
        self.counts = counts

    def __len__(self) -> int:
        return len(self.counts)

    def __getitem__(self, i: int) -> MultiViewSample:
        return _sample(self.counts[i], tag=float(i))


class Selective(Plain):
    """Like SyntheticMultiView: knows its view counts and decodes only asked-for views."""

    def __init__(self, counts: list[int]) -> None:
        super().__init__(counts)
        self.loaded: list[tuple[int, list[int]]] = []

    def num_views(self, i: int) -> int:
        return self.counts[i]

    def load_views(self, i: int, views: list[int]) -> MultiViewSample:
        self.loaded.append((i, views))
        return select_views(_sample(self.counts[i], tag=float(i)), views)


def test_select_views_keeps_the_order_asked_for() -> None:
    out = select_views(_sample(5), [3, 0])
    assert out.num_views == 2
    torch.testing.assert_close(out.boxes[:, 0], torch.tensor([3.0, 0.0]))
    torch.testing.assert_close(out.gt_joints2d[:, 0, 0], torch.tensor([3.0, 0.0]))
    torch.testing.assert_close(out.gt_betas, _sample(5).gt_betas)  # shared fields untouched


def test_view_counts_cover_the_range_and_respect_each_sample() -> None:
    counts = [16, 16, 2, 1, 8] * 40
    rv = RandomViews(Plain(counts), min_views=1, max_views=4, seed=3)
    seen: dict[int, set[int]] = {16: set(), 2: set(), 1: set(), 8: set()}
    for i in range(len(rv)):
        views = rv.views_for(i)
        assert views == sorted(set(views)) and all(0 <= v < counts[i] for v in views)
        seen[counts[i]].add(len(views))
    assert seen[16] == {1, 2, 3, 4} and seen[8] == {1, 2, 3, 4}
    assert seen[2] == {1, 2} and seen[1] == {1}


def test_min_views_is_honoured_when_a_sample_has_enough() -> None:
    rv = RandomViews(Plain([6] * 50 + [2]), min_views=3, max_views=5)
    assert all(3 <= len(rv.views_for(i)) <= 5 for i in range(50))
    assert len(rv.views_for(50)) == 2  # only two views to give


def test_draws_are_seeded_and_change_with_the_epoch() -> None:
    a = RandomViews(Plain([16] * 30), max_views=8, seed=1)
    b = RandomViews(Plain([16] * 30), max_views=8, seed=1)
    first = [a.views_for(i) for i in range(30)]
    assert first == [b.views_for(i) for i in range(30)]
    a.set_epoch(1)
    assert first != [a.views_for(i) for i in range(30)]
    c = RandomViews(Plain([16] * 30), max_views=8, seed=2)
    assert first != [c.views_for(i) for i in range(30)]


def test_selective_datasets_decode_only_the_kept_views() -> None:
    data = Selective([5, 9])
    rv = RandomViews(data, max_views=3, seed=0)
    sample = rv[1]
    assert data.loaded == [(1, rv.views_for(1))]
    kept = torch.tensor(rv.views_for(1), dtype=torch.float32)
    torch.testing.assert_close(sample.boxes[:, 0], kept)
    plain = RandomViews(Plain([5, 9]), max_views=3, seed=0)[1]
    torch.testing.assert_close(plain.images, sample.images)


def test_batches_of_mixed_view_counts_collate() -> None:
    loader = DataLoader(RandomViews(Plain([16] * 8), max_views=4, seed=0), batch_size=4,
                        collate_fn=collate_multiview)
    for batch in loader:
        counts = batch.view_mask.sum(dim=1)
        assert batch.images.shape[1] == int(counts.max())
        assert ((counts >= 1) & (counts <= 4)).all()


def test_rejects_an_empty_range() -> None:
    with pytest.raises(ValueError):
        RandomViews(Plain([3]), min_views=3, max_views=2)
    with pytest.raises(ValueError):
        RandomViews(Plain([3]), min_views=0, max_views=2)
