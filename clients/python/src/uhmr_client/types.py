"""The service's JSON as typed dataclasses with numpy arrays (float64), field for field.

Frames (docs/service.md "Response"): cameras use OpenCV axes (x right, y down, z forward); the
body frame is SMPL's (metres, y up, facing +z, ``global_orient`` = identity); a body point X
is seen by view v at ``X_cam = body_to_camera_rotation @ X + body_to_camera_translation``.
Names follow the service's schema; ``glb`` holds the decoded ``mesh_glb_base64``. A field
the service adds later is ignored, so an older client keeps working.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass
from typing import Any

import numpy as np


def _array(value: Any) -> np.ndarray:
    return np.asarray(value, dtype=np.float64)


def _box(value: Any) -> tuple[float, float, float, float]:
    x1, y1, x2, y2 = (float(v) for v in value)
    return x1, y1, x2, y2


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


@dataclass(frozen=True)
class CropCamera:
    """The network's own camera: focal 5000 px at a 256-pixel crop."""

    translation: np.ndarray  # (3,) cam_t, metres: added to the body posed with this view's root
    intrinsics: np.ndarray  # (3, 3) K in 256-pixel crop coordinates
    intrinsics_full_image: np.ndarray  # (3, 3) the same camera's K in full-image pixels
    body_to_camera_translation: np.ndarray  # (3,) t of X_cam = R X_body + t, metres

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CropCamera:
        return cls(_array(d["translation"]), _array(d["intrinsics"]),
                   _array(d["intrinsics_full_image"]), _array(d["body_to_camera_translation"]))


@dataclass(frozen=True)
class FullImageCamera:
    """CLIFF's full-image camera: focal 5000/256 * max(W, H), principal point at the centre."""

    translation: np.ndarray  # (3,) cam_t for this camera, metres
    intrinsics: np.ndarray  # (3, 3) K in full-image pixels
    body_to_camera_translation: np.ndarray  # (3,) t of X_cam = R X_body + t, metres

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> FullImageCamera:
        return cls(_array(d["translation"]), _array(d["intrinsics"]),
                   _array(d["body_to_camera_translation"]))


@dataclass(frozen=True)
class Keypoints:
    """BlazePose's 33 points of one view, full-image pixels (MediaPipe's order)."""

    points: np.ndarray  # (33, 2) x, y
    visibility: np.ndarray  # (33,) in (0, 1)
    presence: np.ndarray  # (33,) in (0, 1)
    score: float
    detector_score: float | None  # None when the box was given

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Keypoints:
        return cls(_array(d["points"]), _array(d["visibility"]), _array(d["presence"]),
                   float(d["score"]), _optional_float(d.get("detector_score")))


@dataclass(frozen=True)
class View:
    """One view's results, in upload order."""

    image_size: tuple[int, int]  # (W, H) as decoded, EXIF applied
    box: tuple[float, float, float, float]  # person box used, x1, y1, x2, y2, pixels
    box_source: str  # given, detected or full_image
    crop_box: tuple[float, float, float, float]  # the square crop the network read
    global_orient_rotmat: np.ndarray  # (3, 3) root orientation in this camera
    global_orient_aa: np.ndarray  # (3,) the same, axis-angle, radians
    weak_cam: np.ndarray  # (3,) (s, tx, ty), normalised crop units
    body_to_camera_rotation: np.ndarray  # (3, 3) R of X_cam = R X_body + t
    crop_camera: CropCamera
    full_image_camera: FullImageCamera
    keypoints_2d: np.ndarray  # (17, 2) H36M joints, full-image pixels
    joints_3d: np.ndarray  # (17, 3) H36M joints in the full-image camera's frame, metres
    detected_keypoints: Keypoints | None  # when the keypoint model ran on this view
    truncated: bool = False  # the body runs past the image's edge (a close-up)
    people_detected: int | None = None  # people the detector found; None: it did not run

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> View:
        w, h = (int(v) for v in d["image_size"])
        keypoints = d.get("detected_keypoints")
        return cls(
            image_size=(w, h), box=_box(d["box"]), box_source=str(d["box_source"]),
            crop_box=_box(d["crop_box"]),
            global_orient_rotmat=_array(d["global_orient_rotmat"]),
            global_orient_aa=_array(d["global_orient_aa"]), weak_cam=_array(d["weak_cam"]),
            body_to_camera_rotation=_array(d["body_to_camera_rotation"]),
            crop_camera=CropCamera.from_json(d["crop_camera"]),
            full_image_camera=FullImageCamera.from_json(d["full_image_camera"]),
            keypoints_2d=_array(d["keypoints_2d"]), joints_3d=_array(d["joints_3d"]),
            detected_keypoints=None if keypoints is None else Keypoints.from_json(keypoints),
            truncated=bool(d.get("truncated", False)),
            people_detected=None if d.get("people_detected") is None
            else int(d["people_detected"]),
        )


@dataclass(frozen=True)
class ViewRefinement:
    """What the keypoint refinement did with one view."""

    applied: bool
    reason: str  # refined, too_few_keypoints, not_improved or no_keypoints
    keypoints: int  # confident keypoints the fit used
    error_before_px: float | None  # median reprojection error, network's estimate
    error_after_px: float | None  # the same after refinement
    consistent: bool = True  # False: the other views' body cannot explain this view's keypoints

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ViewRefinement:
        return cls(bool(d["applied"]), str(d["reason"]), int(d["keypoints"]),
                   _optional_float(d.get("error_before_px")),
                   _optional_float(d.get("error_after_px")), bool(d.get("consistent", True)))


@dataclass(frozen=True)
class Refinement:
    """What the keypoint refinement did (``refine="keypoints"``)."""

    applied: bool
    reason: str  # refined, not_improved, too_few_keypoints or no_keypoint_model
    iterations: int
    time_ms: float
    views: list[ViewRefinement]

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Refinement:
        return cls(bool(d["applied"]), str(d["reason"]), int(d["iterations"]),
                   float(d["time_ms"]), [ViewRefinement.from_json(v) for v in d["views"]])


@dataclass(frozen=True)
class NetworkView:
    global_orient_aa: np.ndarray  # (3,) the network's root orientation, axis-angle
    full_image_translation: np.ndarray  # (3,) the network's full-image cam_t, metres

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> NetworkView:
        return cls(_array(d["global_orient_aa"]), _array(d["full_image_translation"]))


@dataclass(frozen=True)
class NetworkEstimate:
    """The network's own estimate when refinement was asked for."""

    betas: np.ndarray  # (10,)
    body_pose_aa: np.ndarray  # (23, 3)
    views: list[NetworkView]

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> NetworkEstimate:
        return cls(_array(d["betas"]), _array(d["body_pose_aa"]),
                   [NetworkView.from_json(v) for v in d["views"]])


@dataclass(frozen=True)
class Timing:
    queue_ms: float  # waiting for a batch
    inference_ms: float  # the batch's forward pass and read-out
    total_ms: float  # body received to response ready

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Timing:
        return cls(float(d["queue_ms"]), float(d["inference_ms"]), float(d["total_ms"]))


@dataclass(frozen=True)
class Batch:
    requests: int  # requests in the forward pass this one ran in
    views: int  # views in that forward pass

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Batch:
        return cls(int(d["requests"]), int(d["views"]))


@dataclass(frozen=True)
class Reconstruction:
    """One person reconstructed from all its views (the response of POST /reconstruct)."""

    betas: np.ndarray  # (10,) shape coefficients, shared by all views
    body_pose_aa: np.ndarray  # (23, 3) parent-relative joint rotations, axis-angle, radians
    body_pose_rotmat: np.ndarray  # (23, 3, 3) the same as matrices
    joints_3d_body: np.ndarray  # (17, 3) H36M joints in the body frame, metres
    root_joint: np.ndarray  # (3,) SMPL joint 0 (pelvis) in the body frame, metres
    views: list[View]
    refinement: Refinement | None  # with refine="keypoints"
    network_estimate: NetworkEstimate | None  # with refine="keypoints"
    glb: bytes | None  # the body and one camera per view as GLB, with mesh="glb"
    timing: Timing
    batch: Batch
    model: dict[str, Any]  # weights, checkpoint, random_weights, trained_on
    request_id: str  # the response's X-Request-ID

    @classmethod
    def from_json(cls, d: dict[str, Any], request_id: str = "") -> Reconstruction:
        refinement = d.get("refinement")
        network = d.get("network_estimate")
        glb = d.get("mesh_glb_base64")
        return cls(
            betas=_array(d["betas"]), body_pose_aa=_array(d["body_pose_aa"]),
            body_pose_rotmat=_array(d["body_pose_rotmat"]),
            joints_3d_body=_array(d["joints_3d_body"]), root_joint=_array(d["root_joint"]),
            views=[View.from_json(v) for v in d["views"]],
            refinement=None if refinement is None else Refinement.from_json(refinement),
            network_estimate=None if network is None else NetworkEstimate.from_json(network),
            glb=None if glb is None else base64.b64decode(glb),
            timing=Timing.from_json(d["timing"]), batch=Batch.from_json(d["batch"]),
            model=dict(d["model"]), request_id=request_id,
        )


@dataclass(frozen=True)
class Info:
    """GET /info: what the service runs and its limits."""

    model: dict[str, Any]  # weights, checkpoint, body model, config
    warning: str | None  # random weights, or trained on synthetic renders only
    limits: dict[str, Any]  # max_views, max_file_bytes, ..., formats
    batching: dict[str, Any]
    ready: bool

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Info:
        warning = d.get("warning")
        return cls(dict(d["model"]), None if warning is None else str(warning),
                   dict(d["limits"]), dict(d["batching"]), bool(d["ready"]))


@dataclass(frozen=True)
class ReadyStatus:
    """GET /ready: true once the model is loaded and warmed up (truthy then)."""

    ready: bool
    detail: str  # "model loaded", "loading" or why loading failed

    def __bool__(self) -> bool:
        return self.ready

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ReadyStatus:
        return cls(bool(d["ready"]), str(d.get("detail", "")))
