"""An experiment = network + losses + training settings, read from one YAML or JSON file.

```yaml
model: {backbone: {kind: resnet, resnet: {depth: 18, width: 32}}, image_size: 128}
loss: {keypoints_3d: 0.05}
train: {lr: 1.0e-4, batch_size: 16, train_data: data/synth/train}
```

Missing sections and fields take the defaults of `model.config`; unknown ones are an error.
``--set train.lr=3e-4`` style overrides are applied on top (values parsed as YAML).
"""

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from model.config import LossConfig, TrainConfig, UHMRConfig, from_dict, to_dict


class _Loader(yaml.SafeLoader):
    """YAML 1.1 reads ``1e-4`` as a string; this loader reads it as a float, as JSON does."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def parse_yaml(text: str) -> Any:
    """YAML (or JSON) text as Python objects; ``1e-4`` reads as a float, as in JSON."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader subclass)


class ExperimentError(ValueError):
    """An experiment file or override that cannot be read; the message says what to fix."""


@dataclass(frozen=True)
class ExperimentConfig:
    """The root config of `uhmr train`, saved in every training state and checkpoint."""

    model: UHMRConfig = field(default_factory=UHMRConfig)  # the network
    loss: LossConfig = field(default_factory=LossConfig)  # loss weights
    train: TrainConfig = field(default_factory=TrainConfig)  # optimiser, data, bookkeeping


def experiment_from_dict(data: dict[str, Any]) -> ExperimentConfig:
    """Build an `ExperimentConfig` from nested dicts; raises `ExperimentError` on bad keys."""
    unknown = set(data) - {"model", "loss", "train"}
    if unknown:
        raise ExperimentError(f"unknown experiment sections {sorted(unknown)}; "
                              "expected model, loss, train")
    try:
        return ExperimentConfig(
            model=from_dict(UHMRConfig, data.get("model") or {}),
            loss=from_dict(LossConfig, data.get("loss") or {}),
            train=from_dict(TrainConfig, data.get("train") or {}),
        )
    except (TypeError, ValueError) as err:
        raise ExperimentError(f"invalid experiment config: {err}") from err


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``section.field[.sub]=value`` strings to a nested dict (values parsed as YAML)."""
    out: dict[str, Any] = json.loads(json.dumps(data))
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ExperimentError(f"override {item!r} is not KEY=VALUE, e.g. train.lr=1e-4")
        *parents, leaf = key.split(".")
        node = out
        for name in parents:
            node = node.setdefault(name, {})
            if not isinstance(node, dict):
                raise ExperimentError(f"override {item!r}: {name} is not a section")
        node[leaf] = parse_yaml(raw)
    return out


def load_experiment(path: str | Path | None, overrides: list[str] | None = None
                    ) -> ExperimentConfig:
    """Read an experiment file (YAML or JSON; None = all defaults) and apply overrides."""
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ExperimentError(f"experiment file {p} does not exist")
        loaded = parse_yaml(p.read_text())  # JSON is YAML
        if loaded is not None and not isinstance(loaded, dict):
            raise ExperimentError(f"{p}: expected a mapping with model/loss/train sections")
        data = loaded or {}
    return experiment_from_dict(apply_overrides(data, overrides or []))


def experiment_to_dict(config: ExperimentConfig) -> dict[str, Any]:
    """JSON-ready dict of the experiment (the inverse of `experiment_from_dict`)."""
    return to_dict(config)
