"""What a reconstruction returns: dataclasses of numpy arrays, and their JSON-ready form."""

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from model.inference.boxes import Box
from model.inference.choices import RefineReason

BoxSource = Literal["given", "detected", "full_image"]


@dataclass
class CameraEstimate:
    """One camera model of one view; OpenCV axes, metres and pixels."""

    translation: np.ndarray  # (3,) cam_t: added to the body posed with the view's root orientation
    intrinsics: np.ndarray  # (3, 3) K, pixels of the image it refers to
    body_to_camera_translation: np.ndarray  # (3,) t in X_cam = R X_body + t


@dataclass(frozen=True)
class ViewKeypoints:
    """BlazePose's 33 points of one view (`model.keypoints`), in full-image pixels."""

    points: np.ndarray  # (33, 2) x, y, full-image pixels (BlazePose order)
    visibility: np.ndarray  # (33,) in (0, 1): in view and not occluded
    presence: np.ndarray  # (33,) in [0, 1): inside the image; 0 where the point is outside
    score: float  # the landmark model's pose flag in [0, 1]
    detector_score: float | None  # the person detector's score; None when a box was given
    world: np.ndarray | None = None  # (33, 3) BlazePose's world landmarks, metres, origin
    # between the hips, axes those of the image it read (x right, y down, z away from the
    # camera); None where the keypoint model gives none. Not in the response.


@dataclass
class ViewReconstruction:
    """Per-view results. Shapes: J = 17 H36M joints."""

    image_size: tuple[int, int]  # (W, H) pixels
    box: Box  # person box used, full-image pixels
    box_source: BoxSource
    crop_box: Box  # the square crop box, full-image pixels (may leave the image)
    global_orient: np.ndarray  # (3, 3) root orientation in this camera = body-to-camera rotation
    global_orient_aa: np.ndarray  # (3,) the same as axis-angle, radians
    weak_cam: np.ndarray  # (3,) (s, tx, ty) in normalised crop coordinates
    crop_camera: CameraEstimate  # intrinsics in 256-pixel crop coordinates
    crop_intrinsics_full_image: np.ndarray  # (3, 3) the crop camera's exact K in full-image px
    full_image_camera: CameraEstimate  # CLIFF camera, intrinsics in full-image pixels
    keypoints_2d: np.ndarray  # (J, 2) full-image pixels (crop camera, mapped exactly)
    joints_3d: np.ndarray  # (J, 3) in the full-image camera's frame, metres
    detected_keypoints: ViewKeypoints | None = None  # what the keypoint model saw, if it ran
    truncated: bool = False  # the body runs past the image's edge (keypoint model's points)
    people_detected: int | None = None  # people the detector found; None: it did not run


@dataclass(frozen=True)
class ViewRefinement:
    """What refinement did with one view."""

    applied: bool  # the view's camera was refined
    reason: RefineReason  # refined, too_few_keypoints, not_improved, no_keypoints(_model)
    num_keypoints: int  # confident keypoints used
    error_before_px: float | None  # median reprojection error of those, network's estimate
    error_after_px: float | None  # the same after refinement
    consistent: bool = True  # False: the body of the other views cannot explain this view's
    # keypoints (it was left out of the shared fit, its camera fitted alone); judged from 3
    # fitted views on (`model.refine.consistency`)


@dataclass(frozen=True)
class RefinementReport:
    """What refinement did with one request."""

    applied: bool  # the body or a camera was changed
    reason: RefineReason  # refined, not_improved, too_few_keypoints, no_keypoint_model
    iterations: int
    time_ms: float  # the refinement of the request's batch
    views: tuple[ViewRefinement, ...]


@dataclass(frozen=True)
class NetworkEstimate:
    """The network's own estimate of a refined request, kept for comparison."""

    betas: np.ndarray  # (10,)
    body_pose_aa: np.ndarray  # (23, 3) axis-angle, radians
    global_orient_aa: np.ndarray  # (V, 3) per view, axis-angle, radians
    full_image_translation: np.ndarray  # (V, 3) per view, metres


@dataclass
class Reconstruction:
    """One person from V views: shared body, per-view cameras. M vertices, F faces."""

    betas: np.ndarray  # (10,)
    body_pose: np.ndarray  # (23, 3, 3) rotation matrices, parent-relative
    body_pose_aa: np.ndarray  # (23, 3) the same as axis-angle, radians
    vertices: np.ndarray  # (M, 3) body frame (global_orient = I), metres
    faces: np.ndarray  # (F, 3) int64
    joints_3d: np.ndarray  # (17, 3) H36M joints in the body frame, metres
    root_joint: np.ndarray  # (3,) SMPL joint 0 (pelvis) in the body frame, metres
    views: list[ViewReconstruction]
    refinement: RefinementReport | None = None  # set when refinement was asked for
    network_estimate: NetworkEstimate | None = None  # the network's own, beside the refined

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready parameters (no mesh); the layout of the service's response."""
        return reconstruction_to_dict(self)


def _rows(x: np.ndarray) -> list[Any]:
    out: list[Any] = np.asarray(x, dtype=np.float64).tolist()
    return out


def reconstruction_to_dict(rec: Reconstruction) -> dict[str, Any]:
    """JSON-ready dict of a `Reconstruction` (everything but the mesh)."""
    views = []
    for v in rec.views:
        views.append({
            "image_size": list(v.image_size),
            "box": list(v.box),
            "box_source": v.box_source,
            "crop_box": list(v.crop_box),
            "global_orient_rotmat": _rows(v.global_orient),
            "global_orient_aa": _rows(v.global_orient_aa),
            "weak_cam": _rows(v.weak_cam),
            "body_to_camera_rotation": _rows(v.global_orient),
            "crop_camera": {
                "translation": _rows(v.crop_camera.translation),
                "intrinsics": _rows(v.crop_camera.intrinsics),
                "intrinsics_full_image": _rows(v.crop_intrinsics_full_image),
                "body_to_camera_translation": _rows(v.crop_camera.body_to_camera_translation),
            },
            "full_image_camera": {
                "translation": _rows(v.full_image_camera.translation),
                "intrinsics": _rows(v.full_image_camera.intrinsics),
                "body_to_camera_translation": _rows(
                    v.full_image_camera.body_to_camera_translation),
            },
            "keypoints_2d": _rows(v.keypoints_2d),
            "joints_3d": _rows(v.joints_3d),
            "detected_keypoints": None if v.detected_keypoints is None else {
                "points": _rows(v.detected_keypoints.points),
                "visibility": _rows(v.detected_keypoints.visibility),
                "presence": _rows(v.detected_keypoints.presence),
                "score": float(v.detected_keypoints.score),
                "detector_score": v.detected_keypoints.detector_score,
            },
            "truncated": v.truncated,
            "people_detected": v.people_detected,
        })
    out: dict[str, Any] = {
        "betas": _rows(rec.betas),
        "body_pose_aa": _rows(rec.body_pose_aa),
        "body_pose_rotmat": _rows(rec.body_pose),
        "joints_3d_body": _rows(rec.joints_3d),
        "root_joint": _rows(rec.root_joint),
        "views": views,
    }
    if rec.refinement is not None:
        r = rec.refinement
        out["refinement"] = {
            "applied": r.applied, "reason": r.reason, "iterations": r.iterations,
            "time_ms": r.time_ms,
            "views": [{"applied": v.applied, "reason": v.reason, "keypoints": v.num_keypoints,
                       "error_before_px": v.error_before_px, "error_after_px": v.error_after_px,
                       "consistent": v.consistent}
                      for v in r.views],
        }
    if rec.network_estimate is not None:
        n = rec.network_estimate
        out["network_estimate"] = {
            "betas": _rows(n.betas), "body_pose_aa": _rows(n.body_pose_aa),
            "views": [{"global_orient_aa": _rows(g), "full_image_translation": _rows(t)}
                      for g, t in zip(n.global_orient_aa, n.full_image_translation,
                                      strict=True)],
        }
    return out
