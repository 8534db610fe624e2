"""Predictor: images (+ optional person boxes) -> `Reconstruction`s; and `uhmr reconstruct`.

The one door to the network for the service and the CLI. A request is a list of views of one
person. `Predictor.prepare` (CPU: person box, square crop, ImageNet normalisation) turns it into
a `PreparedRequest`; `Predictor.run` packs any number of prepared requests of any view counts
into one padded forward pass with a view mask and reads every request's result out again, so a
request's result does not depend on the requests that share its batch.

Frames and units (see `model.geometry.camera`): the body frame is SMPL's (metres, y up, facing
+z), posed with ``global_orient = I``. Each view v has a root orientation ``R_v`` (OpenCV camera
axes) and a translation ``cam_t``, so a body point X is seen at ``R_v (X - J0) + J0 + cam_t``
with J0 SMPL's root joint; as a rigid body-to-camera map that is ``X_cam = R_v X + t_v`` with
``t_v = cam_t + J0 - R_v J0``. Two cameras per view: the crop camera (focal 5000 px at a
256-pixel crop, principal point at the crop centre) and the full-image camera of CLIFF
(focal ``5000/256 * max(W, H)``, principal point at the image centre).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch

from model.data.crop import IMAGENET_MEAN, IMAGENET_STD, CropTransform, crop_image, square_box
from model.geometry.camera import (
    CROP_SIZE_PX,
    FOCAL_LENGTH_PX,
    cam_crop_to_full,
    crop_intrinsics_in_full_image,
    full_image_focal,
    intrinsics_matrix,
    project_to_crop,
)
from model.geometry.rotation import matrix_to_axis_angle
from model.inference.loading import LoadedModel, load_model

if TYPE_CHECKING:
    from model.inference.detection import PersonDetector

logger = logging.getLogger(__name__)

BoxSource = Literal["given", "detected", "full_image"]
Box = tuple[float, float, float, float]
BOX_EXPAND = 1.2  # crop side = BOX_EXPAND * longer side of the person box (as training)


_MEAN = np.asarray(IMAGENET_MEAN, dtype=np.float32)
_STD = np.asarray(IMAGENET_STD, dtype=np.float32)


def normalise_crop(crop: np.ndarray) -> torch.Tensor:
    """uint8 RGB (S, S, 3) -> float32 (3, S, S), ImageNet-normalised.

    The same float32 operations as `model.data.crop.normalise_image`, so the same bits, but in
    numpy: torch would open an OpenMP team in every preparing thread, whose spinning threads
    then compete with the forward pass for the cores.
    """
    x = crop.astype(np.float32) / np.float32(255.0)
    x = (x - _MEAN) / _STD
    return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))


class InferenceError(ValueError):
    """A view that cannot be reconstructed (bad image array or box); the message says why."""


@dataclass(frozen=True)
class PreparedView:
    """One view after cropping: what the network reads plus what maps results back."""

    crop: torch.Tensor  # (3, S, S) float32, ImageNet-normalised
    transform: CropTransform  # square crop box in the full image
    box: Box  # person box used, full-image pixels (x1, y1, x2, y2)
    box_source: BoxSource
    image_size: tuple[int, int]  # full image (W, H), pixels, EXIF orientation applied


@dataclass(frozen=True)
class PreparedRequest:
    """The views of one person, ready for `Predictor.run`."""

    views: tuple[PreparedView, ...]

    @property
    def num_views(self) -> int:
        return len(self.views)


@dataclass
class CameraEstimate:
    """One camera model of one view; OpenCV axes, metres and pixels."""

    translation: np.ndarray  # (3,) cam_t: added to the body posed with the view's root orientation
    intrinsics: np.ndarray  # (3, 3) K, pixels of the image it refers to
    body_to_camera_translation: np.ndarray  # (3,) t in X_cam = R X_body + t


@dataclass
class ViewReconstruction:
    """Per-view results. Shapes: J = 17 H36M joints."""

    image_size: tuple[int, int]  # (W, H) pixels
    box: Box  # person box used, full-image pixels
    box_source: BoxSource
    crop_box: Box  # the square crop box, full-image pixels (may leave the image)
    global_orient: np.ndarray  # (3, 3) root orientation in this camera = body-to-camera rotation
    weak_cam: np.ndarray  # (3,) (s, tx, ty) in normalised crop coordinates
    crop_camera: CameraEstimate  # intrinsics in 256-pixel crop coordinates
    crop_intrinsics_full_image: np.ndarray  # (3, 3) the crop camera's exact K in full-image px
    full_image_camera: CameraEstimate  # CLIFF camera, intrinsics in full-image pixels
    keypoints_2d: np.ndarray  # (J, 2) full-image pixels (crop camera, mapped exactly)
    joints_3d: np.ndarray  # (J, 3) in the full-image camera's frame, metres


@dataclass
class Reconstruction:
    """One person from V views: shared body, per-view cameras. M vertices, F faces."""

    betas: np.ndarray  # (10,)
    body_pose: np.ndarray  # (23, 3, 3) rotation matrices, parent-relative
    vertices: np.ndarray  # (M, 3) body frame (global_orient = I), metres
    faces: np.ndarray  # (F, 3) int64
    joints_3d: np.ndarray  # (17, 3) H36M joints in the body frame, metres
    root_joint: np.ndarray  # (3,) SMPL joint 0 (pelvis) in the body frame, metres
    views: list[ViewReconstruction]

    @property
    def body_pose_aa(self) -> np.ndarray:
        """(23, 3) axis-angle, radians."""
        aa: np.ndarray = matrix_to_axis_angle(torch.from_numpy(self.body_pose)).numpy()
        return aa

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready parameters (no mesh); the layout of the service's response."""
        return reconstruction_to_dict(self)


def _as_box(box: Sequence[float], where: str) -> Box:
    values = [float(v) for v in box]
    if len(values) != 4 or not all(np.isfinite(values)):
        raise InferenceError(f"{where}: a box is 4 finite numbers [x1, y1, x2, y2], got {box}")
    x1, y1, x2, y2 = values
    if not (x2 > x1 and y2 > y1):
        raise InferenceError(f"{where}: box {values} needs x2 > x1 and y2 > y1")
    return (x1, y1, x2, y2)


class Predictor:
    """Runs a U-HMR network and a body model on requests of any view counts.

    Args:
        loaded: the network, body model and their description (see `model.loading`).
        device: torch device for the forward pass.
        detector: finds a person box when a view has none; None uses the full image.
        channels_last: store conv weights channels-last (NHWC): oneDNN's preferred layout,
            about 1.3x faster on CPU here; results change only by float rounding.
    """

    def __init__(
        self,
        loaded: LoadedModel,
        device: str = "cpu",
        detector: PersonDetector | None = None,
        channels_last: bool = True,
    ) -> None:
        self.loaded = loaded
        self.device = torch.device(device)
        self.network = loaded.network.to(self.device).eval()
        if channels_last:  # what Module.to(memory_format=...) does, in typed form
            for param in self.network.parameters():
                if param.dim() == 4:
                    param.data = param.data.contiguous(memory_format=torch.channels_last)
        self.body = loaded.body.to(self.device).eval()
        self.input_size = int(loaded.input_size)
        self.detector = detector
        faces = loaded.body.faces
        if not isinstance(faces, torch.Tensor):
            raise InferenceError("the body model has no faces tensor")
        self._faces = faces.detach().cpu().numpy().astype(np.int64)

    @classmethod
    def from_files(
        cls,
        checkpoint: Path | None = None,
        official_checkpoint: Path | None = None,
        body_model: Path | None = None,
        network_config: str | None = None,
        device: str = "cpu",
        detector: PersonDetector | None = None,
    ) -> Predictor:
        """Load weights (ours, official, the demo checkpoint, or random) and the body model."""
        loaded = load_model(checkpoint, official_checkpoint, body_model, network_config)
        return cls(loaded, device=device, detector=detector)

    # ---- preparation (CPU, thread-safe) -------------------------------------------------

    def prepare(
        self, images: Sequence[np.ndarray], boxes: Sequence[Sequence[float] | None] | None = None
    ) -> PreparedRequest:
        """Choose each view's box (given, detected or the full image) and crop it.

        Args:
            images: V images, each (H, W, 3) uint8 RGB, EXIF orientation already applied.
            boxes: None, or V entries each [x1, y1, x2, y2] in that image's pixels, or None.

        Returns:
            The prepared request.
        """
        if len(images) == 0:
            raise InferenceError("a request needs at least one view")
        if boxes is not None and len(boxes) != len(images):
            raise InferenceError(f"got {len(boxes)} boxes for {len(images)} images")
        views = []
        for i, image in enumerate(images):
            if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                raise InferenceError(f"view {i}: need (H, W, 3) uint8 RGB, got {image.shape}")
            h, w = image.shape[:2]
            given = None if boxes is None else boxes[i]
            source: BoxSource
            if given is not None:
                box, source = _as_box(given, f"view {i}"), "given"
            else:
                found = self.detector(image) if self.detector is not None else None
                if found is not None:
                    box, source = _as_box(found, f"view {i} (detector)"), "detected"
                else:
                    box, source = (0.0, 0.0, float(w), float(h)), "full_image"
            transform = square_box(box, self.input_size, expand=BOX_EXPAND)
            crop = normalise_crop(crop_image(image, transform))
            views.append(PreparedView(crop, transform, box, source, (w, h)))
        return PreparedRequest(tuple(views))

    # ---- the batched forward pass -------------------------------------------------------

    @torch.inference_mode()
    def run(self, requests: Sequence[PreparedRequest]) -> list[Reconstruction]:
        """One forward pass over all requests (padded to the largest view count)."""
        if not requests:
            return []
        b = len(requests)
        v_max = max(r.num_views for r in requests)
        s = self.input_size
        images = torch.zeros(b, v_max, 3, s, s)
        view_mask = torch.zeros(b, v_max, dtype=torch.bool)
        centers = torch.zeros(b, v_max, 2, dtype=torch.float64)
        sizes = torch.ones(b, v_max, dtype=torch.float64)
        image_size = torch.ones(b, v_max, 2, dtype=torch.float64)
        for i, req in enumerate(requests):
            for j, view in enumerate(req.views):
                images[i, j] = view.crop
                view_mask[i, j] = True
                centers[i, j] = torch.tensor(view.transform.center)
                sizes[i, j] = view.transform.size
                image_size[i, j] = torch.tensor(view.image_size, dtype=torch.float64)
        out = self.network(images.to(self.device), view_mask.to(self.device))
        eye = torch.eye(3, device=self.device).expand(b, 3, 3)
        body = self.body(betas=out.betas, body_pose=out.body_pose, global_orient=eye)

        # Post-processing in float64 on the CPU: cheap, and exact enough to compare batches.
        rot = out.global_orient.double().cpu()  # (B, V, 3, 3)
        cam = out.cam.double().cpu()  # (B, V, 3)
        cam_t = out.cam_t.double().cpu()  # (B, V, 3)
        joints = body.h36m_joints.double().cpu()  # (B, 17, 3) body frame
        root = body.joints[:, 0].double().cpu()  # (B, 3)
        # The view's posed joints without translation: R (X - J0) + J0.
        posed = (joints - root[:, None])[:, None] @ rot.transpose(-1, -2) + root[:, None, None]
        norm_2d = project_to_crop(posed, cam_t)  # (B, V, 17, 2), px/256 - 0.5
        keypoints = centers[:, :, None] + sizes[..., None, None] * norm_2d  # full-image px
        focal = full_image_focal(image_size)  # (B, V)
        full_t = cam_crop_to_full(cam, centers, sizes, image_size, focal)  # (B, V, 3)
        root_shift = root[:, None] - (rot @ root[:, None, :, None])[..., 0]  # J0 - R J0
        k_full = intrinsics_matrix(focal, image_size / 2.0)
        k_crop_full = crop_intrinsics_in_full_image(centers, sizes)
        k_crop = intrinsics_matrix(
            torch.tensor(FOCAL_LENGTH_PX, dtype=torch.float64),
            torch.full((2,), CROP_SIZE_PX / 2.0, dtype=torch.float64),
        ).numpy()

        results = []
        vertices = body.vertices.float().cpu().numpy()
        for i, req in enumerate(requests):
            views = []
            for j, view in enumerate(req.views):
                views.append(ViewReconstruction(
                    image_size=view.image_size,
                    box=view.box,
                    box_source=view.box_source,
                    crop_box=view.transform.box_xyxy,
                    global_orient=rot[i, j].numpy(),
                    weak_cam=cam[i, j].numpy(),
                    crop_camera=CameraEstimate(
                        cam_t[i, j].numpy(), k_crop, (cam_t[i, j] + root_shift[i, j]).numpy()
                    ),
                    crop_intrinsics_full_image=k_crop_full[i, j].numpy(),
                    full_image_camera=CameraEstimate(
                        full_t[i, j].numpy(), k_full[i, j].numpy(),
                        (full_t[i, j] + root_shift[i, j]).numpy(),
                    ),
                    keypoints_2d=keypoints[i, j].numpy(),
                    joints_3d=(posed[i, j] + full_t[i, j]).numpy(),
                ))
            results.append(Reconstruction(
                betas=out.betas[i].double().cpu().numpy(),
                body_pose=out.body_pose[i].double().cpu().numpy(),
                vertices=vertices[i],
                faces=self._faces,
                joints_3d=joints[i].numpy(),
                root_joint=root[i].numpy(),
                views=views,
            ))
        return results

    def predict(
        self, images: Sequence[np.ndarray], boxes: Sequence[Sequence[float] | None] | None = None
    ) -> Reconstruction:
        """`prepare` + `run` for one request."""
        return self.run([self.prepare(images, boxes)])[0]

    def warm_up(self, view_counts: Sequence[int] = (1, 3)) -> None:
        """Run one batch of grey images so the first real request is not the slow one."""
        grey = np.full((self.input_size, self.input_size, 3), 127, dtype=np.uint8)
        box = (0.0, 0.0, float(self.input_size), float(self.input_size))
        self.run([self.prepare([grey] * v, [box] * v) for v in view_counts])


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
            "global_orient_aa": _rows(
                matrix_to_axis_angle(torch.from_numpy(v.global_orient)).numpy()),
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
        })
    return {
        "betas": _rows(rec.betas),
        "body_pose_aa": _rows(rec.body_pose_aa),
        "body_pose_rotmat": _rows(rec.body_pose),
        "joints_3d_body": _rows(rec.joints_3d),
        "root_joint": _rows(rec.root_joint),
        "views": views,
    }
