"""Response schemas of the API (pydantic), with the example shown on the OpenAPI page.

Frames: cameras use OpenCV axes (x right, y down, z forward); the body frame is SMPL's (metres,
y up, facing +z) with ``global_orient = I``. A body point X is seen by view v at
``X_cam = body_to_camera_rotation @ X + body_to_camera_translation``.
"""

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from model.inference.choices import RefineReason
from service.errors import ErrorCode

Vec2 = list[float]
Vec3 = list[float]
Mat3 = list[list[float]]


class ErrorDetail(BaseModel):
    code: ErrorCode = Field(description="stable machine-readable code, e.g. box_outside_image "
                                        "(docs/service.md lists every code)")
    message: str = Field(description="what was wrong and what to do")
    field: str | None = Field(None, description="the offending field, e.g. images[2] or boxes[0]")


class ErrorResponse(BaseModel):
    error: ErrorDetail


class CropCameraPublic(BaseModel):
    """The network's own camera: focal 5000 px at a 256-pixel crop, centre at the crop centre."""

    translation: Vec3 = Field(description="cam_t (tx, ty, 2f/(256 s)), metres: added to the "
                                          "body posed with this view's root orientation")
    intrinsics: Mat3 = Field(description="K in 256-pixel crop coordinates")
    intrinsics_full_image: Mat3 = Field(
        description="the same camera's exact K in full-image pixels (focal 5000 b/256, "
                    "principal point at the crop box centre)")
    body_to_camera_translation: Vec3 = Field(description="t of X_cam = R X_body + t, metres")


class FullImageCameraPublic(BaseModel):
    """CLIFF's full-image camera: focal 5000/256 * max(W, H), principal point at the centre."""

    translation: Vec3 = Field(description="cam_t for this camera, metres (CLIFF eq. 1)")
    intrinsics: Mat3 = Field(description="K in full-image pixels")
    body_to_camera_translation: Vec3 = Field(description="t of X_cam = R X_body + t, metres")


class KeypointsPublic(BaseModel):
    """BlazePose's 33 points of one view (MediaPipe's order: nose, eyes, ears, mouth,
    shoulders, elbows, wrists, hands, hips, knees, ankles, heels, toes)."""

    points: list[Vec2] = Field(description="33 (x, y), full-image pixels")
    visibility: list[float] = Field(description="33 values in (0, 1): in view, not occluded")
    presence: list[float] = Field(
        description="33 values in [0, 1): inside the image; 0 for a point outside it (such "
                    "points are not fitted)")
    score: float = Field(description="the landmark model's confidence that a person is there")
    detector_score: float | None = Field(
        None, description="the person detector's score; absent when the box was given")


class ViewPublic(BaseModel):
    """One view's results."""

    image_size: list[int] = Field(description="(W, H) of the image as decoded, EXIF applied")
    box: list[float] = Field(description="person box used [x1, y1, x2, y2], full-image pixels")
    box_source: Literal["given", "detected", "full_image"] = Field(
        description="given by the client, found by the person detector (UHMR_DETECTOR), or "
                    "the whole image when it found nobody")
    crop_box: list[float] = Field(
        description="the square crop the network read (1.2 x the longer side of the box, or "
                    "of the whole body's box where the keypoint model found a body cut by the "
                    "frame; it may leave the image, padded grey), pixels")
    global_orient_rotmat: Mat3 = Field(description="root orientation in this camera (3x3)")
    global_orient_aa: Vec3 = Field(description="root orientation, axis-angle, radians")
    weak_cam: Vec3 = Field(description="weak-perspective (s, tx, ty), normalised crop units")
    body_to_camera_rotation: Mat3 = Field(description="R of X_cam = R X_body + t")
    crop_camera: CropCameraPublic
    full_image_camera: FullImageCameraPublic
    keypoints_2d: list[Vec2] = Field(description="17 H36M joints, full-image pixels")
    joints_3d: list[Vec3] = Field(
        description="17 H36M joints in the full-image camera's frame, metres")
    detected_keypoints: KeypointsPublic | None = Field(
        None, description="the keypoint model's 33 points, when it ran on this view (no box "
                          "and UHMR_DETECTOR=blazepose, or ?keypoints=true)")
    truncated: bool = Field(
        False, description="the body runs past the image's edge (a close-up): a body point of "
                           "the keypoint model lies outside the image; false where it did not "
                           "run")
    people_detected: int | None = Field(
        None, description="how many people the person detector found in this view (the "
                          "largest, most central one is reconstructed); null where it did not "
                          "run over the whole image (a given box, or UHMR_DETECTOR=hog|none)")


class ViewRefinementPublic(BaseModel):
    applied: bool = Field(description="this view's camera was refined")
    reason: RefineReason = Field(
        description="refined; too_few_keypoints (too few confident keypoints in this view); "
                    "not_improved (the fit did not lower its objective); no_keypoints (the "
                    "keypoint model found nobody here); no_keypoint_model (none runs)")
    keypoints: int = Field(description="confident keypoints the fit used")
    error_before_px: float | None = Field(
        None, description="median reprojection error of those keypoints, network's estimate")
    error_after_px: float | None = Field(None, description="the same after refinement")
    consistent: bool = Field(
        True, description="false when the body fitted to the request's other views cannot "
                          "explain this view's keypoints (another person, or keypoints far "
                          "off), weighed by how far the network's reading of this view alone "
                          "is from the shared body and how sure the keypoint model is: the "
                          "view was left out of the shared fit and its camera fitted alone to "
                          "the body; judged in requests of 3 or more fitted views, true "
                          "otherwise; a partial signal (docs/service.md)")


class RefinementPublic(BaseModel):
    """What the keypoint refinement did (present when ?refine=keypoints)."""

    applied: bool = Field(description="the body or a camera changed")
    reason: RefineReason = Field(
        description="refined; not_improved (the fit did not lower its objective, the network's "
                    "estimate is kept); too_few_keypoints (in every view); no_keypoint_model "
                    "(refinement was asked for where no keypoint model runs)")
    iterations: int
    time_ms: float = Field(description="the refinement of this request's batch")
    views: list[ViewRefinementPublic]


class NetworkViewPublic(BaseModel):
    global_orient_aa: Vec3 = Field(description="the network's root orientation, axis-angle")
    full_image_translation: Vec3 = Field(description="the network's full-image cam_t, metres")


class NetworkEstimatePublic(BaseModel):
    """The network's own estimate, before refinement (for comparison)."""

    betas: list[float]
    body_pose_aa: list[Vec3]
    views: list[NetworkViewPublic]


class TimingPublic(BaseModel):
    queue_ms: float = Field(description="waiting for a batch")
    inference_ms: float = Field(description="the batch's forward pass and read-out")
    total_ms: float = Field(description="body received to response ready")


class BatchPublic(BaseModel):
    requests: int = Field(description="requests in the forward pass this one ran in")
    views: int = Field(description="views in that forward pass")


class ReconstructResponse(BaseModel):
    """One person reconstructed from all its views."""

    model_config = ConfigDict(json_schema_extra={"example": {
        "betas": [0.1] * 10,
        "body_pose_aa": [[0.0, 0.0, 0.0]] * 23,
        "body_pose_rotmat": [[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]] * 23,
        "joints_3d_body": [[0.0, 0.0, 0.0]] * 17,
        "root_joint": [0.0, -0.2, 0.0],
        "views": [{
            "image_size": [640, 480],
            "box": [250.0, 60.0, 390.0, 440.0],
            "box_source": "given",
            "crop_box": [92.0, 22.0, 548.0, 478.0],
            "global_orient_rotmat": [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
            "global_orient_aa": [3.1416, 0.0, 0.0],
            "weak_cam": [0.9, 0.0, 0.1],
            "body_to_camera_rotation": [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
            "crop_camera": {
                "translation": [0.0, 0.1, 43.4],
                "intrinsics": [[5000.0, 0.0, 128.0], [0.0, 5000.0, 128.0], [0.0, 0.0, 1.0]],
                "intrinsics_full_image": [[8906.0, 0.0, 320.0], [0.0, 8906.0, 250.0],
                                          [0.0, 0.0, 1.0]],
                "body_to_camera_translation": [0.0, -0.3, 43.4],
            },
            "full_image_camera": {
                "translation": [0.0, 0.12, 24.4],
                "intrinsics": [[12500.0, 0.0, 320.0], [0.0, 12500.0, 240.0], [0.0, 0.0, 1.0]],
                "body_to_camera_translation": [0.0, -0.28, 24.4],
            },
            "keypoints_2d": [[320.0, 250.0]] * 17,
            "joints_3d": [[0.0, 0.1, 24.4]] * 17,
            "truncated": False,
            "people_detected": None,
        }],
        "mesh_glb_base64": "Z2xURgIAAAA...",
        "timing": {"queue_ms": 4.2, "inference_ms": 61.0, "total_ms": 80.3},
        "batch": {"requests": 3, "views": 9},
        "model": {"weights": "demo", "random_weights": False, "trained_on": "synthetic"},
    }})

    betas: list[float] = Field(description="10 shape coefficients, shared by all views")
    body_pose_aa: list[Vec3] = Field(description="23 parent-relative joint rotations, "
                                                 "axis-angle, radians (SMPL order)")
    body_pose_rotmat: list[Mat3] = Field(description="the same 23 rotations as 3x3 matrices")
    joints_3d_body: list[Vec3] = Field(description="17 H36M joints in the body frame, metres")
    root_joint: Vec3 = Field(description="SMPL joint 0 (pelvis) in the body frame, metres")
    views: list[ViewPublic] = Field(description="per view, in upload order")
    refinement: RefinementPublic | None = Field(
        None, description="what the keypoint refinement did; the fields above are its result")
    network_estimate: NetworkEstimatePublic | None = Field(
        None, description="the network's own estimate when refinement was asked for")
    mesh_glb_base64: str | None = Field(
        None, description="the body mesh and one camera per view as base64 GLB (the final "
                          "estimate); absent with mesh=none")
    timing: TimingPublic
    batch: BatchPublic
    model: dict[str, object] = Field(
        description="weights source; trained_on: synthetic, real, mixed, nothing (random "
                    "weights) or unknown; /info's warning says what that means")


class HealthResponse(BaseModel):
    status: Literal["ok"] = "ok"


class ReadyResponse(BaseModel):
    ready: bool
    detail: str


class InfoResponse(BaseModel):
    """What the service runs and its limits."""

    model: dict[str, object] = Field(description="weights, checkpoint, body model, config")
    warning: str | None = Field(description="set when the network has random weights or was "
                                            "trained on synthetic renders only")
    limits: dict[str, object]
    batching: dict[str, object]
    ready: bool
