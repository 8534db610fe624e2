"""Keypoint refinement inside the Predictor: BlazePose's points become the refiner's targets,
and its result goes back into the network's terms.

`KeypointStage` maps each view's 33 BlazePose points (`ViewKeypoints`) to the K points the
joint map covers (`model.keypoints.joint_map`: a vertex regressor fitted on the default body;
for another body, such as a user's SMPL file, the points that name a joint use that joint of
the body's own ``J_regressor``), with confidence = visibility x presence (which decides the
confident points) and the joint map's per-point weight (how precisely BlazePose places the
point, which weighs them),
and runs `model.refine.KeypointRefiner` on the requests that asked for it. The refined
full-image cameras are turned back into each view's weak-perspective crop camera
(`cam_full_to_crop`), so the read-out of the Predictor serves both estimates alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch

from model.body.smpl import SMPL
from model.geometry.camera import cam_crop_to_full, cam_full_to_crop
from model.geometry.rotation import matrix_to_axis_angle
from model.inference.outputs import NetworkEstimate, RefinementReport, ViewRefinement
from model.inference.prepared import PreparedRequest

if TYPE_CHECKING:
    from model.refine import Refinement


def not_refined(reason: str, num_views: int) -> RefinementReport:
    """The report of a request that was not refined at all."""
    views = tuple(ViewRefinement(False, reason, 0, None, None) for _ in range(num_views))
    return RefinementReport(False, reason, 0, 0.0, views)


class KeypointStage:
    """The refiner with the targets of the body it fits.

    Args:
        body: the Predictor's body model, on any device (the fit runs in float64 on the CPU).
        iterations: Levenberg-Marquardt steps (`model.refine.RefineConfig.iterations`).
    """

    def __init__(self, body: SMPL, iterations: int | None = None) -> None:
        from model.keypoints.joint_map import JointMapError, load_joint_map
        from model.refine import KeypointRefiner, RefineConfig

        num_vertices = int(body.v_template.shape[0])
        try:
            jm = load_joint_map(num_vertices=num_vertices)
            indices, regressor, weights = list(jm.indices), jm.regressor, jm.weights
        except JointMapError:  # another body: the points that name one of its joints
            jm = load_joint_map()
            named = (jm.smpl_joints >= 0).nonzero().flatten()
            indices = [jm.indices[int(k)] for k in named]
            j_regressor = body.J_regressor.detach().to("cpu", torch.float32)
            regressor = j_regressor[jm.smpl_joints[named]]
            weights = jm.weights[named]
        self.indices = torch.tensor(indices, dtype=torch.long)
        config = RefineConfig() if iterations is None else RefineConfig(iterations=iterations)
        self.refiner = KeypointRefiner(body, regressor, config,
                                       point_weights=weights.to(torch.float64))

    def targets(self, requests: Sequence[PreparedRequest], v_max: int
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, V, K, 2) points in full-image pixels and (B, V, K) confidences (0: none)."""
        k = len(self.indices)
        points = torch.zeros(len(requests), v_max, k, 2, dtype=torch.float64)
        confidence = torch.zeros(len(requests), v_max, k, dtype=torch.float64)
        for i, req in enumerate(requests):
            for j, view in enumerate(req.views):
                seen = view.keypoints
                if seen is None:
                    continue
                idx = self.indices.numpy()
                points[i, j] = torch.from_numpy(seen.points[idx])
                confidence[i, j] = torch.from_numpy(seen.visibility[idx] * seen.presence[idx])
        return points, confidence

    def refine(self, requests: Sequence[PreparedRequest], betas: torch.Tensor,
               body_pose: torch.Tensor, global_orient: torch.Tensor, full_t: torch.Tensor,
               focal: torch.Tensor, image_size: torch.Tensor, box_size: torch.Tensor,
               view_mask: torch.Tensor) -> tuple[Refinement, list[RefinementReport]]:
        """Refine these requests (all asked for it); shapes as `KeypointRefiner.refine`."""
        points, confidence = self.targets(requests, int(view_mask.shape[1]))
        out = self.refiner.refine(
            betas, body_pose, global_orient, full_t, focal, image_size / 2.0, view_mask,
            points.to(betas), confidence.to(betas), box_size)
        reports = []
        for i, req in enumerate(requests):
            views = []
            for j, view in enumerate(req.views):
                before, after = float(out.error_before_px[i, j]), float(out.error_after_px[i, j])
                reason = out.reasons[i][j] if view.keypoints is not None else "no_keypoints"
                views.append(ViewRefinement(
                    bool(out.view_applied[i, j]), reason, int(out.num_keypoints[i, j]),
                    None if np.isnan(before) else before, None if np.isnan(after) else after))
            applied = bool(out.body_applied[i]) or any(v.applied for v in views)
            reason = "refined" if applied else _request_reason(views)
            time_ms = float(out.time_ms)
            reports.append(RefinementReport(applied, reason, out.iterations, time_ms,
                                            tuple(views)))
        return out, reports


def _request_reason(views: Sequence[ViewRefinement]) -> str:
    reasons = {v.reason for v in views}
    if reasons <= {"too_few_keypoints", "no_keypoints"}:
        return "too_few_keypoints"
    return "not_improved"


def refine_in_place(
    stage: KeypointStage | None, requests: Sequence[PreparedRequest], betas: torch.Tensor,
    pose: torch.Tensor, rot: torch.Tensor, cam: torch.Tensor, centers: torch.Tensor,
    sizes: torch.Tensor, image_size: torch.Tensor, focal: torch.Tensor, view_mask: torch.Tensor,
) -> list[tuple[RefinementReport, NetworkEstimate] | None]:
    """Refine the requests that asked for it, in place (betas (B, 10), pose (B, 23, 3, 3),
    rot (B, V, 3, 3), cam (B, V, 3) weak-perspective; float64 CPU as in `Predictor.run`).

    Returns per request its report and the network's own estimate (its full-image
    translation with the Predictor's focal `focal`), or None where refinement was not asked.
    """
    wanted = [i for i, r in enumerate(requests) if r.refine]
    results: list[tuple[RefinementReport, NetworkEstimate] | None] = [None] * len(requests)
    if not wanted:
        return results
    full_t = cam_crop_to_full(cam, centers, sizes, image_size, focal)  # (B, V, 3)
    # The fit runs through a camera of ordinary field of view (focal = the image diagonal):
    # CLIFF's focal is 13-33x longer than the renders' cameras and flattens the body, which
    # pushes perspective into the pose (4 views, gt keypoints: 41.5 mm against 33.6 mm,
    # bench/results/refinement.md). The result goes back through the crop camera.
    fit_focal = image_size.norm(dim=-1)  # (B, V)
    fit_t = cam_crop_to_full(cam, centers, sizes, image_size, fit_focal)  # (B, V, 3)
    networks = []
    for i in wanted:
        n = requests[i].num_views
        networks.append(NetworkEstimate(
            betas[i].numpy().copy(), matrix_to_axis_angle(pose[i]).numpy(),
            matrix_to_axis_angle(rot[i, :n]).numpy(), full_t[i, :n].numpy().copy()))
        results[i] = (not_refined("no_keypoint_model", n), networks[-1])
    if stage is None:
        return results
    idx = torch.tensor(wanted)
    out, reports = stage.refine(
        [requests[i] for i in wanted], betas[idx], pose[idx], rot[idx], fit_t[idx],
        fit_focal[idx], image_size[idx], sizes[idx], view_mask[idx])
    for n, i in enumerate(wanted):
        results[i] = (reports[n], networks[n])
        if reports[n].applied:
            betas[i], pose[i], rot[i] = out.betas[n], out.body_pose[n], out.global_orient[n]
            cam[i] = cam_full_to_crop(out.translation[n], centers[i], sizes[i],
                                      image_size[i], fit_focal[i])
    return results
