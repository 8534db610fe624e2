"""Our checkpoint format: one safetensors file that rebuilds its own model.

The safetensors header carries, as JSON strings:
- ``format``: ``uhmr-checkpoint/1``;
- ``config``: the full `UHMRConfig` (`model.config.to_dict`);
- ``metadata``: `CheckpointMetadata` (body model, training data, metrics, notes);
- ``weights_dtype``: ``float32`` or ``float16``.
Tensors are the model's state dict under our own names. With ``float16`` the parameters are
stored in half precision (to fit a size budget) and cast back to float32 on load; buffers
(BatchNorm statistics, mean parameters) always stay float32.
"""

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from model.config import UHMRConfig, from_dict, to_dict
from model.networks.errors import CheckpointError
from model.networks.mean_params import load_mean_params
from model.networks.uhmr import UHMR

FORMAT = "uhmr-checkpoint/1"
_DTYPES = {"float32": torch.float32, "float16": torch.float16}


@dataclass
class CheckpointMetadata:
    """What a checkpoint says about itself besides its config and weights."""

    body_model: str = ""  # the body model the losses used, e.g. "embedded default" or a file
    training_data: str = ""  # what it was trained on (datasets, synthetic shards, steps)
    trained_on: str = ""  # the kind of images: "synthetic" (renders only), "real", "mixed"
    metrics: dict[str, float] = field(default_factory=dict)  # e.g. {"val_mpjpe_mm_4v": 61.2}
    notes: str = ""  # free text


def save_checkpoint(path: str | Path, model: UHMR, metadata: CheckpointMetadata,
                    weights_dtype: str = "float32") -> None:
    """Write `model` with its config and `metadata` to one ``.safetensors`` file.

    Args:
        path: destination file.
        model: the network.
        metadata: body model, training data, metrics.
        weights_dtype: ``float32`` or ``float16`` (parameters only; buffers stay float32).

    Raises:
        CheckpointError: unknown dtype, or a parameter that overflows float16.
    """
    if weights_dtype not in _DTYPES:
        raise CheckpointError(f"weights_dtype must be one of {sorted(_DTYPES)}, got "
                              f"{weights_dtype!r}")
    params = {name for name, _ in model.named_parameters()}
    tensors = {}
    for name, value in model.state_dict().items():
        value = value.detach().to("cpu")
        if name in params and value.is_floating_point():
            value = value.to(_DTYPES[weights_dtype])
            if not bool(torch.isfinite(value).all()):
                raise CheckpointError(f"{name} does not fit in {weights_dtype}")
        tensors[name] = value.contiguous()
    header = {
        "format": FORMAT,
        "config": json.dumps(to_dict(model.config)),
        "metadata": json.dumps(asdict(metadata)),
        "weights_dtype": weights_dtype,
    }
    save_file(tensors, str(path), metadata=header)


def read_checkpoint_header(path: str | Path) -> tuple[UHMRConfig, CheckpointMetadata]:
    """The config and metadata of a checkpoint, without reading its tensors.

    Raises:
        CheckpointError: not a file of this format, or a config this code cannot build.
    """
    header = _header(Path(path))
    return _config(header, Path(path)), _metadata(header, Path(path))


def load_checkpoint(path: str | Path,
                    device: torch.device | str = "cpu") -> tuple[UHMR, CheckpointMetadata]:
    """Rebuild the model a checkpoint describes and load its weights (float32, eval mode).

    Args:
        path: a file written by `save_checkpoint`.
        device: where to put the model.

    Returns:
        (model, metadata).

    Raises:
        CheckpointError: unreadable file, foreign format, or tensors that do not fit.
    """
    file = Path(path)
    header = _header(file)
    config, metadata = _config(header, file), _metadata(header, file)
    # the stored buffers replace the mean parameters: the config's file need not exist here
    model = UHMR(config, mean=load_mean_params(None))
    with safe_open(str(file), framework="pt") as reader:
        state = {key: reader.get_tensor(key) for key in reader.keys()}
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    misshaped = sorted(k for k in set(expected) & set(state)
                       if tuple(expected[k].shape) != tuple(state[k].shape))
    if missing or unexpected or misshaped:
        raise CheckpointError(f"{file}: tensors do not fit the model its config builds; "
                              f"missing {missing[:10]}, unexpected {unexpected[:10]}, "
                              f"mis-shaped {misshaped[:10]}")
    state = {k: v.to(expected[k].dtype) for k, v in state.items()}
    model.load_state_dict(state, strict=True)
    return model.to(device).eval(), metadata


def _header(file: Path) -> dict[str, str]:
    try:
        with safe_open(str(file), framework="pt") as reader:
            header: dict[str, str] = reader.metadata() or {}
    except FileNotFoundError as exc:
        raise CheckpointError(f"no such checkpoint: {file}") from exc
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"{file} is not a safetensors checkpoint: {exc}") from exc
    if header.get("format") != FORMAT:
        raise CheckpointError(f"{file} is not a {FORMAT} file (format "
                              f"{header.get('format')!r}); official U-HMR files load with "
                              f"model.networks.official.load_official_checkpoint")
    return header


def _config(header: dict[str, str], file: Path) -> UHMRConfig:
    try:
        return from_dict(UHMRConfig, json.loads(header["config"]))
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{file}: cannot rebuild the network config: {exc}") from exc


def _metadata(header: dict[str, str], file: Path) -> CheckpointMetadata:
    try:
        raw: dict[str, Any] = json.loads(header.get("metadata", "{}"))
        meta = CheckpointMetadata(**raw)
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f"{file}: unreadable metadata: {exc}") from exc
    meta.metrics = {str(k): float(v) for k, v in meta.metrics.items()
                    if isinstance(v, int | float) and math.isfinite(float(v))}
    return meta
