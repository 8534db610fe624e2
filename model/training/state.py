"""The resumable training state: everything needed to continue bit for bit.

One file per run directory, ``state.pt``, rewritten atomically every ``checkpoint_every`` steps:
model, discriminator, both optimisers, the scheduler, the step (which is also the data position,
see `model.training.sampling`), the best validation score, the RNG states of Python, NumPy
and torch (CPU, and CUDA per rank), and the network's config as JSON: a state dict alone
cannot tell 2 x 32 attention heads from 4 x 16 (same tensor shapes), so a resume compares the
configs (`config_changes`). Loaded with ``weights_only=True``.
"""

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

STATE_FILE = "state.pt"


def capture_rng() -> dict[str, Any]:
    """The RNG states of Python, NumPy and torch, in a ``weights_only``-loadable form."""
    np_state: tuple[Any, ...] = tuple(np.random.get_state())
    state: dict[str, Any] = {
        "python": _python_state_to_list(random.getstate()),
        "numpy_keys": torch.from_numpy(np.asarray(np_state[1], dtype=np.int64)),
        "numpy_pos": int(np_state[2]),
        "numpy_gauss": [int(np_state[3]), float(np_state[4])],
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state()
    return state


def restore_rng(state: dict[str, Any]) -> None:
    """Inverse of `capture_rng`."""
    random.setstate(_python_state_from_list(state["python"]))
    keys = state["numpy_keys"].numpy().astype(np.uint32)
    has_gauss, gauss = state["numpy_gauss"]
    np.random.set_state(("MT19937", keys, state["numpy_pos"], int(has_gauss), float(gauss)))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state(state["cuda"])


def _python_state_to_list(state: tuple[Any, ...]) -> list[Any]:
    version, internal, gauss = state
    return [version, list(internal), gauss]


def _python_state_from_list(state: list[Any]) -> tuple[Any, ...]:
    version, internal, gauss = state
    return (version, tuple(internal), gauss)


def save_state(path: str | Path, state: dict[str, Any]) -> None:
    """Write `state` atomically (a crash mid-write keeps the previous file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_state(path: str | Path, map_location: torch.device | str = "cpu") -> dict[str, Any]:
    """Read a file written by `save_state`."""
    out: dict[str, Any] = torch.load(path, map_location=map_location, weights_only=True)
    return out


def config_changes(saved: Any, current: Any, prefix: str = "") -> list[str]:
    """``field: saved -> current`` for every leaf where two JSON-like configs differ."""
    if isinstance(saved, dict) and isinstance(current, dict):
        out = []
        for key in sorted(set(saved) | set(current)):
            name = f"{prefix}{key}"
            if key not in saved or key not in current:
                out.append(f"{name}: {saved.get(key, '(absent)')!r} -> "
                           f"{current.get(key, '(absent)')!r}")
            else:
                out += config_changes(saved[key], current[key], f"{name}.")
        return out
    if saved != current:
        return [f"{prefix.rstrip('.')}: {saved!r} -> {current!r}"]
    return []
