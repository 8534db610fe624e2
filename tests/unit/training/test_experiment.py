import random
from pathlib import Path

import numpy as np
import pytest
import torch

from model.config import TrainConfig
from model.training.experiment import (
    ExperimentError,
    experiment_from_dict,
    experiment_to_dict,
    load_experiment,
)
from model.training.state import capture_rng, load_state, restore_rng, save_state
from model.training.trainer import TrainingError, lr_factor


def test_yaml_sections_defaults_and_overrides(tmp_path: Path) -> None:
    path = tmp_path / "exp.yaml"
    path.write_text("model:\n  image_size: 128\n  backbone: {kind: resnet, resnet: {depth: 18}}\n"
                    "train:\n  lr: 1e-4\n  val_views: [1, 4]\n")
    exp = load_experiment(path, ["train.batch_size=8", "loss.adversarial=5e-4"])
    assert exp.model.image_size == 128 and exp.model.backbone.resnet.depth == 18
    assert exp.train.lr == 1e-4 and isinstance(exp.train.lr, float)
    assert exp.train.val_views == (1, 4) and exp.train.batch_size == 8
    assert exp.loss.adversarial == 5e-4 and exp.loss.keypoints_3d == 0.05
    assert experiment_from_dict(experiment_to_dict(exp)) == exp


def test_bad_experiments_raise(tmp_path: Path) -> None:
    with pytest.raises(ExperimentError, match="unknown"):
        load_experiment(None, ["train.not_a_field=1"])
    with pytest.raises(ExperimentError, match="sections"):
        experiment_from_dict({"optimizer": {}})
    with pytest.raises(ExperimentError, match="KEY=VALUE"):
        load_experiment(None, ["train.lr"])
    with pytest.raises(ExperimentError, match="does not exist"):
        load_experiment(tmp_path / "missing.yaml")


def test_lr_schedule() -> None:
    cfg = TrainConfig(warmup_steps=10, schedule="cosine", max_steps=110)
    assert lr_factor(0, cfg) == pytest.approx(0.1)
    assert lr_factor(9, cfg) == pytest.approx(1.0)
    assert lr_factor(60, cfg) == pytest.approx(0.5)
    assert lr_factor(110, cfg) == pytest.approx(0.0)
    assert lr_factor(50, TrainConfig()) == 1.0
    with pytest.raises(TrainingError):
        lr_factor(0, TrainConfig(schedule="linear"))


def test_rng_state_round_trip(tmp_path: Path) -> None:
    save_state(tmp_path / "s.pt", {"rng": capture_rng()})
    expected = (random.random(), float(np.random.rand()), float(torch.rand(())))
    random.random(), np.random.rand(), torch.rand(())
    restore_rng(load_state(tmp_path / "s.pt")["rng"])
    assert (random.random(), float(np.random.rand()), float(torch.rand(()))) == expected


@pytest.mark.parametrize("path", sorted(Path(__file__).parents[3].glob("configs/*.yaml")),
                         ids=lambda p: p.name)
def test_every_shipped_experiment_file_loads(path: Path) -> None:
    config = load_experiment(path)
    assert config.train.max_steps > 0 and config.model.image_size >= 16
