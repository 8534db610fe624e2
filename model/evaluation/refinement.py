"""Keypoint refinement inside `uhmr eval --refine gt|detector`: targets, cameras, refiners.

Each evaluated batch is refined after the forward pass, starting from the network's
estimate, and the refined body and root orientations are scored like the network's:

- ``gt``: the projected true H36M-17 joints (`MultiViewBatch.gt_joints2d`) with Gaussian
  noise of sigma ``noise_px`` at a 256 px crop (``sigma * box / 256`` full-image pixels) and
  random dropout; joints outside the crop are missing too (``joints_vis``). A sample's noise
  and dropout are drawn once for all its views, seeded by ``[seed, sample index]``
  (`keypoint_draws`), so the n-view input contains the (n-1)-view one and reruns repeat.
  The refiner fits the body's H36M regressor to them.
- ``detector``: BlazePose (`model.keypoints`, trained on real photographs) on each view's
  crop, denormalised and upscaled to at least 256 px, with no box (its own person detector
  finds the person); its points go back to full-image pixels through the crop's transform,
  those outside the full image get presence 0 (`model.inference.locate.within_image`: a
  close-up's crop runs past the frame), and they become the refiner's targets exactly as in
  the Predictor
  (`model.inference.refinement.KeypointStage`, `refine`: the joint map,
  confidence = visibility x presence, point weights in the data term). Each view is read
  once per dataset (cached), so nested view counts share their detections. A view where
  BlazePose finds nobody has no keypoints and keeps the network's camera.

The fit runs through the Predictor's camera (`full_image_camera` with the ``diagonal``
focal: focal = the image diagonal, principal point at the image centre, translation from
`cam_crop_to_full`); `bench/refine.py` also measures CLIFF's focal and the true one.
"""

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Protocol, get_args

import numpy as np
import torch

from model.data.collate import MultiViewBatch
from model.data.crop import CropTransform, apply_affine, denormalise_image, invert_affine
from model.geometry.camera import cam_crop_to_full, full_image_focal
from model.geometry.rotation import matrix_to_axis_angle
from model.inference.choices import should_refine
from model.inference.locate import within_image, world_landmarks
from model.training.sampling import MultiViewDataset, ViewPlan, load_views

if TYPE_CHECKING:
    from model.body.smpl import SMPL
    from model.inference.detection import KeypointDetector, Pose
    from model.inference.outputs import ViewKeypoints
    from model.networks.uhmr import UHMR, UHMROutput
    from model.refine import RefineConfig

# `uhmr eval --refine`: where the keypoints come from (none: the network's estimate only)
KeypointSource = Literal["none", "detector", "gt"]
REFINE_MODES: tuple[KeypointSource, ...] = get_args(KeypointSource)
CROP_PX = 256.0  # the crop side the keypoint noise is stated at
DETECTOR_MIN_SIDE = 256  # smaller crops are upscaled to this before BlazePose reads them
FocalKind = Literal["diagonal", "cliff", "true"]
REFINED_LABELS = {"gt": "refined, gt keypoints", "detector": "refined, detector keypoints"}


@dataclass(frozen=True)
class KeypointNoise:
    """How the `gt` keypoints are spoiled."""

    noise_px: float = 2.0  # Gaussian sigma, pixels at a 256 px crop
    dropout: float = 0.1  # probability that a joint is missing
    seed: int = 7  # the draws of sample i are seeded by [seed, i]


def refines(mode: KeypointSource) -> bool:
    """Whether ``uhmr eval --refine mode`` refines: the Predictor's rule
    (`model.inference.choices.should_refine`), asked explicitly, with keypoints at hand (the
    true joints, or BlazePose's)."""
    return should_refine("none" if mode == "none" else "keypoints", "none", keypoint_model=True)


def refine_settings(mode: KeypointSource, noise: KeypointNoise) -> dict[str, float | str]:
    """What the keypoints of `mode` were, for metrics.json."""
    if mode == "gt":
        return {"source": "projected true H36M-17 joints", "noise_px_at_256": noise.noise_px,
                "dropout": noise.dropout, "seed": noise.seed}
    if mode == "detector":
        return {"source": "BlazePose on each view's stored crop (upscaled to >= "
                          f"{DETECTOR_MIN_SIDE} px, no box), the Predictor's joint map"}
    return {}


@dataclass(frozen=True)
class FitCamera:
    """The full-image pinhole camera the refiner fits through (see `model.refine.fit`)."""

    translation: torch.Tensor  # (B, V, 3) metres
    focal: torch.Tensor  # (B, V) full-image pixels
    principal_point: torch.Tensor  # (B, V, 2) full-image pixels


@dataclass(frozen=True)
class RefinedBatch:
    """The refined estimate of a batch (the network's where nothing changed) and diagnostics."""

    betas: torch.Tensor  # (B, 10)
    body_pose: torch.Tensor  # (B, 23, 3, 3)
    global_orient: torch.Tensor  # (B, V, 3, 3)
    has_keypoints: torch.Tensor  # (B, V) bool: the view had at least one keypoint
    view_applied: torch.Tensor  # (B, V) bool: the view's camera was refined
    body_applied: torch.Tensor  # (B,) bool: the shared body was refined
    error_before_px: torch.Tensor  # (B, V) median reprojection error at the start (NaN: none)
    error_after_px: torch.Tensor  # (B, V) the same after the fit
    time_ms: float  # the refiner's wall time for the batch
    keypoint_error_px: torch.Tensor | None = None  # (B, V) the keypoints' median distance to
    # the true H36M joint they name, px at a 256 px crop (NaN: no keypoints); detector only
    keypoint_swapped: torch.Tensor | None = None  # (B, V) 1.0 where the keypoints swap the
    # body's sides (`swapped_sides`), 0.0 where not, NaN: no keypoints; detector only
    consistent: torch.Tensor | None = None  # (B, V) 1.0 where the shared body explains the
    # view's keypoints, 0.0 where not (`ViewRefinement.consistent`), NaN: not judged


class EvalRefiner(Protocol):
    """Refines a batch of the evaluation after the network's forward pass."""

    mode: str

    def __call__(self, plans: Sequence[ViewPlan], counts: Sequence[int],
                 batch: MultiViewBatch, out: "UHMROutput") -> RefinedBatch: ...


def crop_boxes(batch: MultiViewBatch) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, V, 2) centres and (B, V) sides of the square crop boxes, full-image pixels."""
    center = 0.5 * (batch.boxes[..., :2] + batch.boxes[..., 2:])
    size = (batch.boxes[..., 2] - batch.boxes[..., 0]).clamp_min(1.0)
    return center, size


def full_image_camera(cam: torch.Tensor, batch: MultiViewBatch, focal_kind: FocalKind = "diagonal",
                      true_k: torch.Tensor | None = None) -> FitCamera:
    """The network's crop cameras as full-image cameras of the given focal.

    Args:
        cam: (B, V, 3) weak-perspective crop cameras ``(s, tx, ty)``.
        batch: the views (crop boxes and image sizes).
        focal_kind: "diagonal" (the image diagonal ``sqrt(W^2 + H^2)``: the Predictor's fit
            camera), "cliff" (``5000/256 * max(W, H)``, the Predictor's reported camera) or
            "true" (a diagnostic: the rendering camera's intrinsics `true_k`, (B, V, 3, 3)).
        true_k: with "true" only.

    Returns:
        `FitCamera`; the principal point is the image centre (or the true one).
    """
    center, size = crop_boxes(batch)
    principal = batch.image_size / 2.0
    if focal_kind == "diagonal":
        focal = batch.image_size.norm(dim=-1)
    elif focal_kind == "cliff":
        focal = full_image_focal(batch.image_size)
    elif true_k is not None:
        focal, principal = true_k[..., 0, 0], true_k[..., :2, 2]
    else:
        raise ValueError("focal_kind 'true' needs the rendering intrinsics true_k")
    # CLIFF eq. 1 about the principal point (it reads the principal point as image_size / 2)
    translation = cam_crop_to_full(cam, center, size, 2.0 * principal, focal)
    return FitCamera(translation, focal, principal)


def keypoint_draws(plans: Sequence[ViewPlan], counts: Sequence[int], seed: int,
                   num_points: int = 17) -> tuple[torch.Tensor, torch.Tensor]:
    """Standard-normal noise (B, n, K, 2) and uniform dropout draws (B, n, K), float32.

    Drawn for all of sample i's ``counts[i]`` views from ``default_rng([seed, i])``, then
    the plan's views taken, so nested view subsets get the same draws. Every plan has n views.
    """
    noise, drop = [], []
    for p in plans:
        rng = np.random.default_rng([seed, p.index])
        views = list(p.views)
        noise.append(torch.from_numpy(rng.standard_normal((counts[p.index], num_points, 2)))[views])
        drop.append(torch.from_numpy(rng.random((counts[p.index], num_points)))[views])
    return torch.stack(noise).float(), torch.stack(drop).float()


def gt_keypoints(batch: MultiViewBatch, noise: torch.Tensor, drop: torch.Tensor,
                 noise_px: float, dropout: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Noisy true H36M-17 joints: points (B, V, 17, 2) full-image px, confidence (B, V, 17).

    Args:
        batch: the views; ``gt_joints2d`` is in normalised crop coordinates (px / crop - 0.5).
        noise: (B, V, 17, 2) standard normal draws, scaled to ``noise_px`` at a 256 px crop.
        drop: (B, V, 17) uniform draws; a joint with a draw below `dropout` is missing.
        noise_px: sigma, pixels at a 256 px crop.
        dropout: probability that a joint is missing.
    """
    center, size = crop_boxes(batch)
    points = center[:, :, None] + size[..., None, None] * batch.gt_joints2d  # full-image px
    points = points + noise * (noise_px * size / CROP_PX)[..., None, None]
    confidence = batch.joints_vis * (drop >= dropout) * batch.view_mask[..., None]
    return points, confidence.float()


def root_error_vectors_deg(global_orient: torch.Tensor, batch: MultiViewBatch) -> torch.Tensor:
    """(N, 3) the error rotations ``pred = E @ gt`` as rotation vectors, degrees.

    One row per real view of a sample with SMPL ground truth; the components are about the
    camera's x (right), y (down) and z (optical) axes, the norm is the angle.
    """
    keep = batch.view_mask & batch.has_smpl[:, None]  # (B, V)
    error = global_orient[keep] @ batch.gt_global_orient[keep].transpose(-1, -2)
    return torch.rad2deg(matrix_to_axis_angle(error))


class GtKeypointRefiner:
    """``--refine gt``: fit the body's H36M regressor to noisy true joints (module docstring).

    Args:
        body: the body that poses the predictions (an SMPL module with ``h36m_regressor``).
        noise: sigma, dropout and seed of the spoiled joints.
        iterations: Levenberg-Marquardt steps; None = `RefineConfig`'s (the Predictor's).
    """

    mode = "gt"

    def __init__(self, body: "SMPL", noise: KeypointNoise | None = None,
                 iterations: int | None = None) -> None:
        from model.refine import KeypointRefiner, RefineConfig

        self.noise = noise or KeypointNoise()
        config = RefineConfig() if iterations is None else RefineConfig(iterations=iterations)
        self.refiner = KeypointRefiner(body, body.h36m_regressor, config)

    def __call__(self, plans: Sequence[ViewPlan], counts: Sequence[int],
                 batch: MultiViewBatch, out: "UHMROutput") -> RefinedBatch:
        noise, drop = keypoint_draws(plans, counts, self.noise.seed)
        points, confidence = gt_keypoints(batch, noise, drop, self.noise.noise_px,
                                          self.noise.dropout)
        camera = full_image_camera(out.cam, batch)
        _, size = crop_boxes(batch)
        ref = self.refiner.refine(
            out.betas, out.body_pose, out.global_orient, camera.translation, camera.focal,
            camera.principal_point, batch.view_mask, points, confidence, size)
        return RefinedBatch(
            ref.betas, ref.body_pose, ref.global_orient,
            has_keypoints=(confidence > 0).any(dim=-1), view_applied=ref.view_applied,
            body_applied=ref.body_applied, error_before_px=ref.error_before_px,
            error_after_px=ref.error_after_px, time_ms=ref.time_ms)


def swapped_sides(found: torch.Tensor, true: torch.Tensor,
                  groups: Sequence[Sequence[tuple[int, int]]]) -> bool:
    """Whether keypoints (K, 2) swap the body's sides against the true joints (K, 2) they
    name: for some group (the arms, the legs) of (left, right) rows, the sum of the distances
    with each pair's two points exchanged is the smaller one."""
    for rows in groups:
        left = torch.tensor([a for a, _ in rows])
        right = torch.tensor([b for _, b in rows])
        kept = (found[left] - true[left]).norm(dim=-1) + (found[right] - true[right]).norm(dim=-1)
        crossed = ((found[left] - true[right]).norm(dim=-1)
                   + (found[right] - true[left]).norm(dim=-1))
        if float(crossed.sum()) < float(kept.sum()):
            return True
    return False


def crop_keypoints(pose: "Pose", crop_matrix: torch.Tensor, zoom: float) -> "ViewKeypoints":
    """A keypoint model's result on an upscaled crop, in full-image pixels.

    Args:
        pose: the keypoint model's person, points in the pixels of the crop upscaled by
            `zoom` (read pixels per crop pixel).
        crop_matrix: (2, 3) full-image -> crop pixels (`MultiViewBatch.crop_matrix`).
        zoom: the upscaling factor.
    """
    from model.inference.outputs import ViewKeypoints

    read = torch.from_numpy(np.asarray(pose.keypoints, dtype=np.float64))  # (K, 2)
    crop_px = (read + 0.5) / zoom - 0.5  # pixel centres, as cv2.resize maps them
    full = apply_affine(crop_px, invert_affine(crop_matrix.to(torch.float64)))
    return ViewKeypoints(
        points=full.numpy(), visibility=np.asarray(pose.visibility, dtype=np.float64),
        presence=np.asarray(pose.presence, dtype=np.float64), score=float(pose.score),
        detector_score=None if pose.detector_score is None else float(pose.detector_score),
        world=world_landmarks(pose))


class DetectorKeypointRefiner:
    """``--refine detector``: BlazePose's keypoints through the Predictor's refinement.

    Args:
        body: the Predictor's body (the embedded default body: the joint map's regressor).
        detector: a keypoint model, ``detector(image (H, W, 3) uint8 RGB) -> Pose | None``
            (`model.keypoints.BlazePose`).
        dataset: the evaluated dataset (for the crops BlazePose reads).
        images: the same samples at another crop size (e.g. the stored size, sharper than the
            network's input) to read the keypoints from; None = the network's crops.
        config: the fit's settings (default: the Predictor's, `detector_refine_config`).
        network: the network evaluated, whose single-view bodies the consistency check
            weighs as the Predictor does (`model.inference.disagreement`); None: not weighed.
    """

    mode = "detector"

    def __init__(self, body: "SMPL", detector: "KeypointDetector", dataset: MultiViewDataset,
                 images: MultiViewDataset | None = None,
                 config: "RefineConfig | None" = None, network: "UHMR | None" = None) -> None:
        from model.inference.refinement import KeypointStage
        from model.keypoints.joint_map import BLAZEPOSE_NAMES, load_joint_map

        self.stage = KeypointStage(body, config=config)
        jm = load_joint_map()
        named = (jm.h36m_joints >= 0).nonzero().flatten()
        self.named_points = [jm.indices[int(k)] for k in named]  # BlazePose indices
        self.named_joints = jm.h36m_joints[named]  # the H36M-17 joint each one names
        names = [BLAZEPOSE_NAMES[i] for i in self.named_points]
        self.side_groups = [[(names.index(f"left_{p}"), names.index(f"right_{p}")) for p in part]
                            for part in (("shoulder", "elbow", "wrist"), ("hip", "knee", "ankle"))]
        self.detector = detector
        self.dataset = dataset
        self.images = images
        self.network, self.body = network, body
        self.cache: dict[tuple[int, int], ViewKeypoints | None] = {}

    def detect(self, index: int, views: Sequence[int]) -> list["ViewKeypoints | None"]:
        """BlazePose's points (full-image px) of sample `index`'s `views`, None: nobody found."""
        import cv2

        missing = [v for v in views if (index, v) not in self.cache]
        if missing:
            sample = load_views(self.images or self.dataset, index, missing)
            crops = denormalise_image(sample.images)  # (v, S, S, 3) uint8 RGB
            for v, crop, matrix, size in zip(missing, crops, sample.crop_matrix,
                                             sample.image_size, strict=True):
                side = crop.shape[0]
                read_side = max(side, DETECTOR_MIN_SIDE)
                image = np.ascontiguousarray(crop) if read_side == side else cv2.resize(
                    crop, (read_side, read_side), interpolation=cv2.INTER_CUBIC)
                pose = self.detector(image)
                self.cache[(index, v)] = None if pose is None else within_image(
                    crop_keypoints(pose, matrix, read_side / side),
                    (int(size[0]), int(size[1])))
        return [self.cache[(index, v)] for v in views]

    def __call__(self, plans: Sequence[ViewPlan], counts: Sequence[int],
                 batch: MultiViewBatch, out: "UHMROutput") -> RefinedBatch:
        from model.inference.batch import BatchEstimate
        from model.inference.cameras import CropFrames
        from model.inference.disagreement import forward_with_disagreement
        from model.inference.prepared import PreparedRequest, PreparedView
        from model.inference.refinement import refine

        (center, size), size_px, requests = crop_boxes(batch), int(batch.images.shape[-1]), []
        for i, p in enumerate(plans):
            seen = self.detect(p.index, p.views)
            views = tuple(PreparedView(
                crop=torch.empty(0), transform=CropTransform(
                    (float(center[i, j, 0]), float(center[i, j, 1])), float(size[i, j]),
                    size_px),
                box=tuple(float(x) for x in batch.boxes[i, j]),  # type: ignore[arg-type]
                box_source="given",
                image_size=(int(batch.image_size[i, j, 0]), int(batch.image_size[i, j, 1])),
                keypoints=seen[j]) for j in range(len(p.views)))
            requests.append(PreparedRequest(views, refine=True))

        def f64(x: torch.Tensor) -> torch.Tensor:  # the Predictor's refinement: float64, CPU
            return x.detach().to("cpu", torch.float64)

        apart = None if self.network is None else forward_with_disagreement(
            self.network, batch.images, batch.view_mask, self.body)[1]
        network = BatchEstimate(f64(out.betas), f64(out.body_pose), f64(out.global_orient),
                                f64(out.cam), apart)
        frames = CropFrames.of(f64(center), f64(size), f64(batch.image_size))
        refined = refine(self.stage, requests, network, frames, batch.view_mask.cpu())
        b, v = batch.view_mask.shape
        # how far the keypoints are from the true joints they name (a diagnostic)
        true_px = center[:, :, None] + size[..., None, None] * batch.gt_joints2d  # (B, V, 17, 2)
        kp_error, kp_swapped, consistent, before, after = (
            torch.full((b, v), float("nan")) for _ in range(5))
        has, applied = torch.zeros(b, v, dtype=torch.bool), torch.zeros(b, v, dtype=torch.bool)
        body_applied = torch.zeros(b, dtype=torch.bool)
        time_ms = 0.0
        for i, report in enumerate(refined.reports):
            if report is None:
                continue
            time_ms = max(time_ms, report.time_ms)  # one call for the whole batch
            body_applied[i] = report.applied
            for j, view in enumerate(report.views):
                found_kp = requests[i].views[j].keypoints
                has[i, j] = found_kp is not None
                if found_kp is not None:
                    found = torch.from_numpy(found_kp.points[self.named_points]).float()
                    dist = (found - true_px[i, j, self.named_joints].cpu()).norm(dim=-1)
                    kp_error[i, j] = dist.median() * CROP_PX / size[i, j].cpu()
                    kp_swapped[i, j] = float(swapped_sides(
                        found, true_px[i, j, self.named_joints].cpu(), self.side_groups))
                if view.consistent is not None:
                    consistent[i, j] = float(view.consistent)
                applied[i, j] = view.applied
                if view.error_before_px is not None:
                    before[i, j] = view.error_before_px
                if view.error_after_px is not None:
                    after[i, j] = view.error_after_px
        dtype, est = out.betas.dtype, refined.estimate
        return RefinedBatch(est.betas.to(dtype), est.body_pose.to(dtype),
                            est.global_orient.to(dtype), has, applied, body_applied, before,
                            after, time_ms, kp_error, kp_swapped, consistent)
