"""The last two steps of `Predictor.run`: pose the body with the estimate in every view
(`pose` -> `PosedBatch`), and read each request's `Reconstruction` out of its rows (`unpack`).

Post-processing runs in float64 on the CPU (cheap, and exact enough to compare batches);
only the body model runs on the Predictor's device, in float32, whatever the precision of the
network. Frames and units: `model.inference.predictor`; the cameras: `model.inference.cameras`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from model.geometry.camera import project_to_crop, weak_cam_to_translation
from model.geometry.rotation import matrix_to_axis_angle
from model.inference.batch import BatchEstimate, PosedBatch, RefinedEstimate
from model.inference.cameras import CropFrames, crop_intrinsics
from model.inference.outputs import CameraEstimate, Reconstruction, ViewReconstruction
from model.inference.prepared import PreparedRequest


def pose(body: nn.Module, device: torch.device, estimate: BatchEstimate,
         frames: CropFrames) -> PosedBatch:
    """The body of `estimate` posed in the body frame and seen by each view's cameras.

    Args:
        body: the body model (`model.body.smpl.SMPL`) on `device`.
        device: where the body model runs.
        estimate: (B, ...) float64 CPU, as `BatchEstimate`.
        frames: the views' crops (B, V), for the full-image camera and the 2D keypoints.
    """
    b = int(estimate.betas.shape[0])
    rot = estimate.global_orient  # (B, V, 3, 3)
    crop_t = weak_cam_to_translation(estimate.cam)  # (B, V, 3)
    eye = torch.eye(3, device=device).expand(b, 3, 3)
    dtype = torch.float32
    out = body(betas=estimate.betas.to(device, dtype),
               body_pose=estimate.body_pose.to(device, dtype), global_orient=eye)
    # axis-angle for the whole batch at once (per request it cost more than the forward)
    rot_aa = matrix_to_axis_angle(rot)  # (B, V, 3)
    pose_aa = matrix_to_axis_angle(estimate.body_pose)  # (B, 23, 3)
    joints = out.h36m_joints.double().cpu()  # (B, 17, 3) body frame
    root = out.joints[:, 0].double().cpu()  # (B, 3)
    # The view's posed joints without translation: R (X - J0) + J0.
    posed = (joints - root[:, None])[:, None] @ rot.transpose(-1, -2) + root[:, None, None]
    norm_2d = project_to_crop(posed, crop_t)  # (B, V, 17, 2), px/256 - 0.5
    keypoints = frames.center[:, :, None] + frames.size[..., None, None] * norm_2d  # full px
    full_t = frames.to_full(estimate.cam, frames.focal)  # (B, V, 3)
    root_shift = root[:, None] - (rot @ root[:, None, :, None])[..., 0]  # J0 - R J0
    return PosedBatch(
        vertices=out.vertices.float().cpu().numpy(), joints=joints, root=root,
        body_pose_aa=pose_aa, global_orient_aa=rot_aa, posed=posed, root_shift=root_shift,
        crop_t=crop_t, full_t=full_t, keypoints_2d=keypoints)


def unpack(
    requests: Sequence[PreparedRequest], refined: RefinedEstimate, posed: PosedBatch,
    frames: CropFrames, faces: np.ndarray,
) -> list[Reconstruction]:
    """Each request's `Reconstruction`, read out of its rows of the batch.

    Args:
        requests: the B prepared requests, in the batch's order.
        refined: the final estimate and, per request, its refinement report.
        posed: that estimate's body and cameras (`pose`).
        frames: the views' crops.
        faces: (F, 3) int64, the body's triangles.
    """
    est = refined.estimate
    k_full = frames.full_intrinsics()  # (B, V, 3, 3)
    k_crop_full = frames.crop_intrinsics_full_image()  # (B, V, 3, 3)
    k_crop = crop_intrinsics().numpy()
    results = []
    for i, req in enumerate(requests):
        views = []
        for j, view in enumerate(req.views):
            crop_t, full_t, shift = posed.crop_t[i, j], posed.full_t[i, j], posed.root_shift[i, j]
            views.append(ViewReconstruction(
                image_size=view.image_size,
                box=view.box,
                box_source=view.box_source,
                crop_box=view.transform.box_xyxy,
                global_orient=est.global_orient[i, j].numpy(),
                global_orient_aa=posed.global_orient_aa[i, j].numpy(),
                weak_cam=est.cam[i, j].numpy(),
                crop_camera=CameraEstimate(crop_t.numpy(), k_crop, (crop_t + shift).numpy()),
                crop_intrinsics_full_image=k_crop_full[i, j].numpy(),
                full_image_camera=CameraEstimate(full_t.numpy(), k_full[i, j].numpy(),
                                                 (full_t + shift).numpy()),
                keypoints_2d=posed.keypoints_2d[i, j].numpy(),
                joints_3d=(posed.posed[i, j] + full_t).numpy(),
                detected_keypoints=view.keypoints,
                truncated=view.truncated,
                people_detected=view.people_detected,
            ))
        results.append(Reconstruction(
            betas=est.betas[i].numpy(),
            body_pose=est.body_pose[i].numpy(),
            body_pose_aa=posed.body_pose_aa[i].numpy(),
            vertices=posed.vertices[i],
            faces=faces,
            joints_3d=posed.joints[i].numpy(),
            root_joint=posed.root[i].numpy(),
            views=views,
            refinement=refined.reports[i],
            network_estimate=refined.network[i],
        ))
    return results
