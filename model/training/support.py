"""The trainer's plumbing: the pose prior, logs, checkpoints, validation.

The network, body and datasets are built by `model.training.builders`, which evaluation
imports too; this module may import `model.evaluation` (validation), never the other way.
"""

import json
import logging
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from tqdm import tqdm

from model.config import EvalConfig, TrainConfig
from model.data.collate import MultiViewBatch
from model.training.distributed import DistInfo, mean_over_ranks
from model.training.experiment import ExperimentConfig, experiment_to_dict
from model.training.prior import MocapPrior, PosePrior, synthetic_prior
from model.training.sampling import MultiViewDataset

if TYPE_CHECKING:
    from model.body.smpl import SMPL

logger = logging.getLogger(__name__)

METRICS_FILE = "metrics.jsonl"
_PRIOR_STREAM = 2  # seed-sequence id of the discriminator's real samples


def build_prior(mocap_path: str, body: "SMPL", seed: int) -> PosePrior:
    """`MocapPrior` from the file, or a pool from the synthetic pose prior for ""."""
    if mocap_path:
        return MocapPrior.from_file(mocap_path)
    dev = next(body.buffers()).device
    eye = torch.eye(3, device=dev)
    zeros = torch.zeros(1, 10, device=dev)
    rest = body(zeros, eye.expand(1, 23, 3, 3), eye.expand(1, 3, 3)).joints[0]
    logger.info("drawing the discriminator's real poses from the synthetic pose prior")
    return synthetic_prior(rest.detach().cpu().double().numpy(), seed=seed)


def save_model_checkpoint(path: Path, model: nn.Module, config: ExperimentConfig, step: int,
                          metrics: dict[str, float]) -> None:
    """Write `model` in our checkpoint format, atomically, with the run's metadata.

    The notes hold ``{"step": ..., "experiment": ...}`` as JSON, so a checkpoint records the
    whole experiment that produced it.
    """
    from model.networks.checkpoint import CheckpointMetadata, save_checkpoint

    metadata = CheckpointMetadata(
        body_model=config.train.body_model or "embedded default body",
        training_data=f"{config.train.train_data} ({step} steps of {config.train.batch_size})",
        trained_on="synthetic",  # `open_dataset` reads `uhmr synth` renders only
        metrics={k: float(v) for k, v in metrics.items()},
        notes=json.dumps({"step": step, "experiment": experiment_to_dict(config)}),
    )
    tmp = path.with_name(path.name + ".tmp")
    save_checkpoint(tmp, model, metadata)  # type: ignore[arg-type]
    os.replace(tmp, path)


def write_experiment(out_dir: Path, config: ExperimentConfig) -> None:
    (out_dir / "experiment.json").write_text(json.dumps(experiment_to_dict(config), indent=2))


def append_jsonl(out_dir: Path, record: dict[str, Any]) -> None:
    with open(out_dir / METRICS_FILE, "a") as f:
        f.write(json.dumps(record) + "\n")


def progress_bar(step: int, total: int, enabled: bool) -> Any:
    return tqdm(total=total, initial=step, desc="train", disable=not enabled,
                dynamic_ncols=True, smoothing=0.05)


def step_rng(seed: int, step: int, rank: int) -> np.random.Generator:
    """A generator that depends only on (seed, step, rank): replayed exactly on resume."""
    return np.random.default_rng([seed, _PRIOR_STREAM, step, rank])


@torch.no_grad()
def batch_mpjpe_mm(pred_joints3d: torch.Tensor, batch: MultiViewBatch) -> float:
    """Visibility-weighted pelvis-aligned error of a training batch, mm (a progress signal)."""
    pred = pred_joints3d - pred_joints3d[..., :1, :]
    gt = batch.gt_joints3d - batch.gt_joints3d[..., :1, :]
    w = batch.joints_vis * batch.has_joints3d[:, None, None] * batch.view_mask[..., None]
    err = (pred - gt).norm(dim=-1)
    return float(1000.0 * (err * w).sum() / w.sum().clamp(min=1))


class LogMeter:
    """Averages the per-step loss logs between two log lines."""

    def __init__(self) -> None:
        self._sums: dict[str, float] = {}
        self._steps = 0
        self._samples = 0
        self._images = 0
        self._seconds = 0.0

    def add(self, log: dict[str, float], samples: int, images: int, seconds: float) -> None:
        for key, value in log.items():
            self._sums[key] = self._sums.get(key, 0.0) + value
        self._steps += 1
        self._samples += samples
        self._images += images
        self._seconds += seconds

    def flush(self, info: DistInfo, step: int, lr: float, train_time_s: float
              ) -> dict[str, float]:
        """Means over the steps since the last flush and over ranks; then reset."""
        steps = max(self._steps, 1)
        values = {k: v / steps for k, v in self._sums.items()}
        values["_samples"] = float(self._samples)
        values["_images"] = float(self._images)
        values["_seconds"] = self._seconds
        values = mean_over_ranks(values, info)
        seconds = max(values.pop("_seconds"), 1e-9)
        samples = values.pop("_samples") * info.world_size
        images = values.pop("_images") * info.world_size
        self.__init__()  # type: ignore[misc]
        return {"step": float(step), "lr": lr, **values, "samples_per_s": samples / seconds,
                "images_per_s": images / seconds, "train_time_s": train_time_s}


def validate(model: nn.Module, body: "SMPL", dataset: MultiViewDataset,
             config: TrainConfig, device: torch.device) -> dict[str, float]:
    """MPJPE etc. for each of ``config.val_views``; ``score_mpjpe_mm`` is their mean MPJPE."""
    from model.evaluation.evaluate import evaluate_views

    eval_config = EvalConfig(views=config.val_views, max_samples=config.val_samples,
                             seed=config.seed)
    results = evaluate_views(model, body, dataset, config.val_views, eval_config, device,
                             progress=False)
    out: dict[str, float] = {}
    for n, metrics in results.items():
        for key in ("mpjpe_mm", "pa_mpjpe_mm", "pck", "auc"):
            out[f"views{n}_{key}"] = metrics[key]
    out["score_mpjpe_mm"] = float(np.mean([m["mpjpe_mm"] for m in results.values()]))
    return out


def gather_objects(obj: Any, info: DistInfo) -> list[Any]:
    """Every rank's `obj`, in rank order (a one-element list when single-process)."""
    if not info.enabled:
        return [obj]
    out: list[Any] = [None] * info.world_size
    dist.all_gather_object(out, obj)
    return out


def minutes_to_go(step: int, max_steps: int, train_time_s: float) -> float:
    """Training-clock minutes left at the run's average pace so far (validation excluded)."""
    return max(0, max_steps - step) * train_time_s / max(1, step) / 60
