"""Samples with different view counts -> padded batches with a view mask.

Every dataset (synthetic and real) yields `MultiViewSample`s; `collate_multiview` pads them to
the largest view count in the batch. Past this point view counts travel only as ``view_mask``.
"""

from dataclasses import dataclass, fields

import torch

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
