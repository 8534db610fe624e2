"""The U-HMR training losses (paper Sec. 3.4; official reductions, reference §5).

    L = w3D L3D + w2D L2D + w_go L_go + w_pose L_pose + w_betas L_betas + w_adv L_adv

Every term is a mean over the real view-instances of the batch (U-HMR's ``.mean()``, where
HMR2.0 sums), with padded views and missing ground truth masked out but still counted in the
denominator, as the official code does with zero confidences:

- L3D: L1 on the pelvis-centred H36M-17 joints in each view's camera frame, metres, summed over
  joints and xyz per view-instance, weighted by ``joints_vis * has_joints3d``.
- L2D: L1 on the joints projected with that view's ``cam_t`` into normalised crop coordinates
  (px / 256 - 0.5), summed over joints and xy, weighted by ``joints_vis``.
- L_go, L_pose, L_betas: MSE over the rotation-matrix entries of each view's root orientation,
  of the shared body pose (tiled per view, as the official code tiles it), and of the betas,
  weighted by ``has_smpl``.
- L_adv: the LSGAN generator term of the HMR prior, ``sum_k (D_k(theta, beta) - 1)^2`` per
  sample, mean over samples (`model.discriminator`).
"""

from dataclasses import dataclass
from typing import Protocol

import torch

from model.config import LossConfig
from model.data.collate import MultiViewBatch
from model.geometry.camera import project_to_crop


class _Body(Protocol):
    """What the losses need of a body model (`model.body.smpl.SMPL`)."""

    def joints(
        self, betas: torch.Tensor, body_pose: torch.Tensor, global_orient: torch.Tensor
    ) -> "_BodyJoints": ...


class _BodyJoints(Protocol):
    @property
    def h36m_joints(self) -> torch.Tensor: ...  # (N, 17, 3)


class _Prediction(Protocol):
    """What the losses need of a network output (`model.networks.uhmr.UHMROutput`)."""

    body_pose: torch.Tensor  # (B, 23, 3, 3)
    betas: torch.Tensor  # (B, 10)
    global_orient: torch.Tensor  # (B, V, 3, 3)
    cam_t: torch.Tensor  # (B, V, 3)


class _Critic(Protocol):
    def __call__(self, body_pose: torch.Tensor, betas: torch.Tensor) -> torch.Tensor: ...


@dataclass
class ViewJoints:
    """The prediction posed once per real view. Padded views hold zeros."""

    joints3d: torch.Tensor  # (B, V, 17, 3) model coordinates rotated into the view, metres
    joints2d: torch.Tensor  # (B, V, 17, 2) normalised crop coordinates


@dataclass
class LossOutput:
    """The weighted total for ``backward`` and the unweighted terms for the log."""

    total: torch.Tensor  # () weighted sum
    terms: dict[str, torch.Tensor]  # unweighted, detached
    joints: ViewJoints  # the posed prediction the keypoint terms compared

    def log(self) -> dict[str, float]:
        """The loss log: one dict of floats (``loss`` is the weighted total)."""
        out = {"loss": float(self.total.detach())}
        out.update({name: float(value) for name, value in self.terms.items()})
        return out


def pose_views(
    body: _Body,
    body_pose: torch.Tensor,
    betas: torch.Tensor,
    global_orient: torch.Tensor,
    cam_t: torch.Tensor,
    view_mask: torch.Tensor,
) -> ViewJoints:
    """Pose the body once per real view and project it into that view's crop.

    Args:
        body: the body model; called with ``transl=None`` (model coordinates).
        body_pose: (B, 23, 3, 3) shared across views.
        betas: (B, 10) shared across views.
        global_orient: (B, V, 3, 3) root orientation in each view's camera frame.
        cam_t: (B, V, 3) camera translation of each view, metres.
        view_mask: (B, V) bool, True for real views.

    Returns:
        `ViewJoints`; entries at padded views are zero.
    """
    b, v = view_mask.shape
    idx = view_mask.nonzero(as_tuple=True)  # (N,), (N,) real view-instances
    # joints only: skins just the vertices the regressors read (8x cheaper than the mesh)
    posed = body.joints(betas[idx[0]], body_pose[idx[0]], global_orient[idx])
    joints = posed.h36m_joints  # (N, 17, 3)
    j = joints.shape[-2]
    joints2d = project_to_crop(joints, cam_t[idx])  # (N, 17, 2)
    return ViewJoints(
        joints3d=joints.new_zeros(b, v, j, 3).index_put(idx, joints),
        joints2d=joints.new_zeros(b, v, j, 2).index_put(idx, joints2d),
    )


def keypoint_3d_loss(
    pred: torch.Tensor, gt: torch.Tensor, weight: torch.Tensor, num_views: torch.Tensor
) -> torch.Tensor:
    """L1 on pelvis-centred joints (pelvis = joint 0).

    Args:
        pred, gt: (B, V, J, 3) metres.
        weight: (B, V, J) per-joint weight, zero where ground truth is missing or padded.
        num_views: () number of real view-instances (the mean's denominator).
    """
    pred = pred - pred[..., :1, :]
    gt = gt - gt[..., :1, :]
    err = (pred - gt).abs().sum(dim=-1) * weight  # (B, V, J)
    return err.sum() / num_views.clamp(min=1)


def keypoint_2d_loss(
    pred: torch.Tensor, gt: torch.Tensor, weight: torch.Tensor, num_views: torch.Tensor
) -> torch.Tensor:
    """L1 on normalised crop coordinates; pred, gt (B, V, J, 2), weight (B, V, J)."""
    err = (pred - gt).abs().sum(dim=-1) * weight  # (B, V, J)
    return err.sum() / num_views.clamp(min=1)


def parameter_loss(
    pred: torch.Tensor, gt: torch.Tensor, weight: torch.Tensor, num_views: torch.Tensor
) -> torch.Tensor:
    """MSE averaged over every element of every real view-instance.

    Args:
        pred, gt: (B, ...) or (B, V, ...) parameters.
        weight: broadcastable to the leading dims of `pred`: the number of views that carry
            this term for each sample (or view), zero where ``has_smpl`` is false or padded.
        num_views: () number of real view-instances.
    """
    per_item = pred.shape[weight.dim():].numel()
    sq = (pred - gt).square().flatten(weight.dim()).sum(dim=-1)  # leading dims of weight
    return (sq * weight).sum() / (num_views.clamp(min=1) * per_item)


def adversarial_generator_loss(critic: _Critic, body_pose: torch.Tensor,
                               betas: torch.Tensor) -> torch.Tensor:
    """LSGAN generator term: ``sum_k (D_k - 1)^2`` per sample, mean over the B samples.

    Args:
        critic: the discriminator, (B, 23, 3, 3), (B, 10) -> (B, 25).
        body_pose: (B, 23, 3, 3) predicted.
        betas: (B, 10) predicted.
    """
    scores = critic(body_pose, betas)  # (B, 25)
    return (scores - 1.0).square().sum() / scores.shape[0]


def compute_losses(
    pred: _Prediction,
    batch: MultiViewBatch,
    body: _Body,
    config: LossConfig,
    critic: _Critic | None = None,
) -> LossOutput:
    """All generator losses of one batch.

    Args:
        pred: the network output for ``batch.images`` / ``batch.view_mask``.
        batch: the padded ground truth.
        body: the body model that turns parameters into H36M-17 joints.
        config: the loss weights.
        critic: the discriminator; required when ``config.adversarial > 0``.

    Returns:
        `LossOutput` with terms ``keypoints_3d``, ``keypoints_2d``, ``global_orient``,
        ``body_pose``, ``betas`` and, when the prior is on, ``adversarial``.
    """
    mask = batch.view_mask.to(pred.cam_t.dtype)  # (B, V)
    num_views = mask.sum()
    joints = pose_views(body, pred.body_pose, pred.betas, pred.global_orient, pred.cam_t,
                        batch.view_mask)
    vis = batch.joints_vis * mask[..., None]  # (B, V, J)
    has_3d = batch.has_joints3d.to(mask.dtype)[:, None, None]
    has_smpl = batch.has_smpl.to(mask.dtype)  # (B,)
    views_per_sample = mask.sum(dim=1)  # (B,)

    terms = {
        "keypoints_3d": keypoint_3d_loss(joints.joints3d, batch.gt_joints3d, vis * has_3d,
                                         num_views),
        "keypoints_2d": keypoint_2d_loss(joints.joints2d, batch.gt_joints2d, vis, num_views),
        "global_orient": parameter_loss(pred.global_orient, batch.gt_global_orient,
                                        mask * has_smpl[:, None], num_views),
        "body_pose": parameter_loss(pred.body_pose, batch.gt_body_pose,
                                    views_per_sample * has_smpl, num_views),
        "betas": parameter_loss(pred.betas, batch.gt_betas, views_per_sample * has_smpl,
                                num_views),
    }
    if config.adversarial > 0:
        if critic is None:
            raise ValueError("LossConfig.adversarial > 0 needs a discriminator")
        terms["adversarial"] = adversarial_generator_loss(critic, pred.body_pose, pred.betas)
    weights = {
        "keypoints_3d": config.keypoints_3d,
        "keypoints_2d": config.keypoints_2d,
        "global_orient": config.global_orient,
        "body_pose": config.body_pose,
        "betas": config.betas,
        "adversarial": config.adversarial,
    }
    total = sum((weights[name] * value for name, value in terms.items()),
                start=pred.cam_t.new_zeros(()))
    return LossOutput(total=total, terms={k: v.detach() for k, v in terms.items()}, joints=joints)
