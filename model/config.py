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

    train_data: str = "data/synth/train"  # directory written by `uhmr synth`
    val_data: str = ""  # directory for validation; "" = no validation
    mocap_prior: str = ""  # cmu_mocap.npz for the discriminator; "" = synthetic pose prior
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
    seed: int = 0  # model init, data order and view choice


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
    """Human3.6M, MPI-INF-3DHP or TotalCapture in the official record format (README)."""

    name: str = "h36m"  # h36m | mpii3d | totalcapture
    root: str = "data/mocap"  # holds <source>/annot/*.pkl and <source>/images.zip or images/
    split: str = "train"  # train (SMPL GT, training subsampling) | validation
    views: tuple[int, ...] = (0, 1, 2, 3)  # view slots per sample, in this order
    crop_size: int = 256  # side of the square crop fed to the network, pixels
    image_format: str = "auto"  # zip | folder | auto (zip when <source>/images.zip exists)
    with_damaged: bool = False  # Human3.6M: keep S9 Greeting-2, SittingDown-2, Waiting-1
    every: int = 0  # keep every n-th complete view group; 0 = the official rate of the split
    annot_file: str = ""  # annotation pickle in <source>/annot/; "" = the official name
