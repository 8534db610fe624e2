"""Keypoint refinement inside the Predictor: BlazePose's points become the refiner's targets,
and its result goes back into the network's terms.

`KeypointStage` maps each view's 33 BlazePose points (`ViewKeypoints`) to the K points the
joint map covers (`model.keypoints.joint_map`: a vertex regressor fitted on the default body;
for another body, such as a user's SMPL file, the points that name a joint use that joint of
the body's own ``J_regressor``), with confidence = visibility x presence (which decides the
confident points) and the joint map's per-point weight (how precisely BlazePose places the
point, which weighs them),
starts the legs below the frame that no confident keypoint sees from the pose prior's mean
(`KeypointStage.unseen_legs_completed`), and runs `model.refine.KeypointRefiner` on the
requests that asked for it (`refine`, the
refine step of `Predictor.run` and of `uhmr eval --refine detector`). The fit runs through the
full-image camera of `CropFrames.fit_focal`; its cameras are turned back into each view's
weak-perspective crop camera (`CropFrames.to_crop`), so the read-out of the Predictor serves
both estimates alike. Nothing is changed in place: `refine` returns a new estimate.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch

from model.body.smpl import SMPL
from model.geometry.rotation import matrix_to_axis_angle
from model.inference.batch import BatchEstimate, RefinedEstimate
from model.inference.cameras import CropFrames
from model.inference.choices import RefineReason
from model.inference.outputs import NetworkEstimate, RefinementReport, ViewRefinement
from model.inference.prepared import PreparedRequest

if TYPE_CHECKING:
    from model.refine import RefineConfig, Refinement


# BlazePose points whose side goes together: the arms (with the shoulders), the legs (with
# the hips), the face; the nose and mouth have no side to swap
_SIDE_GROUPS = (("shoulder", "elbow", "wrist", "pinky", "index", "thumb"),
                ("hip", "knee", "ankle", "heel", "foot_index"),
                ("eye_inner", "eye", "eye_outer", "ear"))


_BELOW_KNEE = ("ankle", "heel", "foot_index")  # BlazePose points an ankle's rotation moves


# The bones of the weak 3D term (`model.refine.world`): pairs of BlazePose points, each side's
_WORLD_BONES = tuple(
    (f"{side}_{a}", f"{side}_{b}") for side in ("left", "right")
    for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"),
                 ("hip", "shoulder"), ("ankle", "foot_index"))
) + (("left_shoulder", "right_shoulder"), ("left_hip", "right_hip"))


def world_bones(indices: Sequence[int]) -> tuple[torch.Tensor, torch.Tensor]:
    """(M, 2) the rows of the `_WORLD_BONES` whose two BlazePose points are among `indices`,
    and (M,) bool the torso's (hip to shoulder), for `model.refine.KeypointRefiner`."""
    from model.keypoints.joint_map import BLAZEPOSE_NAMES

    rows = {BLAZEPOSE_NAMES[int(p)]: r for r, p in enumerate(indices)}
    bones = [(a, b) for a, b in _WORLD_BONES if a in rows and b in rows]
    pairs = torch.tensor([(rows[a], rows[b]) for a, b in bones], dtype=torch.int64)
    torso = torch.tensor([a.endswith("hip") and b.endswith("shoulder") for a, b in bones])
    return pairs.reshape(-1, 2), torso


def detector_refine_config() -> RefineConfig:
    """The fit's settings for BlazePose's keypoints (measured in `bench/results/refinement.md`,
    "Detector keypoints: the levers"): each view's left/right sides chosen by the other views'
    fit before the first step (requests of 2 or more fitted views), confidence squared in the
    weights, a final robust scale of 0.03 of the view's size, views the other views' body
    cannot explain left out of it (`RefinementReport` ``consistent``: the held-out residual
    against a threshold at 3 and at 4 or more fitted views, scaled by the view's single-view
    body's disagreement with the fused one and BlazePose's pose and person scores, a logistic
    fit that flags 2% of the views of one person on two render sets:
    `bench/results/consistency.md`), and BlazePose's points moved by their view's
    pitch-dependent shift (`model.keypoints.pitch_correction`)."""
    from model.refine import RefineConfig

    return RefineConfig(swap_at=(0,), swap_min_views=2, confidence_power=2.0, robust_scale=0.03,
                        consistency_thresholds=(0.145, 0.142),
                        consistency_disagreement=(1.23, 60.0), consistency_pose_score=(0.10, 1e-3),
                        consistency_detector_score=(0.51, 0.1), keypoint_correction=1.0)


def side_groups(indices: Sequence[int]) -> tuple[torch.Tensor, torch.Tensor]:
    """``(flip, groups)`` of the BlazePose points `indices` for `model.refine.KeypointRefiner`:
    the row of each point's left/right mirror (itself where the mirror is not among them) and
    its side group (`_SIDE_GROUPS`, -1: none)."""
    from model.keypoints.joint_map import BLAZEPOSE_FLIP, BLAZEPOSE_NAMES

    rows = {int(p): r for r, p in enumerate(indices)}
    flip = [rows.get(BLAZEPOSE_FLIP[int(p)], r) for r, p in enumerate(indices)]
    groups = []
    for p in indices:
        part = BLAZEPOSE_NAMES[int(p)].removeprefix("left_").removeprefix("right_")
        groups.append(next((g for g, names in enumerate(_SIDE_GROUPS) if part in names), -1))
    no_mirror = [r for r, m in enumerate(flip) if m == r]
    for r in no_mirror:
        groups[r] = -1
    return torch.tensor(flip, dtype=torch.int64), torch.tensor(groups, dtype=torch.int64)


def not_refined(reason: RefineReason, num_views: int) -> RefinementReport:
    """The report of a request that was not refined at all."""
    views = tuple(ViewRefinement(False, reason, 0, None, None) for _ in range(num_views))
    return RefinementReport(False, reason, 0, 0.0, views)


class KeypointStage:
    """The refiner with the targets of the body it fits.

    Args:
        body: the Predictor's body model, on any device (the fit runs in float64 on the CPU).
        iterations: Levenberg-Marquardt steps (`model.refine.RefineConfig.iterations`).
        config: every setting of the fit (default `RefineConfig()`); `iterations` overrides
            its own.
    """

    def __init__(self, body: SMPL, iterations: int | None = None,
                 config: RefineConfig | None = None, complete_legs: bool = True) -> None:
        from model.keypoints.joint_map import BLAZEPOSE_NAMES, JointMapError, load_joint_map
        from model.refine import KeypointRefiner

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
        config = config or detector_refine_config()
        self.correction = None
        if config.keypoint_correction and len(indices) == len(jm.indices):
            from model.keypoints.pitch_correction import load_pitch_correction

            self.correction = load_pitch_correction()
            if self.correction.indices != tuple(indices):
                raise ValueError("pitch_correction.npz does not cover the joint map's points")
        self.indices = torch.tensor(indices, dtype=torch.long)
        names = [BLAZEPOSE_NAMES[int(p)] for p in indices]
        # the rows of each side's knee and of its ankle and foot, for `complete_legs`
        self._leg_rows = {part: [[r for r, n in enumerate(names) if n in (
            f"{side}_{p}" for p in points)] for side in ("left", "right")]
            for part, points in (("knee", ("knee",)), ("ankle", _BELOW_KNEE))}
        self.complete_legs = complete_legs
        sides = side_groups(indices)
        if iterations is not None:
            config = dataclasses.replace(config, iterations=iterations)
        self.refiner = KeypointRefiner(body, regressor, config,
                                       point_weights=weights.to(torch.float64), sides=sides,
                                       world_pairs=world_bones(indices))

    def targets(self, requests: Sequence[PreparedRequest], v_max: int
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, V, K, 2) points in full-image pixels, (B, V, K) confidences (0: none) and
        (B, V, K, 3) the world landmarks, metres (NaN: none)."""
        k = len(self.indices)
        points = torch.zeros(len(requests), v_max, k, 2, dtype=torch.float64)
        confidence = torch.zeros(len(requests), v_max, k, dtype=torch.float64)
        world = torch.full((len(requests), v_max, k, 3), float("nan"), dtype=torch.float64)
        for i, req in enumerate(requests):
            for j, view in enumerate(req.views):
                seen = view.keypoints
                if seen is None:
                    continue
                idx = self.indices.numpy()
                points[i, j] = torch.from_numpy(seen.points[idx])
                confidence[i, j] = torch.from_numpy(seen.visibility[idx] * seen.presence[idx])
                if seen.world is not None:
                    world[i, j] = torch.from_numpy(np.asarray(seen.world, np.float64)[idx])
        return points, confidence, world

    def consistency_scale(self, requests: Sequence[PreparedRequest], view_mask: torch.Tensor,
                          disagreement_mm: torch.Tensor | None) -> torch.Tensor:
        """(B, V) each view's factor on its consistency threshold from its evidence
        (`model.refine.consistency.threshold_scale`): its single-view body's disagreement with
        the fused one and the keypoint model's pose and person scores (NaN where unknown: a
        given box has no person score)."""
        from model.refine.consistency import threshold_scale

        scores = torch.full((*view_mask.shape, 2), float("nan"), dtype=torch.float64)
        for i, req in enumerate(requests):
            for j, view in enumerate(req.views):
                if view.keypoints is not None:
                    found = view.keypoints.detector_score
                    scores[i, j] = torch.tensor([view.keypoints.score,
                                                 math.nan if found is None else found])
        apart = (torch.full(view_mask.shape, float("nan"), dtype=torch.float64)
                 if disagreement_mm is None else disagreement_mm.to(torch.float64))
        return threshold_scale(apart, scores[..., 0], scores[..., 1], self.refiner.config)

    def unseen_legs_completed(self, body_pose: torch.Tensor, points: torch.Tensor,
                              confidence: torch.Tensor, image_size: torch.Tensor,
                              view_mask: torch.Tensor) -> torch.Tensor:
        """The fit's start (B, 23, 3, 3) with each leg below the frame at the prior's mean
        (`model.refine.priors.complete_unseen_legs`): where no view's confident keypoint sees
        a knee (or an ankle, heel or toe) and some view puts it outside the image, the hip
        (the knee down) takes the mean. The network's legs below a close-up's frame are worse
        than the mean; a leg hidden inside the image keeps the network's
        (bench/results/truncation.md).

        Args:
            body_pose: (B, 23, 3, 3) the network's.
            points, confidence: `targets` (B, V, K, 2) full-image pixels, (B, V, K).
            image_size: (B, V, 2) width, height; view_mask: (B, V) bool real views.
        """
        from model.refine.priors import complete_unseen_legs

        real = view_mask[..., None]
        confident = (confidence >= self.refiner.config.min_confidence) & real
        size = image_size.to(points)[..., None, :]
        outside = ((points < 0) | (points > size)).any(dim=-1) & real  # (B, V, K)
        none = torch.zeros(len(points), dtype=torch.bool)
        unseen = {part: torch.stack([
            ~confident[..., r].flatten(1).any(dim=1) & outside[..., r].flatten(1).any(dim=1)
            if r else none for r in rows], dim=1) for part, rows in self._leg_rows.items()}
        return complete_unseen_legs(body_pose, unseen["knee"], unseen["ankle"])

    def refine(self, requests: Sequence[PreparedRequest], betas: torch.Tensor,
               body_pose: torch.Tensor, global_orient: torch.Tensor, full_t: torch.Tensor,
               focal: torch.Tensor, image_size: torch.Tensor, box_size: torch.Tensor,
               view_mask: torch.Tensor, disagreement_mm: torch.Tensor | None = None
               ) -> tuple[Refinement, list[RefinementReport]]:
        """Refine these requests (all asked for it); shapes as `KeypointRefiner.refine`,
        `disagreement_mm` (B, V) as `BatchEstimate`'s (None: unknown)."""
        points, confidence, world = self.targets(requests, int(view_mask.shape[1]))
        if self.complete_legs:  # judged on the points as BlazePose placed them
            body_pose = self.unseen_legs_completed(body_pose, points, confidence, image_size,
                                                   view_mask)
        if self.correction is not None:  # BlazePose's pitch bias, from the network's cameras
            points = self.correction.correct(points, global_orient, box_size, confidence,
                                             self.refiner.config.keypoint_correction)
        out = self.refiner.refine(
            betas, body_pose, global_orient, full_t, focal, image_size / 2.0, view_mask,
            points.to(betas), confidence.to(betas), box_size, world.to(betas),
            self.consistency_scale(requests, view_mask, disagreement_mm))
        reports = []
        for i, req in enumerate(requests):
            views = []
            for j, view in enumerate(req.views):
                before, after = float(out.error_before_px[i, j]), float(out.error_after_px[i, j])
                reason: RefineReason = (out.reasons[i][j] if view.keypoints is not None
                                        else "no_keypoints")
                views.append(ViewRefinement(
                    bool(out.view_applied[i, j]), reason, int(out.num_keypoints[i, j]),
                    None if np.isnan(before) else before, None if np.isnan(after) else after,
                    bool(out.consistent[i, j])))
            applied = bool(out.body_applied[i]) or any(v.applied for v in views)
            reports.append(RefinementReport(
                applied, "refined" if applied else _request_reason(views), out.iterations,
                float(out.time_ms), tuple(views)))
        return out, reports


def _request_reason(views: Sequence[ViewRefinement]) -> RefineReason:
    reasons = {v.reason for v in views}
    if reasons <= {"too_few_keypoints", "no_keypoints"}:
        return "too_few_keypoints"
    return "not_improved"


def refine(stage: KeypointStage | None, requests: Sequence[PreparedRequest],
           network: BatchEstimate, frames: CropFrames, view_mask: torch.Tensor
           ) -> RefinedEstimate:
    """The refine step: fit the requests that asked for it, starting from `network`.

    Args:
        stage: the refiner, or None where no keypoint model runs (the requests that asked
            are then reported ``no_keypoint_model``).
        requests: the B requests of the batch, their views' keypoints with them.
        network: the network's estimate (B, ...), float64 CPU.
        frames: the views' crops (B, V).
        view_mask: (B, V) bool, True for the real views.

    Returns:
        A new estimate: the refined rows where the fit was applied, the network's elsewhere;
        per request its report and the network's own estimate (its full-image translation
        with the reported focal `frames.focal`), or None where refinement was not asked.
    """
    wanted = [i for i, r in enumerate(requests) if r.refine]
    reports: list[RefinementReport | None] = [None] * len(requests)
    networks: list[NetworkEstimate | None] = [None] * len(requests)
    if wanted:
        full_t = frames.to_full(network.cam, frames.focal)  # (B, V, 3)
        for i in wanted:
            n = requests[i].num_views
            networks[i] = NetworkEstimate(
                network.betas[i].numpy(), matrix_to_axis_angle(network.body_pose[i]).numpy(),
                matrix_to_axis_angle(network.global_orient[i, :n]).numpy(),
                full_t[i, :n].numpy())
            reports[i] = not_refined("no_keypoint_model", n)
    if not wanted or stage is None:
        return RefinedEstimate(network, tuple(reports), tuple(networks))
    idx = torch.tensor(wanted)
    fit_t = frames.to_full(network.cam, frames.fit_focal)  # (B, V, 3)
    out, fitted = stage.refine(
        [requests[i] for i in wanted], network.betas[idx], network.body_pose[idx],
        network.global_orient[idx], fit_t[idx], frames.fit_focal[idx], frames.image_size[idx],
        frames.size[idx], view_mask[idx],
        None if network.disagreement_mm is None else network.disagreement_mm[idx])
    for n, i in enumerate(wanted):
        reports[i] = fitted[n]
    applied = [(n, i) for n, i in enumerate(wanted) if fitted[n].applied]
    return RefinedEstimate(_with_rows(network, out, applied, frames), tuple(reports),
                           tuple(networks))


def _with_rows(network: BatchEstimate, out: Refinement, rows: Sequence[tuple[int, int]],
               frames: CropFrames) -> BatchEstimate:
    """`network` with request i's body and cameras replaced by the fit's n-th, for each
    (n, i) of `rows`; the fit's cameras back as crop cameras (`CropFrames.to_crop`)."""
    betas, body_pose = network.betas.clone(), network.body_pose.clone()
    rot, cam = network.global_orient.clone(), network.cam.clone()
    for n, i in rows:
        betas[i], body_pose[i], rot[i] = out.betas[n], out.body_pose[n], out.global_orient[n]
        view = frames.rows(torch.tensor([i]))
        cam[i] = view.to_crop(out.translation[n:n + 1], view.fit_focal)[0]
    return BatchEstimate(betas, body_pose, rot, cam, network.disagreement_mm)
