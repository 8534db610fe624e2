"""Predictor: images (+ optional person boxes) -> `Reconstruction`s; and `uhmr reconstruct`.

The one door to the network for the service and the CLI; `Predictor.from_spec` builds it from
a `ModelSpec`. A request is a list of views of one person. `Predictor.prepare` (CPU: person box,
`model.inference.locate`; square crop and ImageNet normalisation, `crop_view`) turns it into a
`PreparedRequest`; `Predictor.run` packs any number of prepared requests of any view counts
into one padded forward pass with a view mask and reads every request's result out again, so a
request's result does not depend on the requests that share its batch. Its steps pass frozen
dataclasses (`model.inference.batch`): `pack` -> `PackedBatch`, `Predictor.forward` ->
`BatchEstimate`, `model.inference.refinement.refine` -> `RefinedEstimate`,
`model.inference.readout.pose` -> `PosedBatch`, `model.inference.readout.unpack` ->
`Reconstruction`s.

Frames and units (see `model.geometry.camera`): the body frame is SMPL's (metres, y up, facing
+z), posed with ``global_orient = I``. Each view v has a root orientation ``R_v`` (OpenCV camera
axes) and a translation ``cam_t``, so a body point X is seen at ``R_v (X - J0) + J0 + cam_t``
with J0 SMPL's root joint; as a rigid body-to-camera map that is ``X_cam = R_v X + t_v`` with
``t_v = cam_t + J0 - R_v J0``. Two cameras per view: the crop camera (focal 5000 px at a
256-pixel crop, principal point at the crop centre) and the full-image camera of CLIFF
(focal ``5000/256 * max(W, H)``, principal point at the image centre); they convert in one
place, `model.inference.cameras`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from model.body.smpl import SMPL
from model.data.crop import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    PAD_VALUE,
    CropTransform,
    crop_image,
    square_box,
)
from model.inference.batch import BatchEstimate, PackedBatch, pack
from model.inference.boxes import Box, as_box
from model.inference.choices import Precision, RefineMode, should_refine
from model.inference.detection import KEYPOINT_MAX_SIDE, build_detectors
from model.inference.disagreement import forward_with_disagreement
from model.inference.errors import InferenceError
from model.inference.images import MIN_IMAGE_SIDE_PX, decode_image
from model.inference.loading import LoadedModel, autocast_dtype, load_model
from model.inference.locate import locate_person
from model.inference.outputs import Reconstruction
from model.inference.prepared import PreparedRequest, PreparedView
from model.inference.readout import pose, unpack
from model.inference.refinement import KeypointStage, refine
from model.inference.spec import ModelSpec

if TYPE_CHECKING:
    from model.inference.detection import KeypointDetector, PersonDetector

logger = logging.getLogger(__name__)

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


def crop_view(image: np.ndarray, box: Box, full_size: tuple[int, int],
              input_size: int) -> tuple[torch.Tensor, CropTransform]:
    """The network's input of one view: the square ``BOX_EXPAND`` x `box` crop, grey
    (`PAD_VALUE`) beyond the image.

    Args:
        image: (h, w, 3) uint8 RGB, possibly a reduced decode of the (W, H) = `full_size`
            image.
        box: the person box, full-image pixels.
        full_size: the full image's (W, H), pixels.
        input_size: the network's crop side S, pixels.

    Returns:
        The crop, (3, S, S) float32 ImageNet-normalised, and its transform in full-image
        pixels.
    """
    w, h = full_size
    sx, sy = image.shape[1] / w, image.shape[0] / h  # decoded pixels per full-image pixel
    transform = square_box(box, input_size, expand=BOX_EXPAND)
    crop_transform = transform
    if (sx, sy) != (1.0, 1.0):
        # The same square in the decoded image's pixels (pixel centres scale about -0.5: a
        # 2:1 DCT decode averages full pixels 2i and 2i+1 into pixel i).
        cx, cy = transform.center
        crop_transform = CropTransform(
            ((cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5),
            transform.size * (sx + sy) / 2.0, input_size,
        )
    return normalise_crop(crop_image(image, crop_transform, PAD_VALUE)), transform


def _no_mark(step: str) -> None:
    """`Predictor.run`'s step marks when nobody keeps the clock."""


class Predictor:
    """Runs a U-HMR network and a body model on requests of any view counts.

    Args:
        loaded: the network, body model and their description (see `model.loading`).
        device: torch device for the forward pass.
        detector: finds a person box when a view has none; None uses the full image.
        keypoints: a keypoint model (`model.keypoints.BlazePose`); it is then the person
            detector for views without a box (their keypoints come with it), and it reads the
            given box of the others when `prepare` is asked for keypoints.
        channels_last: store conv weights channels-last (NHWC): oneDNN's preferred layout,
            about 1.3x faster on CPU here; results change only by float rounding.
        precision: dtype of the network's forward pass: ``float32`` (no autocast), or
            ``float16`` / ``bfloat16`` under `torch.autocast` on `device`
            (`model.inference.loading.autocast_dtype`). The body model, the geometry, the
            refinement and the results stay float32 / float64.

    Raises:
        ModelLoadError: a precision `device` cannot autocast to.
    """

    def __init__(
        self,
        loaded: LoadedModel,
        device: str = "cpu",
        detector: PersonDetector | None = None,
        keypoints: KeypointDetector | None = None,
        channels_last: bool = True,
        precision: Precision = "float32",
    ) -> None:
        self.loaded = loaded
        self.device = torch.device(device)
        self.precision = precision
        self._autocast = autocast_dtype(self.device, precision)  # None: float32, no autocast
        self.network = loaded.network.to(self.device).eval()
        if channels_last:  # what Module.to(memory_format=...) does, in typed form
            for param in self.network.parameters():
                if param.dim() == 4:
                    param.data = param.data.contiguous(memory_format=torch.channels_last)
        self.body = loaded.body.to(self.device).eval()
        self.input_size = int(loaded.input_size)
        self.detector = detector
        self.keypoints = keypoints
        # refinement needs keypoints, and the body's own buffers (an SMPL module)
        self.refiner = (KeypointStage(self.body) if keypoints is not None
                        and isinstance(self.body, SMPL) else None)
        faces = loaded.body.faces
        if not isinstance(faces, torch.Tensor):
            raise InferenceError("the body model has no faces tensor")
        self._faces = faces.detach().cpu().numpy().astype(np.int64)

    @classmethod
    def from_spec(cls, spec: ModelSpec) -> Predictor:
        """Load the weights and the body model `spec` names (ours, official with its
        experiment YAML, the demo checkpoint, or random: `model.inference.loading`), build its
        person detector (`model.inference.detection.build_detectors`) and the Predictor on
        its device, in its precision.

        Raises:
            ModelLoadError: a file that cannot be used, or a precision the device cannot
                autocast to (checked before the weights load).
        """
        autocast_dtype(torch.device(spec.device), spec.precision)
        loaded = load_model(spec.checkpoint, spec.official_checkpoint, spec.body_model,
                            spec.network_config, spec.official_config)
        person, keypoints = build_detectors(spec.detector)
        return cls(loaded, device=spec.device, detector=person, keypoints=keypoints,
                   precision=spec.precision)

    @classmethod
    def from_files(cls, **fields: Any) -> Predictor:
        """`from_spec` of ``ModelSpec(**fields)``, with no person detector unless `detector`
        is named: the short form of the tests' predictors."""
        spec = ModelSpec(**fields) if "detector" in fields else ModelSpec(detector="none",
                                                                          **fields)
        return cls.from_spec(spec)

    def should_refine(self, asked: RefineMode | None, default: RefineMode) -> bool:
        """Whether a request is refined (the service and `uhmr reconstruct` ask here): the one
        rule, `model.inference.choices.should_refine`, with this predictor's keypoint model.

        Asked explicitly without a keypoint model, the answer is still True: the request is then
        served unrefined and its report says ``no_keypoint_model`` (the caller may say so too).
        """
        return should_refine(asked, default, keypoint_model=self.keypoints is not None)

    # ---- preparation (CPU, thread-safe) -------------------------------------------------

    def decode_scale(self, full_size: tuple[int, int], box: Sequence[float] | None) -> float:
        """The smallest image scale (<= 1) a view can be decoded at without losing detail.

        With a box: the crop (``BOX_EXPAND`` x its longer side) still spans the network's
        input size (and the keypoint model's region, 1.36x the box, its 256-pixel input).
        Without one: the keypoint model's or the detector's working resolution, or, with
        neither, the full-image crop at the input size.
        """
        w, h = full_size
        if box is not None:
            side = BOX_EXPAND * max(float(box[2]) - float(box[0]), float(box[3]) - float(box[1]))
        elif self.keypoints is not None:
            return min(1.0, KEYPOINT_MAX_SIDE / max(w, h))
        elif self.detector is not None:
            max_side = getattr(self.detector, "max_side", None)
            return 1.0 if max_side is None else min(1.0, float(max_side) / max(w, h))
        else:
            side = BOX_EXPAND * max(w, h)
        return min(1.0, self.input_size / max(side, 1.0))

    def prepare_files(
        self,
        files: Sequence[bytes],
        boxes: Sequence[Sequence[float] | None] | None = None,
        max_pixels: int = 25_000_000,
        before_view: Callable[[str], None] | None = None,
        with_keypoints: bool = False,
        refine: bool = False,
    ) -> PreparedRequest:
        """Decode image files and `prepare` them: the one path of the service and the CLI.

        Each JPEG is decoded at the smallest DCT scale its crop (or the detector) can use
        (`decode_scale`); boxes and results stay in full-image pixels.

        Args:
            files: V encoded images (JPEG, PNG or WebP, judged from the bytes).
            boxes: None, or V entries each [x1, y1, x2, y2] in full-image pixels (EXIF
                orientation applied), or None to detect.
            max_pixels: cap on each image's width x height, read from its header.
            before_view: called with ``"decoding"`` / ``"detection"`` before each view's step
                (`prepare` too); it may raise to stop (the service: the deadline passed).
            with_keypoints: also run the keypoint model inside given boxes (see `prepare`).
            refine: refine the estimate to the keypoints (see `prepare`).

        Raises:
            InferenceError: the first bad view, with its code and index.
        """
        if boxes is not None and len(boxes) != len(files):
            raise InferenceError(f"got {len(boxes)} boxes for {len(files)} images",
                                 "boxes_wrong_count", None, "box")
        images, sizes = [], []
        for i, data in enumerate(files):
            box = None if boxes is None else boxes[i]
            if box is not None:
                box = as_box(box, i)

            def scale(size: tuple[int, int], box: Box | None = box) -> float:
                return self.decode_scale(size, box)

            if before_view is not None:
                before_view("decoding")
            decoded = decode_image(data, max_pixels, reduction=scale, view=i)
            images.append(decoded.pixels)
            sizes.append(decoded.size)
        return self.prepare(images, boxes, full_sizes=sizes, before_view=before_view,
                            with_keypoints=with_keypoints, refine=refine)

    def prepare(
        self,
        images: Sequence[np.ndarray],
        boxes: Sequence[Sequence[float] | None] | None = None,
        full_sizes: Sequence[tuple[int, int]] | None = None,
        before_view: Callable[[str], None] | None = None,
        with_keypoints: bool = False,
        refine: bool = False,
    ) -> PreparedRequest:
        """Choose each view's box (given, detected or the full image) and crop it (around the
        whole body's box where the keypoint model detected it, also past the image's edge:
        `model.inference.locate`).

        Args:
            images: V images, each (h, w, 3) uint8 RGB, EXIF orientation already applied.
            boxes: None, or V entries each [x1, y1, x2, y2] in full-image pixels, or None.
            full_sizes: per view the full image's (W, H) when `images` are reduced decodes
                (e.g. JPEG DCT scaling, see `decode_scale`); None when they are full size.
                Boxes, cameras and keypoints always refer to the full image.
            before_view: called with ``"detection"`` before each view's box is detected and
                cropped; it may raise to stop.
            with_keypoints: run the keypoint model inside the given boxes too (about 50 ms a
                view on a CPU core); views without a box get keypoints whenever the keypoint
                model is their detector.
            refine: after the forward pass, fit the shared body and each view's camera to the
                views' keypoints (`model.refine`); implies `with_keypoints`. Without a
                keypoint model the request is served unrefined and says why.

        Returns:
            The prepared request.

        Raises:
            InferenceError: a bad image array or box (``image_too_small``,
                ``box_outside_image``, ``box_too_small``, ...), naming the view.
        """
        if len(images) == 0:
            raise InferenceError("a request needs at least one view", "no_views", None,
                                 "request")
        if boxes is not None and len(boxes) != len(images):
            raise InferenceError(f"got {len(boxes)} boxes for {len(images)} images",
                                 "boxes_wrong_count", None, "box")
        if full_sizes is not None and len(full_sizes) != len(images):
            raise InferenceError(f"got {len(full_sizes)} image sizes for {len(images)} images",
                                 "invalid_view", None, "request")
        views = []
        for i, image in enumerate(images):
            if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                raise InferenceError(f"need (H, W, 3) uint8 RGB, got {image.shape}",
                                     "invalid_view", i)
            h_img, w_img = image.shape[:2]
            w, h = full_sizes[i] if full_sizes is not None else (w_img, h_img)
            if min(w, h) < MIN_IMAGE_SIDE_PX or min(w_img, h_img) < 1:
                raise InferenceError(f"image is {w}x{h} pixels; both sides must be at least "
                                     f"{MIN_IMAGE_SIDE_PX}", "image_too_small", i)
            if w_img > w or h_img > h:
                raise InferenceError(f"image {w_img}x{h_img} is larger than {w}x{h}",
                                     "invalid_view", i)
            if before_view is not None:
                before_view("detection")
            given = None if boxes is None else boxes[i]
            found = locate_person(image, given, (w, h), i, self.keypoints, self.detector,
                                  with_keypoints or refine)
            crop, transform = crop_view(image, found.crop_box, (w, h), self.input_size)
            views.append(PreparedView(crop, transform, found.box, found.source, (w, h),
                                      found.keypoints, found.truncated, found.people))
        return PreparedRequest(tuple(views), refine=refine)

    # ---- the batched forward pass -------------------------------------------------------

    @torch.inference_mode()
    def run(self, requests: Sequence[PreparedRequest],
            mark: Callable[[str], None] | None = None) -> list[Reconstruction]:
        """One forward pass over all requests (padded to the largest view count), in steps
        that pass frozen dataclasses (`model.inference.batch`): pack, forward, refine, pose,
        unpack.

        `mark`, given, is called with ``"forward"`` before the packing and the network and
        again before the read-out (pose, unpack), and with ``"refinement"`` before the fit:
        the service's clock of each step's cost (`service.forecast`).
        """
        if not requests:
            return []
        step = mark if mark is not None else _no_mark
        step("forward")
        batch = pack(requests, self.input_size)
        network = self.forward(batch, disagreement=self.judges_views(requests))
        step("refinement")
        refined = refine(self.refiner, requests, network, batch.frames, batch.view_mask)
        step("forward")
        posed = pose(self.body, self.device, refined.estimate, batch.frames)
        return unpack(requests, refined, posed, batch.frames, self._faces)

    def judges_views(self, requests: Sequence[PreparedRequest]) -> bool:
        """Whether some request's refinement may judge its views' consistency with each
        view's single-view body as evidence (`model.inference.disagreement`)."""
        cfg = self.refiner.refiner.config if self.refiner is not None else None
        return (cfg is not None and bool(cfg.consistency_thresholds)
                and cfg.consistency_disagreement[0] != 0.0
                and any(r.refine and r.num_views >= cfg.consistency_min_views for r in requests))

    def forward(self, batch: PackedBatch, disagreement: bool = False) -> BatchEstimate:
        """The network on a packed batch, on the device in the Predictor's precision; its
        estimate comes back in float64 on the CPU, whatever that precision; with
        `disagreement`, each view's single-view body against the fused one too."""
        images, view_mask = batch.images.to(self.device), batch.view_mask.to(self.device)
        with (nullcontext() if self._autocast is None  # float32: the weights' own, no autocast
              else torch.autocast(self.device.type, dtype=self._autocast)):
            out, apart = (forward_with_disagreement(self.network, images, view_mask, self.body)
                          if disagreement else (self.network(images, view_mask), None))
        return BatchEstimate(
            betas=out.betas.double().cpu(),  # (B, 10)
            body_pose=out.body_pose.double().cpu(),  # (B, 23, 3, 3)
            global_orient=out.global_orient.double().cpu(),  # (B, V, 3, 3)
            cam=out.cam.double().cpu(),  # (B, V, 3)
            disagreement_mm=apart,  # (B, V) or None
        )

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

