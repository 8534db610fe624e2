"""How far each view's own single-view body is from the body all views give together.

The network decodes every view alone (its features, the head on that one view's tokens) and
the H36M-17 joints of that single-view body are compared with the fused body's after the best
similarity (PA-MPJPE, mm). A view of another person gives a body of its own: the refinement's
consistency check (`model.refine.consistency`) takes it as evidence beside the keypoints'
residuals, evidence that BlazePose's mistakes do not share (bench/results/consistency.md).
The backbone runs once; the extra cost is one head pass per view.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

import torch

from model.geometry.procrustes import procrustes_align

if TYPE_CHECKING:
    from model.body.smpl import SMPL
    from model.networks.uhmr import UHMR, UHMROutput


def forward_with_disagreement(network: torch.nn.Module, images: torch.Tensor,
                              view_mask: torch.Tensor, body: torch.nn.Module
                              ) -> tuple[UHMROutput, torch.Tensor]:
    """The network's output on a batch and each view's disagreement with it.

    Args:
        network: the U-HMR network (`model.networks.uhmr.UHMR`).
        images: (B, V, 3, S, S) ImageNet-normalised crops; view_mask: (B, V) bool.
        body: the body model the estimates are posed with (`model.body.smpl.SMPL`).

    Returns:
        The output of ``network(images, view_mask)`` and (B, V) float64 the PA-MPJPE (mm,
        CPU) of each view's single-view body against the fused one; NaN at padded views, and
        everywhere for a head built for one view count (ablations (a), (b)), which cannot
        read a view alone.
    """
    net, smpl = cast("UHMR", network), cast("SMPL", body)
    features = net.features(images, view_mask)  # (B, V, C, h, w)
    fused = net.decode(features, view_mask)
    b, v = view_mask.shape
    if net.config.num_views != 0:  # a fixed view count: no single-view reading
        return fused, torch.full((b, v), float("nan"), dtype=torch.float64)
    real = view_mask.nonzero(as_tuple=True)  # (N,), (N,)
    ones = torch.ones(real[0].shape[0], 1, dtype=torch.bool, device=view_mask.device)
    single = net.decode(features[real][:, None], ones)  # N requests of one view
    eye = torch.eye(3, device=images.device, dtype=torch.float32)
    # every real view's own body and its request's fused body, posed in one pass of the joints
    betas = torch.cat([single.betas, fused.betas]).float()  # (N + B, 10)
    pose = torch.cat([single.body_pose, fused.body_pose]).float()  # (N + B, 23, 3, 3)
    with torch.autocast(images.device.type, enabled=False):  # the bodies in float32 always
        joints = smpl.joints(betas, pose, eye.expand(betas.shape[0], 3, 3)).h36m_joints.double()
    n = real[0].shape[0]
    own, together = joints[:n], joints[n:][real[0]]  # (N, 17, 3) each
    aligned = procrustes_align(own, together)
    error_mm = 1000.0 * (aligned - together).norm(dim=-1).mean(dim=-1)  # (N,)
    out = torch.full((b, v), float("nan"), dtype=torch.float64)
    out[real[0].cpu(), real[1].cpu()] = error_mm.cpu()
    return fused, out
