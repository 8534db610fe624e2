"""`uhmr synth`: render a multi-view synthetic dataset of the default body into shards.

Sample ``i`` draws everything from ``numpy.random.default_rng([seed, i])``: betas ~ N(0, 1)
clipped, a pose from the prior of `model.data.poses`, a rig of 1..16 cameras from
`model.data.rig`, and per view the light, background, clutter, crop jitter and noise of
`model.data.appearance`. So a sample's bytes depend only on (config, seed, i), not on the
number of workers or on which shard it falls in.

Per view it stores the square crop (rendered straight into the crop camera ``A K``, where A
is the crop's affine, or cut from the rendered full image with `model.data.crop` when full
images are kept) and the ground truth: the root orientation in that camera's frame, the
H36M-17 joints in camera coordinates, the 2D joints in normalised crop coordinates (crop
px / crop size - 0.5), their visibility (inside the crop and in front of the camera), the
person box, the crop box, the camera (K, R, t) and ``cam_t``, the translation that puts the
body posed with the camera-frame root orientation (``transl=None``) into the camera frame.
A close-up view (`RigConfig.visible_height`, `model.data.rig`) is cut by its image's bottom
edge: its crop is drawn around the whole body's projection, as the keypoint model's full-body
region runs past the frame at inference, the crop's pixels outside the image are grey
(`PAD_VALUE`, what the service pads a photo's crop with), and its joints outside the image are
not visible.
`model.data.shards` stores them and reads them back as `MultiViewSample`s.
"""

import argparse
import dataclasses
import json
import logging
import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.config import SynthConfig, from_dict, to_dict
from model.data.appearance import (
    count_in_range,
    draw_shapes,
    part_colors,
    photometric_jitter,
    random_background,
    random_lighting,
)
from model.data.crop import (
    PAD_VALUE,
    CropTransform,
    crop_image,
    full_to_normalised,
    inside_image,
    points_in_image,
)
from model.data.poses import sample_pose, validate_pose_config
from model.data.render import Renderer
from model.data.rig import (
    BodyHeight,
    Camera,
    RigError,
    is_close_up,
    load_rig,
    sample_cameras,
    validate_rig,
)
from model.data.shards import (
    SampleRecord,
    SyntheticMultiView,
    write_manifest,
    write_shard,
)
from model.geometry.mesh import vertex_normals

logger = logging.getLogger(__name__)

__all__ = ["SyntheticMultiView", "SynthAssets", "generate_sample", "write_dataset"]

PER_VIEW_ARRAYS = ("global_orient", "joints3d", "joints2d", "joints2d_full", "joints_vis",
                   "cam_t", "k", "cam_rotation", "cam_translation", "image_size", "person_box",
                   "crop_center", "crop_side")
_FIT_STRIDE = 29  # every n-th vertex must project inside the image when cameras are fitted


class SynthError(ValueError):
    """A synthetic-data request that cannot be carried out (bad settings, output exists)."""


@dataclass
class SynthAssets:
    """What every sample reuses: the body model, its faces and its part colours."""

    body: Any  # model.body.smpl.SMPL (or any module with its forward, faces, lbs_weights)
    faces: np.ndarray  # (F, 3) int32
    colors: np.ndarray  # (M, 3) float32 part colours

    @classmethod
    def from_body(cls, body: Any) -> "SynthAssets":
        faces = body.faces.cpu().numpy().astype(np.int32)
        rest = pose_body(body, np.zeros(body.num_betas), np.tile(np.eye(3), (23, 1, 1)), np.eye(3))
        normals = vertex_normals(rest["vertices"], faces, dtype=np.float32, fallback=None)
        weights = body.lbs_weights.cpu().numpy()
        return cls(body, faces, part_colors(weights, rest["vertices"], normals))


def pose_body(body: Any, betas: np.ndarray, body_pose: np.ndarray, global_orient: np.ndarray
              ) -> dict[str, np.ndarray]:
    """One body in model coordinates (transl=None) as float64 NumPy arrays.

    Args:
        body: an `SMPL` (or any module with its forward).
        betas: (num_betas,) shape coefficients.
        body_pose: (23, 3, 3) rotation matrices.
        global_orient: (3, 3) root rotation.

    Returns:
        ``vertices`` (M, 3), ``joints`` (24, 3) and ``h36m_joints`` (17, 3), metres.
    """
    with torch.inference_mode():
        out = body(
            torch.as_tensor(betas, dtype=torch.float32)[None],
            torch.as_tensor(body_pose, dtype=torch.float32)[None],
            torch.as_tensor(global_orient, dtype=torch.float32)[None],
            None,
        )
    return {name: getattr(out, name)[0].double().numpy()
            for name in ("vertices", "joints", "h36m_joints")}


def _encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise SynthError("JPEG encoding failed")
    return buf.tobytes()


def _crop_transform(rng: np.random.Generator, config: SynthConfig, box: np.ndarray
                    ) -> CropTransform:
    """The jittered square crop around a tight person box (x1, y1, x2, y2)."""
    center = (box[:2] + box[2:]) / 2.0
    side = max(float(np.max(box[2:] - box[:2])), 2.0) * config.crop_expand
    side *= rng.uniform(1.0 - config.crop_scale_jitter, 1.0 + config.crop_scale_jitter)
    center = center + rng.uniform(-config.crop_shift_jitter, config.crop_shift_jitter, 2) * side
    return CropTransform((float(center[0]), float(center[1])), side, config.crop_size)


def person_box(camera: Camera, vertices: np.ndarray, clip: bool = True) -> np.ndarray:
    """Tight box (4,) ``x1, y1, x2, y2`` of the projected mesh, pixels.

    Args:
        camera: the view's camera.
        vertices: (M, 3) the posed mesh in world coordinates, metres.
        clip: clip the box to the image (the person as the photo shows it); False gives the
            whole body's box, also where the frame cuts it.
    """
    uv, _ = camera.project(vertices)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    if clip:
        width, height = camera.image_size
        lo = np.clip(lo, 0.0, [width - 1.0, height - 1.0])
        hi = np.clip(hi, 0.0, [width - 1.0, height - 1.0])
    return np.concatenate([lo, hi])


def _crop_box(camera: Camera, vertices: np.ndarray, box: np.ndarray) -> np.ndarray:
    """The box the crop is drawn around: the person box, or for a close-up the whole body's
    (as BlazePose's full-body region runs past the frame at inference)."""
    return person_box(camera, vertices, clip=False) if camera.visible_height < 1.0 else box


def _view_image(rng: np.random.Generator, config: SynthConfig, renderer: Renderer,
                k: np.ndarray, size: tuple[int, int], camera: Camera) -> np.ndarray:
    """Background + clutter, the body, occluders and camera noise for one image."""
    look = config.appearance
    width, height = size
    background = random_background(rng, width, height)
    draw_shapes(rng, background, count_in_range(rng, look.clutter), look.clutter_size)
    image = renderer.draw(k, size, camera.rotation, camera.translation,
                          random_lighting(rng, look), background, cull_back_faces=True).image
    if rng.random() < look.occluder_prob:
        draw_shapes(rng, image, count_in_range(rng, look.occluders), look.occluder_size)
    return photometric_jitter(rng, image, look)


def generate_sample(index: int, config: SynthConfig, assets: SynthAssets,
                    renderer: Renderer) -> SampleRecord:
    """Draw and render sample `index` (everything from ``default_rng([config.seed, index])``)."""
    rng = np.random.default_rng([config.seed, index])
    num_betas = int(assets.body.num_betas)
    betas = np.clip(rng.standard_normal(num_betas), -config.betas_clip, config.betas_clip)
    rest = pose_body(assets.body, betas, np.tile(np.eye(3), (23, 1, 1)), np.eye(3))
    pose = sample_pose(rng, config.pose, rest["joints"])
    posed = pose_body(assets.body, betas, pose.body_pose, pose.global_orient)
    vertices, h36m, root = posed["vertices"], posed["h36m_joints"], posed["joints"][0]
    center = (vertices.min(axis=0) + vertices.max(axis=0)) / 2.0
    standing = None
    if is_close_up(config.rig):
        crown = int(np.argmax(rest["vertices"][:, 1]))
        standing = BodyHeight(vertices[crown], float(np.ptp(rest["vertices"][:, 1])))
    cameras = sample_cameras(rng, config.rig, center, vertices[::_FIT_STRIDE], standing)
    normals = vertex_normals(vertices, assets.faces, dtype=np.float32, fallback=None)
    renderer.set_mesh(vertices, assets.faces, assets.colors, normals)

    views: dict[str, list[np.ndarray]] = {name: [] for name in PER_VIEW_ARRAYS}
    crops, fulls = [], []
    for camera in cameras:
        box = person_box(camera, vertices)
        transform = _crop_transform(rng, config, _crop_box(camera, vertices, box))
        if config.full_images:
            full = _view_image(rng, config, renderer, camera.k, camera.image_size, camera)
            crop = crop_image(full, transform, PAD_VALUE if camera.visible_height < 1.0 else 0)
            fulls.append(_encode_jpeg(full, config.jpeg_quality))
        else:
            crop_k = np.vstack([transform.matrix, [0.0, 0.0, 1.0]]) @ camera.k
            size = (config.crop_size, config.crop_size)
            crop = _view_image(rng, config, renderer, crop_k, size, camera)
            if camera.visible_height < 1.0:  # cut by the frame: padded as the service pads
                crop[~inside_image(transform, camera.image_size)] = PAD_VALUE
        crops.append(_encode_jpeg(crop, config.jpeg_quality))
        joints_cam = camera.to_camera(h36m)  # (17, 3)
        uv, depth = camera.project(h36m)
        normalised = full_to_normalised(uv, transform)  # (17, 2), px / crop - 0.5
        visible = (np.abs(normalised) <= 0.5).all(axis=1) & (depth > 0)
        if camera.visible_height < 1.0:  # also inside the image the crop was cut from
            visible &= points_in_image(uv, camera.image_size)
        views["global_orient"].append(camera.rotation @ pose.global_orient)
        views["joints3d"].append(joints_cam)
        views["joints2d"].append(normalised)
        views["joints2d_full"].append(uv)
        views["joints_vis"].append(visible.astype(np.float32))
        views["cam_t"].append(camera.to_camera(root[None])[0] - root)
        views["k"].append(camera.k)
        views["cam_rotation"].append(camera.rotation)
        views["cam_translation"].append(camera.translation)
        views["image_size"].append(np.array(camera.image_size, dtype=np.float64))
        views["person_box"].append(box)
        views["crop_center"].append(np.array(transform.center))
        views["crop_side"].append(np.array(transform.size))
    arrays = {name: np.stack(v).astype(np.float32) for name, v in views.items()}
    arrays["betas"] = betas.astype(np.float32)
    arrays["body_pose"] = pose.body_pose.astype(np.float32)
    arrays["world_global_orient"] = pose.global_orient.astype(np.float32)
    meta = {"index": index, "family": pose.family, "pose_tries": pose.tries,
            "num_views": len(cameras), "crop_size": config.crop_size, "rig": config.rig.name,
            "per_view_arrays": list(PER_VIEW_ARRAYS)}
    return SampleRecord(index=index, meta=meta, arrays=arrays, crops=crops, full_images=fulls)


# --- writing a dataset, in parallel ---

_WORKER: dict[str, Any] = {}


def _load_body(body_path: str | None) -> Any:
    from model.body.smpl import load_body_model

    return load_body_model(body_path)


def _init_worker(body_path: str | None, counter: Any) -> None:
    os.environ.setdefault("LP_NUM_THREADS", "0")  # one core each: parallelism is the workers
    torch.set_num_threads(1)  # also keeps the body's float32 sums independent of the machine
    _WORKER["assets"] = SynthAssets.from_body(_load_body(body_path))
    _WORKER["renderer"] = Renderer(samples=0)
    _WORKER["counter"] = counter


def _generate_shard(job: tuple[int, list[int], dict[str, Any], str]) -> dict[str, Any]:
    shard, indices, config_dict, out_dir = job
    config = from_dict(SynthConfig, config_dict)
    records = []
    for index in indices:
        records.append(generate_sample(index, config, _WORKER["assets"], _WORKER["renderer"]))
        if _WORKER["counter"] is not None:
            with _WORKER["counter"].get_lock():
                _WORKER["counter"].value += 1
    return write_shard(Path(out_dir), shard, records)


def validate_synth_config(config: SynthConfig) -> None:
    """Raise SynthError (or RigError) for settings that cannot produce a dataset."""
    if config.num_samples < 1 or config.samples_per_shard < 1:
        raise SynthError("num_samples and samples_per_shard must be >= 1")
    if not 16 <= config.crop_size <= 1024:
        raise SynthError(f"crop_size must be in 16..1024, got {config.crop_size}")
    if not 1 <= config.jpeg_quality <= 100:
        raise SynthError(f"jpeg_quality must be in 1..100, got {config.jpeg_quality}")
    validate_rig(config.rig)
    try:
        validate_pose_config(config.pose)
    except ValueError as exc:
        raise SynthError(str(exc)) from exc


def write_dataset(out_dir: str | Path, config: SynthConfig, workers: int = 1,
                  body_path: str | None = None, progress: bool = True) -> dict[str, Any]:
    """Generate ``config.num_samples`` samples into `out_dir` (must be empty or absent).

    Args:
        out_dir: the dataset directory to create.
        config: what to generate.
        workers: generation processes (1 = in this process).
        body_path: a SMPL-layout body file; None = the embedded default body.
        progress: show a tqdm bar.

    Returns:
        The manifest that was written.
    """
    from tqdm import tqdm

    validate_synth_config(config)
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise SynthError(f"{out} is not empty: choose a new directory")
    out.mkdir(parents=True, exist_ok=True)
    per = config.samples_per_shard
    jobs = [(s, list(range(start, min(start + per, config.num_samples))), to_dict(config),
             str(out)) for s, start in enumerate(range(0, config.num_samples, per))]
    started = time.perf_counter()
    bar = tqdm(total=config.num_samples, unit="sample", disable=not progress, desc="synth")
    if workers <= 1:
        _init_worker(body_path, None)
        shards = []
        for job in jobs:
            shards.append(_generate_shard(job))
            bar.update(len(job[1]))
    else:
        ctx = mp.get_context("spawn")  # a fresh GL context and torch per worker
        counter = ctx.Value("i", 0)
        with ctx.Pool(workers, initializer=_init_worker, initargs=(body_path, counter)) as pool:
            pending = pool.map_async(_generate_shard, jobs, chunksize=1)
            while not pending.ready():
                pending.wait(0.5)
                bar.update(counter.value - bar.n)
            shards = pending.get()
        bar.update(config.num_samples - bar.n)
    bar.close()
    meta = to_dict(config)
    manifest = write_manifest(out, meta, shards)
    elapsed = time.perf_counter() - started
    logger.info("%d samples, %d views, %.1f MB in %.1f s (%.2f samples/s, %.0f bytes/sample)",
                manifest["num_samples"], manifest["num_views_total"], manifest["bytes"] / 1e6,
                elapsed, manifest["num_samples"] / elapsed,
                manifest["bytes"] / manifest["num_samples"])
    return manifest


# --- command line ---


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="new dataset directory")
    parser.add_argument("--config", help="JSON file of SynthConfig fields (flags override it)")
    parser.add_argument("--num-samples", type=int, help="multi-view samples to generate")
    parser.add_argument("--seed", type=int, help="dataset seed (sample i uses [seed, i])")
    parser.add_argument("--rig", default=None,
                        help="camera rig: a preset (train, high, low, ring4, ring8, heldout) "
                             "or a JSON file of RigConfig fields")
    parser.add_argument("--views", type=int, nargs=2, metavar=("MIN", "MAX"),
                        help="cameras per sample, overriding the rig's range")
    parser.add_argument("--crop-size", type=int, help="stored crop side, pixels")
    parser.add_argument("--samples-per-shard", type=int, help="samples per tar shard")
    parser.add_argument("--jpeg-quality", type=int, help="JPEG quality 1..100")
    parser.add_argument("--full-images", action="store_true", default=None,
                        help="also render and store each view's full image")
    parser.add_argument("--body", help="SMPL-layout body file (default: the embedded body)")
    parser.add_argument("--workers", type=int, default=1, help="generation processes")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_from_args(args: argparse.Namespace) -> SynthConfig:
    """SynthConfig from defaults, then ``--config``, then the flags."""
    config = SynthConfig()
    if args.config:
        try:
            config = from_dict(SynthConfig, json.loads(Path(args.config).read_text()))
        except (OSError, ValueError, TypeError) as exc:
            raise SynthError(f"{args.config}: not a SynthConfig JSON file: {exc}") from exc
    overrides = {"num_samples": args.num_samples, "seed": args.seed, "crop_size": args.crop_size,
                 "samples_per_shard": args.samples_per_shard,
                 "jpeg_quality": args.jpeg_quality, "full_images": args.full_images}
    config = dataclasses.replace(config, **{k: v for k, v in overrides.items() if v is not None})
    rig = load_rig(args.rig) if args.rig else config.rig
    if args.views:
        rig = dataclasses.replace(rig, num_views=tuple(args.views))
    return dataclasses.replace(config, rig=rig)


def run(args: argparse.Namespace) -> int:
    try:
        config = config_from_args(args)
        write_dataset(args.out, config, workers=args.workers, body_path=args.body,
                      progress=not args.no_progress)
    except (SynthError, RigError) as exc:
        logger.error("%s", exc)
        return 2
    return 0
