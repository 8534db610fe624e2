"""Samples with different view counts -> padded batches with a view mask.

Every dataset (synthetic and real) yields `MultiViewSample`s; `collate_multiview` pads them to
the largest view count in the batch. Past this point view counts travel only as ``view_mask``.
"""

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

NUM_H36M_JOINTS = 17


@dataclass
class MultiViewSample:
    """One person seen by V cameras at one instant. Per-view tensors lead with V.

    Ground truth that a dataset lacks is zero-filled and flagged off by the ``has_*`` fields.
    """

    images: torch.Tensor  # (V, 3, H, W) float32, ImageNet-normalised crops
    boxes: torch.Tensor  # (V, 4) float32 square crop box x1, y1, x2, y2 in full-image pixels
    crop_matrix: torch.Tensor  # (V, 2, 3) float32 affine full-image pixels -> crop pixels
    image_size: torch.Tensor  # (V, 2) float32 full image (W, H), pixels
    gt_betas: torch.Tensor  # (10,) float32
    gt_body_pose: torch.Tensor  # (23, 3, 3) float32 rotation matrices
    gt_global_orient: torch.Tensor  # (V, 3, 3) float32 root orientation in each camera's frame
    gt_joints3d: torch.Tensor  # (V, 17, 3) float32 H36M-17 joints in camera coordinates, metres
    gt_joints2d: torch.Tensor  # (V, 17, 2) float32 normalised crop coords: px / crop - 0.5
    joints_vis: torch.Tensor  # (V, 17) float32 1 = visible / annotated
    has_smpl: torch.Tensor  # () bool: betas, body_pose and global_orient are valid
    has_joints3d: torch.Tensor  # () bool

    @property
    def num_views(self) -> int:
        return int(self.images.shape[0])


@dataclass
class MultiViewBatch:
    """`MultiViewSample`s padded to V = max views in the batch. Padded views are all zeros."""

    images: torch.Tensor  # (B, V, 3, H, W)
    view_mask: torch.Tensor  # (B, V) bool, True for real views
    boxes: torch.Tensor  # (B, V, 4)
    crop_matrix: torch.Tensor  # (B, V, 2, 3)
    image_size: torch.Tensor  # (B, V, 2)
    gt_betas: torch.Tensor  # (B, 10)
    gt_body_pose: torch.Tensor  # (B, 23, 3, 3)
    gt_global_orient: torch.Tensor  # (B, V, 3, 3)
    gt_joints3d: torch.Tensor  # (B, V, 17, 3)
    gt_joints2d: torch.Tensor  # (B, V, 17, 2)
    joints_vis: torch.Tensor  # (B, V, 17), zero on padded views
    has_smpl: torch.Tensor  # (B,) bool
    has_joints3d: torch.Tensor  # (B,) bool

    def to(self, device: torch.device | str) -> "MultiViewBatch":
        """A copy with every tensor on `device`."""
        return MultiViewBatch(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    @property
    def batch_size(self) -> int:
        return int(self.images.shape[0])


_PER_VIEW = ("images", "boxes", "crop_matrix", "image_size", "gt_global_orient", "gt_joints3d",
             "gt_joints2d", "joints_vis")


def collate_multiview(samples: list[MultiViewSample]) -> MultiViewBatch:
    """Pad per-view tensors to the largest view count and stack; build ``view_mask``."""
    if not samples:
        raise ValueError("collate_multiview needs at least one sample")
    v_max = max(s.num_views for s in samples)
    out: dict[str, torch.Tensor] = {}
    for f in fields(MultiViewSample):
        values = [getattr(s, f.name) for s in samples]
        if f.name in _PER_VIEW:
            padded = []
            for x in values:
                pad = x.new_zeros((v_max - x.shape[0], *x.shape[1:]))
                padded.append(torch.cat([x, pad], dim=0))
            out[f.name] = torch.stack(padded)  # (B, V, ...)
        else:
            out[f.name] = torch.stack(values)
    counts = torch.tensor([s.num_views for s in samples])
    out["view_mask"] = torch.arange(v_max)[None, :] < counts[:, None]  # (B, V)
    return MultiViewBatch(**out)


def select_views(sample: MultiViewSample, views: Sequence[int]) -> MultiViewSample:
    """The sample restricted to `views` (indices into its views), in that order."""
    idx = torch.as_tensor(list(views), dtype=torch.long)
    values = {f.name: getattr(sample, f.name) for f in fields(sample)}
    for name in _PER_VIEW:
        values[name] = values[name].index_select(0, idx)
    return MultiViewSample(**values)


class RandomViews(Dataset[MultiViewSample]):
    """Each sample with a random subset of its views: the paper's random-view training.

    Sample ``i`` in epoch ``e`` keeps ``k ~ U{min_views .. min(max_views, V_i)}`` of its
    ``V_i`` views, a random subset in ascending view order (the official commented-out
    random-view code: ``random.sample(range(1, 5), 1)``, then a sorted subset), drawn from
    ``default_rng([seed, e, i])``: the same in every DataLoader worker and on every rerun.
    Datasets with ``num_views(i)`` and ``load_views(i, views)`` (`SyntheticMultiView`)
    decode only the kept views; others are loaded whole and cut with `select_views`.
    The trainer plans whole steps instead (`model.training.sampling`).

    Args:
        dataset: yields `MultiViewSample`s.
        min_views: fewest views kept (capped by the views a sample has).
        max_views: most views kept.
        seed: seeds the draws.
    """

    def __init__(self, dataset: Any, min_views: int = 1, max_views: int = 4, seed: int = 0
                 ) -> None:
        if not 1 <= min_views <= max_views:
            raise ValueError(f"need 1 <= min_views <= max_views, got {min_views}, {max_views}")
        self.dataset = dataset
        self.min_views = min_views
        self.max_views = max_views
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Draw new view subsets (call once per epoch, before iterating)."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.dataset)

    def views_for(self, index: int) -> list[int]:
        """The views sample `index` keeps this epoch."""
        counter = getattr(self.dataset, "num_views", None)
        available = int(counter(index)) if counter else self.dataset[index].num_views
        high = min(self.max_views, available)
        low = min(self.min_views, high)
        rng = np.random.default_rng([self.seed, self.epoch, index])
        count = int(rng.integers(low, high + 1))
        return sorted(int(v) for v in rng.choice(available, size=count, replace=False))

    def __getitem__(self, index: int) -> MultiViewSample:
        views = self.views_for(index)
        loader = getattr(self.dataset, "load_views", None)
        if loader is not None:
            sample: MultiViewSample = loader(index, views)
            return sample
        return select_views(self.dataset[index], views)
