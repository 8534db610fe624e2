"""What a run is built from: the network, the body model, the datasets and saved models.

Training-agnostic on purpose: `model.evaluation` imports this module, and the trainer's
`model.training.support` imports `model.evaluation`, so this module imports neither (the
structure test, ``tests/unit/test_structure.py``, keeps the import graph free of circles).
"""

from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from torch import nn

from model.config import UHMRConfig
from model.data.collate import MultiViewSample
from model.training.sampling import MultiViewDataset, load_views

if TYPE_CHECKING:
    from model.body.smpl import SMPL
    from model.networks.uhmr import UHMR


def build_model(config: UHMRConfig) -> nn.Module:
    """A freshly initialised `UHMR`."""
    from model.networks.uhmr import UHMR

    return UHMR(config)


def build_body(path: str) -> "SMPL":
    """The body model at `path`, or the embedded default body for ""."""
    from model.body.smpl import load_body_model

    return load_body_model(path or None)


class ConcatMultiView:
    """Several datasets end to end (``train_data: dir_a,dir_b``), keeping ``load_views``."""

    def __init__(self, parts: list[MultiViewDataset]) -> None:
        self.parts = parts
        self._starts = np.cumsum([0] + [len(p) for p in parts])

    def __len__(self) -> int:
        return int(self._starts[-1])

    def _locate(self, index: int) -> tuple[MultiViewDataset, int]:
        if not 0 <= index < len(self):
            raise IndexError(f"sample {index} out of range 0..{len(self) - 1}")
        part = int(np.searchsorted(self._starts, index, side="right") - 1)
        return self.parts[part], index - int(self._starts[part])

    def num_views(self, index: int) -> int:
        part, i = self._locate(index)
        return part.num_views(i)

    def __getitem__(self, index: int) -> MultiViewSample:
        part, i = self._locate(index)
        return part[i]

    def load_views(self, index: int, views: list[int]) -> MultiViewSample:
        part, i = self._locate(index)
        return load_views(part, i, views)


def open_dataset(path: str, image_size: int | None = None) -> MultiViewDataset:
    """`uhmr synth` directories (comma-separated) as one dataset, crops at `image_size` px."""
    from model.data.shards import SyntheticMultiView

    parts: list[MultiViewDataset] = []
    for item in (p.strip() for p in path.split(",") if p.strip()):
        if not (Path(item) / "manifest.json").is_file():
            raise FileNotFoundError(f"{item} is not a synthetic dataset (no manifest.json; "
                                    f"make one with `uhmr synth --out {item}`)")
        parts.append(SyntheticMultiView(item, image_size=image_size))
    if not parts:
        raise FileNotFoundError("no dataset directory given")
    return parts[0] if len(parts) == 1 else ConcatMultiView(parts)


def load_model(path: str | Path, official: bool = False,
               official_config: str | Path | None = None) -> tuple["UHMR", dict[str, Any]]:
    """A network and its metadata from our checkpoint format or from an official release.

    Args:
        path: our ``.safetensors`` checkpoint, or with `official` an official release file
            (``checkpoint.pth.tar``, ``model_best.pth.tar``, ``final_state.pth.tar``).
        official: read `path` as an official release file.
        official_config: the official experiment YAML the release was trained with
            (``experiments/<dataset>/<name>.yaml``); None picks the released ResNet-50 or
            ViT-H sizes from the file's keys. Only with `official`.

    Raises:
        CheckpointError: unreadable file, or tensors that do not fit.
        OfficialConfigError: a YAML value this project does not implement (names the key).
        ValueError: `official_config` without `official`.
    """
    if official:
        from model.networks.official import load_official_checkpoint

        meta: dict[str, Any] = {"official": str(path)}
        if official_config is not None:
            meta["official_config"] = str(official_config)
        return load_official_checkpoint(path, official_config), meta
    if official_config is not None:
        raise ValueError("an official experiment YAML goes with an official checkpoint only; "
                         "our checkpoints carry their own config")
    from model.networks.checkpoint import load_checkpoint

    model, metadata = load_checkpoint(path)
    return model, asdict(metadata)
