"""`uhmr train`: U-HMR training, one process or ``torchrun --nproc_per_node K`` DDP.

    uhmr train --config configs/demo.yaml --out runs/demo [--resume] [--set train.lr=3e-4]
    torchrun --nproc_per_node 4 -m model.cli train --config ... --out ...

A run directory holds ``metrics.jsonl`` (one JSON object per log or validation line),
``state.pt`` (the resumable state, every ``checkpoint_every`` steps), ``best.safetensors``
(lowest validation MPJPE) and ``final.safetensors`` (the last step), both in our checkpoint
format (`model.networks.checkpoint`), plus ``experiment.json``.

Resuming (``--resume``) continues bit for bit: the data order and view choices are a function
of the step (`model.training.sampling`) and the state stores optimisers, scheduler and RNGs,
and the network's config: resuming with another network (even one with the same tensor
shapes) is refused.
``batch_size`` counts samples over all ranks, so K ranks see the same batches as one.
"""

import argparse
import json
import logging
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader

from model.config import BACKBONE_PRECISIONS, TrainConfig, to_dict
from model.data.collate import MultiViewBatch, MultiViewSample, collate_multiview
from model.discriminator import Discriminator
from model.losses import compute_losses
from model.networks.uhmr import UHMR
from model.training import builders, support
from model.training.distributed import (
    DistInfo,
    barrier,
    broadcast_buffers,
    init_distributed,
    shutdown_distributed,
)
from model.training.experiment import ExperimentConfig, ExperimentError, load_experiment
from model.training.prior import PosePrior
from model.training.sampling import (
    MultiViewDataset,
    PlannedViews,
    StepBatchSampler,
    StepPlanner,
    view_counts_of,
)
from model.training.state import (
    STATE_FILE,
    capture_rng,
    config_changes,
    load_state,
    restore_rng,
    save_state,
)

if TYPE_CHECKING:
    from model.body.smpl import SMPL

logger = logging.getLogger(__name__)


class TrainingError(RuntimeError):
    """A run that cannot start or continue; the message says what to do."""


def lr_factor(step: int, config: TrainConfig) -> float:
    """Multiplier of ``config.lr`` at `step`: linear warm-up, then constant or cosine to 0."""
    if config.warmup_steps and step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    if config.schedule == "constant":
        return 1.0
    if config.schedule == "cosine":
        span = max(1, config.max_steps - config.warmup_steps)
        progress = min(1.0, (step - config.warmup_steps) / span)
        return 0.5 * (1.0 + math.cos(math.pi * progress))
    raise TrainingError(f"unknown schedule {config.schedule!r}; use constant or cosine")


class Trainer:
    """Owns the model, optimisers, data plan and run directory of one training run.

    Args:
        config: the experiment.
        out_dir: the run directory.
        train_set: the training samples (`MultiViewDataset`).
        val_set: validation samples, or None for no validation.
        model: the network; None builds ``UHMR(config.model)``.
        body: the body model; None loads ``config.train.body_model`` (default body if "").
        prior: the discriminator's real poses; None picks the mocap file or the synthetic
            prior (only used when ``config.loss.adversarial > 0``).
        dist: this process's place in the job.
        resume: continue from ``out_dir/state.pt``.
        progress: show a tqdm bar on rank 0.
    """

    def __init__(
        self,
        config: ExperimentConfig,
        out_dir: str | Path,
        train_set: MultiViewDataset,
        val_set: MultiViewDataset | None = None,
        *,
        model: nn.Module | None = None,
        body: "SMPL | None" = None,
        prior: PosePrior | None = None,
        dist: DistInfo | None = None,
        resume: bool = False,
        progress: bool = True,
    ) -> None:
        self.config = config
        self.tc = config.train
        self.out_dir = Path(out_dir)
        self.dist = dist or DistInfo()
        self.progress = progress
        self.train_set = train_set
        self.val_set = val_set
        lr_factor(0, self.tc)  # fail early on a bad schedule name
        if self.tc.batch_size % self.dist.world_size:
            raise TrainingError(f"train.batch_size {self.tc.batch_size} must be divisible by "
                                f"the {self.dist.world_size} ranks")
        device = self.dist.device

        torch.manual_seed(self.tc.seed)  # the same initial weights on every rank
        model = model if model is not None else builders.build_model(config.model)
        body = body if body is not None else builders.build_body(self.tc.body_model)
        self.model = model.to(device)
        self.body = body.to(device)
        precision = self.tc.backbone_precision
        if precision not in BACKBONE_PRECISIONS:
            raise TrainingError(f"unknown train.backbone_precision {precision!r}; use one of "
                                f"{BACKBONE_PRECISIONS}")
        if isinstance(self.model, UHMR):
            self.model.train_autocast = torch.bfloat16 if precision == "bfloat16" else None
        elif precision != "float32":
            raise TrainingError(f"train.backbone_precision {precision!r} needs a UHMR model")
        self.critic: Discriminator | None = None
        self.prior: PosePrior | None = None
        if config.loss.adversarial > 0:
            self.critic = Discriminator().to(device)
            self.prior = prior if prior is not None else support.build_prior(
                self.tc.mocap_prior, self.body, self.tc.seed)
        self.net: nn.Module = self.model
        self.critic_net: nn.Module | None = self.critic
        if self.dist.enabled:
            ids = [device.index] if device.type == "cuda" else None
            self.net = DistributedDataParallel(self.model, device_ids=ids)
            if self.critic is not None:
                self.critic_net = DistributedDataParallel(self.critic, device_ids=ids)
        betas = (float(self.tc.adam_betas[0]), float(self.tc.adam_betas[1]))
        # fused: one kernel for all parameters (CPU and CUDA); optimiser steps 4x faster here
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=self.tc.lr, betas=betas,
                                           weight_decay=self.tc.weight_decay, fused=True)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: lr_factor(s, self.tc))
        self.critic_optimizer = None
        if self.critic is not None:  # the official code: its own AdamW, same lr, wd 1e-4
            self.critic_optimizer = torch.optim.AdamW(
                self.critic.parameters(), lr=self.tc.lr, betas=betas,
                weight_decay=self.tc.weight_decay, fused=True)
        self.planner = StepPlanner(view_counts_of(train_set), self.tc.batch_size,
                                   self.tc.min_views, self.tc.max_views, self.tc.seed)
        self.step = 0
        self.best_score = math.inf
        self.train_time_s = 0.0
        torch.manual_seed(self.tc.seed + 1 + self.dist.rank)  # dropout differs across ranks
        if resume:
            self._load()
        elif (self.out_dir / STATE_FILE).exists():
            raise TrainingError(f"{self.out_dir / STATE_FILE} exists: pass --resume to continue "
                                "that run, or choose another --out")

    # --- the loop -------------------------------------------------------------------------

    def fit(self, stop_step: int | None = None) -> dict[str, float]:
        """Train up to `stop_step` (default ``max_steps``); returns the last logged values."""
        stop = self.tc.max_steps if stop_step is None else min(stop_step, self.tc.max_steps)
        if self.dist.is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            support.write_experiment(self.out_dir, self.config)
        loader: DataLoader[MultiViewSample] = DataLoader(
            PlannedViews(self.train_set),
            batch_sampler=StepBatchSampler(self.planner, self.step, stop,
                                           self.dist.rank, self.dist.world_size),
            collate_fn=collate_multiview,
            num_workers=self.tc.num_workers,
            pin_memory=self.dist.device.type == "cuda",
            generator=torch.Generator(),  # keeps the global RNG (dropout) untouched
        )
        meter = support.LogMeter()
        last: dict[str, float] = {}
        bar = support.progress_bar(self.step, self.tc.max_steps,
                                   self.dist.is_main and self.progress)
        tick = time.perf_counter()  # time spent loading and stepping, not validating
        for batch in loader:
            log = self.train_step(batch.to(self.dist.device))
            self.step += 1
            now = time.perf_counter()
            self.train_time_s += now - tick
            meter.add(log, samples=batch.batch_size, images=int(batch.view_mask.sum()),
                      seconds=now - tick)
            bar.update(1)
            if self.step % self.tc.log_every == 0 or self.step == stop:
                last = meter.flush(self.dist, self.step, self.lr(), self.train_time_s)
                if self.dist.is_main:
                    support.append_jsonl(self.out_dir, last)
                    bar.set_postfix(loss=f"{last['loss']:.4f}", mm=f"{last['mpjpe_mm']:.0f}")
                    if not self.progress:
                        logger.info("step %d/%d loss %.4f train-batch MPJPE %.0f mm, %.0f img/s, "
                                    "train clock %.1f min, about %.0f min to go", self.step,
                                    self.tc.max_steps, last["loss"], last["mpjpe_mm"],
                                    last["images_per_s"], self.train_time_s / 60,
                                    support.minutes_to_go(self.step, self.tc.max_steps,
                                                          self.train_time_s))
            if self.val_set is not None and (self.step % self.tc.val_every == 0
                                             or self.step == self.tc.max_steps):
                self.validate()
            if self.step % self.tc.checkpoint_every == 0 or self.step == stop:
                self.save()
            tick = time.perf_counter()
        bar.close()
        broadcast_buffers(self.model, self.dist)
        if self.step >= self.tc.max_steps and self.dist.is_main:
            support.save_model_checkpoint(self.out_dir / "final.safetensors", self.model,
                                          self.config, self.step, last)
        return last

    def lr(self) -> float:
        return float(self.optimizer.param_groups[0]["lr"])

    def train_step(self, batch: MultiViewBatch) -> dict[str, float]:
        """One optimiser step of the generator (and of the discriminator when it is on)."""
        self.net.train()
        out = self.net(batch.images, batch.view_mask)
        critic = self.critic
        if critic is not None:
            critic.requires_grad_(False)  # the generator term must not train the critic
        losses = compute_losses(out, batch, self.body, self.config.loss, critic)
        if critic is not None:
            critic.requires_grad_(True)
        self.optimizer.zero_grad(set_to_none=True)
        losses.total.backward()  # type: ignore[no-untyped-call]
        if self.tc.grad_clip_norm > 0:
            nn.utils.clip_grad_norm_(self.model.parameters(), self.tc.grad_clip_norm)
        self.optimizer.step()
        self.scheduler.step()
        log = losses.log()
        log["mpjpe_mm"] = support.batch_mpjpe_mm(losses.joints.joints3d.detach(), batch)
        if critic is not None:
            log.update(self._critic_step(out.body_pose, out.betas))
        return log

    def _critic_step(self, body_pose: torch.Tensor, betas: torch.Tensor) -> dict[str, float]:
        from model.discriminator import discriminator_loss

        assert self.prior is not None and self.critic_net is not None
        assert self.critic_optimizer is not None
        rng = support.step_rng(self.tc.seed, self.step, self.dist.rank)
        real_pose, real_betas = self.prior.sample(body_pose.shape[0], rng)
        loss, log = discriminator_loss(self.critic_net, body_pose, betas,  # type: ignore[arg-type]
                                       real_pose.to(body_pose), real_betas.to(betas))
        self.critic_optimizer.zero_grad(set_to_none=True)
        (self.config.loss.adversarial * loss).backward()  # type: ignore[no-untyped-call]
        self.critic_optimizer.step()
        return log

    # --- validation and checkpoints -------------------------------------------------------

    def validate(self) -> dict[str, float]:
        """Validate on rank 0; keep ``best.safetensors`` when the mean MPJPE improves."""
        result: dict[str, float] = {}
        if self.dist.is_main:
            assert self.val_set is not None
            result = support.validate(self.model, self.body, self.val_set, self.tc,
                                   self.dist.device)
            score = result["score_mpjpe_mm"]
            result["best"] = float(score < self.best_score)
            if score < self.best_score:
                self.best_score = score
                support.save_model_checkpoint(self.out_dir / "best.safetensors", self.model,
                                           self.config, self.step, result)
            support.append_jsonl(self.out_dir, {"step": self.step, "split": "val", **result})
            logger.info("step %d validation: %s", self.step,
                        ", ".join(f"{k}={v:.1f}" for k, v in result.items()))
        barrier(self.dist)
        return result

    def save(self) -> None:
        """Write ``state.pt`` (rank 0; every rank's RNG state is gathered into it)."""
        rngs = support.gather_objects(capture_rng(), self.dist)
        if not self.dist.is_main:
            return
        state: dict[str, Any] = {
            "step": self.step,
            "best_score": self.best_score,
            "train_time_s": self.train_time_s,
            "world_size": self.dist.world_size,
            "model": self.model.state_dict(),
            "model_config": json.dumps(to_dict(self.config.model)),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "rng": rngs,
        }
        if self.critic is not None and self.critic_optimizer is not None:
            state["critic"] = self.critic.state_dict()
            state["critic_optimizer"] = self.critic_optimizer.state_dict()
        save_state(self.out_dir / STATE_FILE, state)

    def _load(self) -> None:
        path = self.out_dir / STATE_FILE
        if not path.is_file():
            raise TrainingError(f"--resume: {path} does not exist")
        state = load_state(path, map_location=self.dist.device)
        if state["world_size"] != self.dist.world_size:
            logger.warning("resuming a %d-rank run on %d ranks: the data order is kept, "
                           "the per-rank dropout streams are not", state["world_size"],
                           self.dist.world_size)
        if "model_config" in state:  # states written before it was stored cannot be checked
            changes = config_changes(json.loads(state["model_config"]),
                                     json.loads(json.dumps(to_dict(self.config.model))))
            if changes:
                raise TrainingError(f"--resume: {path} holds another network ("
                                    f"{'; '.join(changes)}); resume with the run's own "
                                    f"{self.out_dir / 'experiment.json'}")
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        if self.critic is not None and self.critic_optimizer is not None:
            if "critic" not in state:
                raise TrainingError(f"{path} has no discriminator; it was trained with "
                                    "loss.adversarial = 0")
            self.critic.load_state_dict(state["critic"])
            self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.step = int(state["step"])
        self.best_score = float(state["best_score"])
        self.train_time_s = float(state["train_time_s"])
        rngs = state["rng"]
        restore_rng(rngs[self.dist.rank] if self.dist.rank < len(rngs) else rngs[0])
        logger.info("resumed %s at step %d", path, self.step)


# --- command line ---------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None,
                        help="experiment YAML/JSON (model / loss / train sections)")
    parser.add_argument("--out", type=Path, required=True, help="run directory")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override a config field, e.g. train.lr=1e-4")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/state.pt")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    parser.add_argument("--threads", type=int, default=0,
                        help="torch intra-op threads per process (0 = torch's default)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    try:
        config = load_experiment(args.config, args.overrides)
    except ExperimentError as err:
        logger.error("%s", err)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    info = init_distributed(args.device)
    try:
        size = config.model.image_size
        train_set = builders.open_dataset(config.train.train_data, size)
        val_set: MultiViewDataset | None = None
        if config.train.val_data:
            val_set = builders.open_dataset(config.train.val_data, size)
        trainer = Trainer(config, args.out, train_set, val_set,
                          dist=info, resume=args.resume, progress=not args.no_progress)
        trainer.fit()
    except (TrainingError, FileNotFoundError) as err:
        logger.error("%s", err)
        return 1
    finally:
        shutdown_distributed()
    return 0
