"""A batch between the Predictor's steps (`Predictor.run`), each a frozen dataclass: the
packed input (`pack` -> `PackedBatch`), the network's estimate (`BatchEstimate`), the refined
one with its reports (`RefinedEstimate`) and the body posed in every view (`PosedBatch`).

Requests of any view counts are padded to the largest with a view mask; every request's
result is read back out of its own rows, so it does not depend on the requests beside it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from model.inference.cameras import CropFrames
from model.inference.outputs import NetworkEstimate, RefinementReport
from model.inference.prepared import PreparedRequest


@dataclass(frozen=True)
class PackedBatch:
    """Prepared requests padded to V views: what the network reads, and each view's crop."""

    images: torch.Tensor  # (B, V, 3, S, S) float32, ImageNet-normalised; zeros at padded views
    view_mask: torch.Tensor  # (B, V) bool, True for the real views; CPU
    frames: CropFrames  # where each view's crop lies in its image, float64, CPU


@dataclass(frozen=True)
class BatchEstimate:
    """The body and cameras of a batch: the network's, or the refined; float64 on the CPU."""

    betas: torch.Tensor  # (B, 10)
    body_pose: torch.Tensor  # (B, 23, 3, 3) parent-relative rotations
    global_orient: torch.Tensor  # (B, V, 3, 3) root orientation in each view's camera
    cam: torch.Tensor  # (B, V, 3) weak-perspective (s, tx, ty) of each view's crop
    # (B, V) mm each view's single-view body against the fused one (`model.inference.
    # disagreement`), for the refinement's consistency check; None: not computed
    disagreement_mm: torch.Tensor | None = None


@dataclass(frozen=True)
class RefinedEstimate:
    """The estimate after refinement (the network's where nothing changed), per request."""

    estimate: BatchEstimate
    reports: tuple[RefinementReport | None, ...]  # per request; None: not asked for
    network: tuple[NetworkEstimate | None, ...]  # the network's own, where refinement was asked


@dataclass(frozen=True)
class PosedBatch:
    """The body posed with an estimate and seen by every view's cameras; float64, CPU."""

    vertices: np.ndarray  # (B, M, 3) float32, body frame (global_orient = I), metres
    joints: torch.Tensor  # (B, 17, 3) H36M joints, body frame, metres
    root: torch.Tensor  # (B, 3) SMPL joint 0, body frame, metres
    body_pose_aa: torch.Tensor  # (B, 23, 3) axis-angle, radians
    global_orient_aa: torch.Tensor  # (B, V, 3) axis-angle, radians
    posed: torch.Tensor  # (B, V, 17, 3) joints turned into each view: R (X - J0) + J0
    root_shift: torch.Tensor  # (B, V, 3) J0 - R J0: cam_t + root_shift = body-to-camera t
    crop_t: torch.Tensor  # (B, V, 3) cam_t of the crop camera, metres
    full_t: torch.Tensor  # (B, V, 3) cam_t of the full-image camera, metres
    keypoints_2d: torch.Tensor  # (B, V, 17, 2) through the crop camera, full-image pixels


def pack(requests: Sequence[PreparedRequest], input_size: int) -> PackedBatch:
    """Pad `requests` (at least one) to the largest view count; view_mask's row-major order
    is the order of their views.

    Args:
        requests: B prepared requests, each with (3, S, S) crops, S = `input_size`.
        input_size: the network's crop side S, pixels.
    """
    b = len(requests)
    v_max = max(r.num_views for r in requests)
    s = input_size
    view_mask = torch.zeros(b, v_max, dtype=torch.bool)
    for i, req in enumerate(requests):
        view_mask[i, :req.num_views] = True
    real = [view for req in requests for view in req.views]  # view_mask's row-major order
    images = torch.zeros(b, v_max, 3, s, s)
    images[view_mask] = torch.stack([view.crop for view in real])
    centers = torch.zeros(b, v_max, 2, dtype=torch.float64)
    centers[view_mask] = torch.tensor([view.transform.center for view in real],
                                      dtype=torch.float64)
    sizes = torch.ones(b, v_max, dtype=torch.float64)
    sizes[view_mask] = torch.tensor([view.transform.size for view in real], dtype=torch.float64)
    image_size = torch.ones(b, v_max, 2, dtype=torch.float64)
    image_size[view_mask] = torch.tensor([view.image_size for view in real],
                                         dtype=torch.float64)
    return PackedBatch(images, view_mask, CropFrames.of(centers, sizes, image_size))
