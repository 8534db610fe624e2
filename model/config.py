"""Every model, data and training default in one place.

Frozen dataclasses, one comment per field. A module takes its own sub-config, never the root.
Configs are saved inside every checkpoint (`to_dict` / `from_dict`) so a checkpoint rebuilds
its own model. Sections are owned by the package that reads them.
"""

from dataclasses import asdict, dataclass, fields, is_dataclass
from typing import Any, TypeVar

T = TypeVar("T")


def to_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (nested) config dataclass."""
    return asdict(config)


def from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Rebuild a (nested) config dataclass; unknown keys are an error, missing keys default."""
    names = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
    unknown = set(data) - set(names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields: {sorted(unknown)}")
    kwargs = {}
    for key, value in data.items():
        ftype = names[key].type
        if isinstance(ftype, type) and is_dataclass(ftype) and isinstance(value, dict):
            value = from_dict(ftype, value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[key] = value
    return cls(**kwargs)


# --- Network (owner: model/networks) ---
# Official sizes are the defaults (reference §2): ResNet-50 or ViT-H, decoder depth 6, 8 heads of
# 64, width 1024, CPE width 1024. `demo_config()` is the small CPU-trainable preset.


@dataclass(frozen=True)
class ResNetConfig:
    """ResNet encoder with torchvision's layout and parameter names (stride on the 3x3 conv)."""

    depth: int = 50  # 18 or 34 (basic blocks), 50 (bottlenecks)
    width: int = 64  # stem channels; stages are width*(1,2,4,8) (x4 for 50); torchvision = 64


@dataclass(frozen=True)
class ViTConfig:
    """ViTPose-style ViT (reference §2.2): no cls token, ``pos_embed`` with one extra slot."""

    embed_dim: int = 1280  # token width
    depth: int = 32  # transformer blocks
    num_heads: int = 16  # attention heads
    mlp_ratio: float = 4.0  # MLP hidden width / embed_dim
    patch_size: int = 16  # patch side, pixels
    patch_padding: int = 2  # zero padding of the patch conv (ViTPose's ``4 + 2*(ratio//2-1)``)
    drop_path_rate: float = 0.55  # stochastic depth of the last block, linear from 0 (train only)


VIT_SIZES = {  # ViTPose sizes; drop-path rates as in ViTPose / the official ViT-H
    "small": ViTConfig(embed_dim=384, depth=12, num_heads=12, drop_path_rate=0.1),
    "base": ViTConfig(embed_dim=768, depth=12, num_heads=12, drop_path_rate=0.3),
    "large": ViTConfig(embed_dim=1024, depth=24, num_heads=16, drop_path_rate=0.5),
    "huge": ViTConfig(embed_dim=1280, depth=32, num_heads=16, drop_path_rate=0.55),
}


@dataclass(frozen=True)
class BackboneConfig:
    """The per-view image encoder; `kind` says which of the two sub-configs is built."""

    kind: str = "resnet"  # "resnet" or "vit"
    resnet: ResNetConfig = ResNetConfig()  # used when kind == "resnet"
    vit: ViTConfig = ViTConfig()  # used when kind == "vit"


@dataclass(frozen=True)
class DecoderConfig:
    """AVF's pre-norm transformer decoder (reference §2.4): self-, cross-attention, FF per layer."""

    dim: int = 1024  # query token width
    depth: int = 6  # layers
    heads: int = 8  # attention heads
    dim_head: int = 64  # width per head
    mlp_dim: int = 1024  # feed-forward hidden width
    dropout: float = 0.0  # attention-weight and feed-forward dropout, train mode only


@dataclass(frozen=True)
class PositionConfig:
    """Multi-view sine position embedding over (view, row, column) + its 1x1-conv adapter (§2.3)."""

    enabled: bool = True  # False: no position embedding; the body is then view-order invariant
    hidden_mult: int = 4  # adapter hidden width = hidden_mult * feature channels (official 4)
    temperature: float = 10000.0  # sine frequency base


@dataclass(frozen=True)
class CameraHeadConfig:
    """CPE (§2.6): pooled feature -> Linear -> Dropout -> Linear -> Dropout, then readouts."""

    hidden_dim: int = 1024  # width of fc1 and fc2 (hard-coded 1024 in the official code)
    dropout: float = 0.5  # after fc1 and after fc2, train mode only
    activation: str = "none"  # after fc1 and fc2: CAMERA_ACTIVATIONS; "none" = official (affine)


CAMERA_ACTIVATIONS = ("none", "gelu")


@dataclass(frozen=True)
class MLPHeadConfig:
    """SPIN-style iterative regressor of the MLP variants (a) and (c)."""

    hidden_dim: int = 1024  # width of fc1 and fc2
    dropout: float = 0.5  # after fc1 and after fc2, train mode only
    iterations: int = 3  # IEF iterations (the official code silently ran n_views of them)


HEAD_KINDS = ("concat_mlp", "camera_tokens", "attention_mlp", "uhmr")  # Table 1 (a)-(d)


@dataclass(frozen=True)
class UHMRConfig:
    """The whole network: backbone + one of the Table 1 heads. Saved inside every checkpoint."""

    backbone: BackboneConfig = BackboneConfig()  # per-view image encoder
    image_size: int = 256  # side of the square input crop, pixels (a ViT reads its central 3/4)
    head: str = "uhmr"  # HEAD_KINDS: (a) concat_mlp (b) camera_tokens (c) attention_mlp (d) uhmr
    decoder: DecoderConfig = DecoderConfig()  # heads (b) and (d)
    position: PositionConfig = PositionConfig()  # heads (b) and (d)
    camera: CameraHeadConfig = CameraHeadConfig()  # CPE of heads (c) and (d)
    mlp: MLPHeadConfig = MLPHeadConfig()  # heads (a) and (c)
    num_views: int = 0  # the one view count heads (a) and (b) are built for; 0 for (c), (d)
    mean_params_path: str | None = None  # SPIN smpl_mean_params.npz; None = embedded default


def official_resnet50_config() -> UHMRConfig:
    """The official ``resnet50_pos.yaml`` network: ResNet-50 + U-HMR head (context 2048)."""
    return UHMRConfig(backbone=BackboneConfig(kind="resnet", resnet=ResNetConfig(depth=50)))


def official_vit_huge_config() -> UHMRConfig:
    """The official ``vit_pos_trans_encoder.yaml`` network: ViT-H/16 + U-HMR head."""
    return UHMRConfig(backbone=BackboneConfig(kind="vit", vit=VIT_SIZES["huge"]))


def demo_config() -> UHMRConfig:
    """Small preset trainable from scratch on a 2-core CPU: 5.67M parameters (11 MB in fp16).

    A half-width ResNet-18 at 128 px gives 256-channel 4x4 maps; a 3-layer width-256 decoder.
    """
    return UHMRConfig(
        backbone=BackboneConfig(kind="resnet", resnet=ResNetConfig(depth=18, width=32)),
        image_size=128,
        decoder=DecoderConfig(dim=256, depth=3, heads=4, dim_head=64, mlp_dim=512),
        position=PositionConfig(hidden_mult=2),
        camera=CameraHeadConfig(hidden_dim=256, dropout=0.1),  # 0.5 starves a small net
    )


# --- Training and evaluation (owner: model/training, model/evaluation, model/losses.py) ---


@dataclass(frozen=True)
class LossConfig:
    """Loss weights; the reductions are U-HMR's means (reference §5), not HMR2.0's sums."""

    keypoints_3d: float = 0.05  # L1 on pelvis-centred H36M-17 joints per view, metres
    keypoints_2d: float = 0.01  # L1 on reprojected joints, normalised crop coordinates
    global_orient: float = 0.001  # MSE on each view's root rotation matrix
    body_pose: float = 0.001  # MSE on the 23 body-joint rotation matrices
    betas: float = 0.0005  # MSE on the 10 shape coefficients
    adversarial: float = 0.0  # LSGAN prior (generator term and discriminator loss); 0 = off


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser, schedule, view sampling, data and bookkeeping of `uhmr train`."""

    train_data: str = "data/synth/train"  # `uhmr synth` directory; several: comma-separated
    val_data: str = ""  # directory for validation; "" = no validation
    mocap_prior: str = ""  # cmu_mocap.npz for the discriminator; "" = synthetic pose prior
    body_model: str = ""  # SMPL .pkl/.npz the losses pose; "" = the embedded default body
    lr: float = 1e-5  # AdamW learning rate (paper)
    weight_decay: float = 1e-4  # AdamW weight decay (paper)
    adam_betas: tuple[float, float] = (0.9, 0.999)  # AdamW betas (paper)
    warmup_steps: int = 0  # linear warm-up from 0; the official code has none
    schedule: str = "constant"  # "constant" (official) or "cosine" decay to 0 at max_steps
    grad_clip_norm: float = 0.0  # clip the generator's gradient norm; 0 = off (official)
    batch_size: int = 24  # multi-view samples per step over all ranks (official: 24 for ViT)
    min_views: int = 1  # each sample draws its view count uniformly from min..max_views
    max_views: int = 4  # (the official random-view training draws from 1..4)
    max_steps: int = 100_000  # optimiser steps
    log_every: int = 20  # steps between metrics-log lines
    checkpoint_every: int = 500  # steps between resumable training states
    val_every: int = 1000  # steps between validations (and best-checkpoint updates)
    val_views: tuple[int, ...] = (1, 4)  # view counts validated; best = lowest mean MPJPE
    val_samples: int = 256  # validation samples per view count (from the start of val_data)
    num_workers: int = 0  # DataLoader worker processes per rank
    backbone_precision: str = "float32"  # or "bfloat16": autocast the backbone when training
    seed: int = 0  # model init, data order and view choice


BACKBONE_PRECISIONS = ("float32", "bfloat16")


@dataclass(frozen=True)
class EvalConfig:
    """`uhmr eval`: which view counts, and the metric conventions (reference §7)."""

    views: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 7, 8)  # view counts to report
    pck_threshold_mm: float = 150.0  # PCK threshold
    auc_max_mm: float = 150.0  # AUC integrates PCK over 0..auc_max_mm
    auc_step_mm: float = 5.0  # in steps of this size
    batch_size: int = 16  # samples per forward pass
    max_samples: int = 0  # evaluate only the first N samples; 0 = all
    seed: int = 0  # which of a sample's views make up each view count


# --- Real datasets (owner: model/data/datasets) ---


@dataclass(frozen=True)
class RealDataConfig:
    """Human3.6M, MPI-INF-3DHP or TotalCapture in the official record format (docs/data.md)."""

    name: str = "h36m"  # h36m | mpii3d | totalcapture
    root: str = "data/mocap"  # holds <source>/annot/*.pkl and <source>/images.zip or images/
    split: str = "train"  # train (SMPL GT, training subsampling) | validation
    views: tuple[int, ...] = (0, 1, 2, 3)  # view slots per sample, in this order
    crop_size: int = 256  # side of the square crop fed to the network, pixels
    image_format: str = "auto"  # zip | folder | auto (zip when <source>/images.zip exists)
    with_damaged: bool = False  # Human3.6M: keep S9 Greeting-2, SittingDown-2, Waiting-1
    every: int = 0  # keep every n-th complete view group; 0 = the official rate of the split
    annot_file: str = ""  # annotation pickle in <source>/annot/; "" = the official name


# --- Synthetic data (owner: model/data: render, appearance, poses, rig, synthetic) ---
# `uhmr synth` saves the whole SynthConfig in each dataset's manifest.json.


@dataclass(frozen=True)
class AppearanceConfig:
    """The randomised look of each synthetic view (light, background, clutter, camera noise)."""

    ambient: tuple[float, float] = (0.25, 0.55)  # ambient light strength, uniform range
    diffuse: tuple[float, float] = (0.45, 0.85)  # Lambert light strength, uniform range
    specular: tuple[float, float] = (0.0, 0.3)  # Blinn-Phong highlight strength, uniform range
    light_tint: float = 0.15  # max per-channel deviation of the light colour from white
    clutter: tuple[int, int] = (0, 6)  # random shapes drawn into the background, inclusive range
    clutter_size: tuple[float, float] = (0.05, 0.4)  # clutter extent / image side, uniform range
    occluder_prob: float = 0.25  # chance that a view gets shapes drawn over the body
    occluders: tuple[int, int] = (1, 2)  # how many, inclusive range, when it does
    occluder_size: tuple[float, float] = (0.1, 0.3)  # occluder extent / image side, uniform
    color_jitter: float = 0.15  # contrast x U(1 -+ j), brightness + U(-+ j) * 255
    noise_std: tuple[float, float] = (0.0, 6.0)  # Gaussian pixel noise, uint8 levels, uniform
    blur_prob: float = 0.15  # chance of a Gaussian blur, sigma U(0.5, 1.2) px
    antialias_samples: int = 0  # MSAA samples of the renderer; 0 = off (4 is ~3x slower)


@dataclass(frozen=True)
class PoseConfig:
    """The pose prior of `model.data.poses`: motion families, jitter, joint limits, collisions."""

    families: tuple[str, ...] = (  # motion families drawn from (names in model.data.poses)
        "standing", "walking", "running", "reaching", "sitting", "crouching", "bending",
        "kneeling", "arms_raised", "boxing", "jumping", "free",
    )  # fmt: skip
    family_weights: tuple[float, ...] = ()  # relative weight per family; () = uniform
    jitter_deg: float = 6.0  # Gaussian jitter added to every anatomical angle, degrees (std)
    tilt_deg: float = 10.0  # random root tilt away from the family's, degrees (max)
    reject_collisions: bool = True  # resample poses whose limb capsules interpenetrate
    max_tries: int = 25  # resampling attempts before falling back to a standing pose


@dataclass(frozen=True)
class RigConfig:
    """A random camera rig around the body; presets in `model.data.rig.RIGS`."""

    name: str = "train"  # label written to the manifest
    num_views: tuple[int, int] = (1, 16)  # cameras per sample, inclusive range, uniform
    layout: str = "random"  # "random": independent azimuths; "ring": evenly spaced + jitter
    azimuth_deg: tuple[float, float] = (-180.0, 180.0)  # around the body; 0 = in front of it
    azimuth_jitter_deg: float = 15.0  # "ring" only: std of each camera's azimuth offset
    elevation_deg: tuple[float, float] = (-10.0, 40.0)  # above the aim point, uniform
    distance_m: tuple[float, float] = (2.5, 7.0)  # camera to aim point, uniform
    focal_px: tuple[float, float] = (600.0, 1500.0)  # focal length, full-image pixels, uniform
    roll_deg: tuple[float, float] = (-10.0, 10.0)  # rotation about the optical axis, uniform
    aim_jitter_m: float = 0.15  # std of the aim point around the body's centre, per axis
    image_size: tuple[int, int] = (1000, 1000)  # full image (W, H), pixels
    principal_jitter_px: float = 8.0  # std of the principal point around the image centre
    fit_tries: int = 20  # resample a camera until the whole body projects inside the image
    visible_height: tuple[float, float] = (1.0, 1.0)  # per view, uniform: the fraction of the
    # standing body's height, from the crown down, that the image shows (its bottom edge cuts
    # the body there: a close-up); 1.0 = the whole body, as fit_tries keeps it


@dataclass(frozen=True)
class SynthConfig:
    """`uhmr synth`: what to generate and how it is stored."""

    num_samples: int = 1000  # multi-view samples (one posed body seen by its rig each)
    seed: int = 0  # sample i draws everything from numpy's default_rng([seed, i])
    samples_per_shard: int = 250  # samples per tar shard
    crop_size: int = 160  # side of the stored square crop, pixels
    crop_expand: float = 1.2  # crop side / longer side of the tight person box
    crop_scale_jitter: float = 0.1  # crop side times U(1 - j, 1 + j)
    crop_shift_jitter: float = 0.05  # crop centre moved by U(-j, j) * crop side, per axis
    full_images: bool = False  # also render and store each view's full image (slow, big)
    jpeg_quality: int = 90  # JPEG quality of stored images
    betas_clip: float = 2.5  # betas ~ N(0, 1) clipped to [-clip, clip]
    pose: PoseConfig = PoseConfig()  # the pose prior
    rig: RigConfig = RigConfig()  # the cameras
    appearance: AppearanceConfig = AppearanceConfig()  # the look of each view
