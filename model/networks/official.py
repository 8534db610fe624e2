"""Load (and save back) the official U-HMR release files under their own key names.

The official runner saves ``checkpoint.pth.tar`` / ``model_best.pth.tar`` as
``{"epoch", "state_dict", "perf", "optimizer"}`` and ``final_state.pth.tar`` as a bare state
dict, with keys ``backbone.*``, ``smpl_head.*``, ``smpl.*`` and, in adversarial runs,
``discriminator.*`` (reference §8). Supported: the transformer-decoder head (variant (d)) on
the ResNet-50 and the ViT-H backbones. The network's sizes come from the official experiment
YAML the file was trained with (`model.networks.official_config`), from a `UHMRConfig`, or,
given neither, from the released presets (`official_resnet50_config`,
`official_vit_huge_config`) picked by the backbone's keys.

The tensors fix every width and depth, but not how an attention width splits into heads:
``to_q`` is ``(heads*dim_head, dim)``, so 2 x 32 and 4 x 16 heads load the same tensors and
compute different functions (likewise ``IEF_ITERS`` and the focal length leave no tensor).
So a file whose sizes are not a released preset is refused unless the YAML (or a config)
says what it is, and the YAML's split is the one used.

Every ``backbone.*`` and ``smpl_head.*`` tensor must land in the model, with its shape, or the
load fails with the lists of missing, unexpected and mis-shaped keys. Only ``smpl.*`` (our body
model is separate) and ``discriminator.*`` (a training-time prior) are skipped, on purpose.
`official_state_dict` maps the model back to official names; a load followed by it reproduces
every official tensor bit for bit.
"""

import logging
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.config import UHMRConfig, official_resnet50_config, official_vit_huge_config
from model.networks.errors import CheckpointError
from model.networks.official_config import load_official_config, official_config_from_dict
from model.networks.uhmr import UHMR

logger = logging.getLogger(__name__)

SKIPPED_PREFIXES = ("smpl.", "discriminator.")
# What describes an official file's network: our config, an official experiment YAML (its path
# or its mapping), or None for the released presets.
OfficialConfigSource = UHMRConfig | str | Path | Mapping[str, Any] | None

# (official, ours) name templates; {i} is a layer index, {p} a parameter name.
_RULES: tuple[tuple[str, str], ...] = (
    ("backbone.{p}", "backbone.{p}"),
    ("smpl_head.init_global_orientation", "head.camera.init_global_orient"),
    ("smpl_head.init_cam", "head.camera.init_cam"),
    ("smpl_head.fc1.{p}", "head.camera.fc1.{p}"),
    ("smpl_head.fc2.{p}", "head.camera.fc2.{p}"),
    ("smpl_head.decglobalorientation.{p}", "head.camera.dec_orient.{p}"),
    ("smpl_head.deccam.{p}", "head.camera.dec_cam.{p}"),
    ("smpl_head.init_body_pose", "head.init_body_pose"),
    ("smpl_head.init_betas", "head.init_betas"),
    ("smpl_head.decpose.{p}", "head.dec_pose.{p}"),
    ("smpl_head.decshape.{p}", "head.dec_shape.{p}"),
    ("smpl_head.position_embedding.adapt_pos3d.{i}.{p}", "head.position.adapter.{i}.{p}"),
    ("smpl_head.transformer.pos_embedding", "head.decoder.query_pos"),
    ("smpl_head.transformer.to_token_embedding.{p}", "head.decoder.token_embedding.{p}"),
    ("smpl_head.transformer.transformer.layers.{i}.0.norm.{p}",
     "head.decoder.layers.{i}.self_attn_norm.{p}"),
    ("smpl_head.transformer.transformer.layers.{i}.0.fn.to_qkv.{p}",
     "head.decoder.layers.{i}.self_attn.to_qkv.{p}"),
    ("smpl_head.transformer.transformer.layers.{i}.0.fn.to_out.0.{p}",
     "head.decoder.layers.{i}.self_attn.to_out.{p}"),
    ("smpl_head.transformer.transformer.layers.{i}.1.norm.{p}",
     "head.decoder.layers.{i}.cross_attn_norm.{p}"),
    ("smpl_head.transformer.transformer.layers.{i}.1.fn.to_q.{p}",
     "head.decoder.layers.{i}.cross_attn.to_q.{p}"),
    ("smpl_head.transformer.transformer.layers.{i}.1.fn.to_kv.{p}",
     "head.decoder.layers.{i}.cross_attn.to_kv.{p}"),
    ("smpl_head.transformer.transformer.layers.{i}.1.fn.to_out.0.{p}",
     "head.decoder.layers.{i}.cross_attn.to_out.{p}"),
    ("smpl_head.transformer.transformer.layers.{i}.2.norm.{p}",
     "head.decoder.layers.{i}.ff_norm.{p}"),
    ("smpl_head.transformer.transformer.layers.{i}.2.fn.net.0.{p}",
     "head.decoder.layers.{i}.ff.fc1.{p}"),
    ("smpl_head.transformer.transformer.layers.{i}.2.fn.net.3.{p}",
     "head.decoder.layers.{i}.ff.fc2.{p}"),
)
_PLACEHOLDERS = {"i": r"(?P<i>\d+)", "p": r"(?P<p>(weight|bias))"}
_BACKBONE_P = r"(?P<p>.+)"
# ``perf`` (the validation MPJPE) may be a pickled numpy scalar; numpy 1.x names it
# numpy.core.multiarray.scalar, numpy 2 numpy._core.multiarray.scalar.
_NUMPY_SCALAR = np._core.multiarray.scalar  # type: ignore[attr-defined]
_NUMPY_SCALARS: list[Any] = [
    np.dtype, _NUMPY_SCALAR, (_NUMPY_SCALAR, "numpy.core.multiarray.scalar"),
    *(type(np.dtype(t)) for t in (np.float64, np.float32, np.int64, np.int32)),
]


def _compile(template: str) -> re.Pattern[str]:
    pattern = re.escape(template).replace(r"\{", "{").replace(r"\}", "}")
    if template.startswith("backbone."):
        pattern = pattern.replace("{p}", _BACKBONE_P)
    return re.compile("^" + pattern.format(**_PLACEHOLDERS) + "$")


_FORWARD = tuple((_compile(off), ours) for off, ours in _RULES)
_BACKWARD = tuple((_compile(ours), off) for off, ours in _RULES)


def _rename(key: str, rules: tuple[tuple[re.Pattern[str], str], ...]) -> str | None:
    for pattern, template in rules:
        match = pattern.match(key)
        if match:
            return template.format(**match.groupdict())
    return None


def official_to_ours(key: str) -> str | None:
    """Our name for an official key; None when no rule knows it."""
    return _rename(key, _FORWARD)


def ours_to_official(key: str) -> str | None:
    """The official name of one of our keys; None when it has none."""
    return _rename(key, _BACKWARD)


def _report(missing: list[str], unexpected: list[str], misshaped: list[str]) -> str:
    def part(name: str, keys: list[str]) -> str:
        shown = ", ".join(keys[:20]) + (f", ... ({len(keys)} in all)" if len(keys) > 20 else "")
        return f"{name} ({len(keys)}): {shown}"
    parts = [part(n, k) for n, k in (("missing", missing), ("unexpected", unexpected),
                                       ("mis-shaped", misshaped)) if k]
    return "; ".join(parts)


def check_official_shapes(model: UHMR,
                          official_shapes: Mapping[str, tuple[int, ...]]) -> dict[str, str]:
    """Map official keys onto the model and check every shape, without touching values.

    Args:
        model: the target (may live on the meta device).
        official_shapes: official key -> shape.

    Returns:
        official key -> our key, for every key that is not skipped on purpose.

    Raises:
        CheckpointError: listing missing, unexpected and mis-shaped keys.
    """
    if model.config.head != "uhmr":
        raise CheckpointError(
            f"official checkpoints hold the transformer-decoder head; the model's head is "
            f"{model.config.head!r}")
    ours = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    mapping: dict[str, str] = {}
    unexpected, misshaped = [], []
    present = set()
    for key, shape in official_shapes.items():
        if key.startswith(SKIPPED_PREFIXES):
            continue
        target = official_to_ours(key)
        if target is None or target not in ours:
            unexpected.append(key)
            continue
        present.add(target)
        if tuple(shape) != ours[target]:
            misshaped.append(f"{key} {tuple(shape)} (model {ours[target]})")
            continue
        mapping[key] = target
    missing = sorted(ours_to_official(k) or k for k in set(ours) - present)
    if missing or unexpected or misshaped:
        raise CheckpointError("the official state dict does not fit the model: "
                              + _report(missing, sorted(unexpected), misshaped))
    return mapping


def load_official_state_dict(model: UHMR, state_dict: Mapping[str, torch.Tensor]) -> None:
    """Copy an official state dict (official names) into `model`, all or nothing.

    Raises:
        CheckpointError: see `check_official_shapes`.
    """
    mapping = check_official_shapes(model, {k: tuple(v.shape) for k, v in state_dict.items()})
    skipped = sorted({k.split(".")[0] for k in state_dict if k.startswith(SKIPPED_PREFIXES)})
    if skipped:
        logger.info("official checkpoint: skipped %s tensors on purpose", ", ".join(skipped))
    model.load_state_dict({ours: state_dict[off] for off, ours in mapping.items()}, strict=True)


def official_state_dict(model: UHMR) -> dict[str, torch.Tensor]:
    """The model's tensors under official names (``backbone.*``, ``smpl_head.*``)."""
    out = {}
    for key, value in model.state_dict().items():
        name = ours_to_official(key)
        if name is None:
            raise CheckpointError(f"{key} has no official name; is this a U-HMR (d) model?")
        out[name] = value
    return out


def read_official_file(path: str | Path) -> dict[str, torch.Tensor]:
    """The state dict inside an official file (``{"state_dict": ...}`` or a bare state dict).

    Reads with ``torch.load(weights_only=True)``: no code in the file is run.
    """
    file = Path(path)
    try:
        with torch.serialization.safe_globals(_NUMPY_SCALARS):
            obj = torch.load(file, map_location="cpu", weights_only=True)
    except FileNotFoundError as exc:
        raise CheckpointError(f"no such checkpoint: {file}") from exc
    except Exception as exc:  # a pickle with objects outside the allow-list, or a corrupt file
        raise CheckpointError(
            f"cannot read {file} as an official U-HMR checkpoint with weights_only=True: "
            f"{exc}") from exc
    state = obj.get("state_dict", obj) if isinstance(obj, dict) else obj
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{file} holds neither a state dict nor a dict with 'state_dict'")
    if state and all(k.startswith("module.") for k in state):  # saved from DataParallel
        state = {k[len("module."):]: v for k, v in state.items()}
    return state


def official_config_for(state_dict: Mapping[str, torch.Tensor]) -> UHMRConfig:
    """The released configuration (ViT-H or ResNet-50) a state dict's backbone keys point to.

    Only the keys are read: a file with other sizes fails the shape check later, and one with
    another attention split of the same width (module docstring) is indistinguishable.
    """
    if "backbone.patch_embed.proj.weight" in state_dict:
        return official_vit_huge_config()
    if "backbone.conv1.weight" in state_dict:
        return official_resnet50_config()
    raise CheckpointError("the state dict has neither a ViT nor a ResNet backbone.* ; is this "
                          "an official U-HMR checkpoint?")


def resolve_official_config(config: OfficialConfigSource) -> UHMRConfig | None:
    """A `UHMRConfig` from an official experiment YAML (path or mapping), or `config` as is.

    Raises:
        OfficialConfigError: a YAML value this project does not implement (names the key).
    """
    if config is None or isinstance(config, UHMRConfig):
        return config
    if isinstance(config, str | Path):
        return load_official_config(config)
    return official_config_from_dict(config)


def load_official_checkpoint(path: str | Path, config: OfficialConfigSource = None) -> UHMR:
    """Build a `UHMR` from an official release file.

    Args:
        path: ``checkpoint.pth.tar``, ``model_best.pth.tar`` or ``final_state.pth.tar``.
        config: the official experiment YAML the file was trained with (a path, e.g.
            ``experiments/h36m/resnet50_pos.yaml``, or its mapping), a `UHMRConfig`, or None
            for the released ViT-H / ResNet-50 sizes, picked from the backbone keys.

    Returns:
        The model in eval mode, float32, on the CPU.

    Raises:
        OfficialConfigError: a YAML value this project does not implement (names the key).
        CheckpointError: unreadable file, or tensors that do not fit (all listed).
    """
    resolved = resolve_official_config(config)  # a bad YAML fails before the file is read
    return model_from_official_state_dict(read_official_file(path), resolved)


def model_from_official_state_dict(state: Mapping[str, torch.Tensor],
                                   config: OfficialConfigSource = None) -> UHMR:
    """Build a `UHMR` around an official state dict (official names), without copying it.

    Args:
        state: official key -> tensor.
        config: as in `load_official_checkpoint`.

    Returns:
        The model in eval mode, float32; its tensors are the state dict's own (cast to float32
        where they were not).

    Raises:
        OfficialConfigError, CheckpointError: as in `load_official_checkpoint`.
    """
    resolved = resolve_official_config(config)
    preset = resolved is None
    resolved = official_config_for(state) if resolved is None else resolved
    with torch.device("meta"):  # no initialisation: every tensor comes from the file
        model = UHMR(resolved)
    try:
        mapping = check_official_shapes(model, {k: tuple(v.shape) for k, v in state.items()})
    except CheckpointError as exc:
        if not preset:
            raise
        raise CheckpointError(
            f"{exc}. These are not the released {resolved.backbone.kind} sizes: pass the "
            f"official experiment YAML the file was trained with (config=..., "
            f"`uhmr eval --official-config`)") from exc
    ours = {target: state[key] for key, target in mapping.items()}
    ours = {k: v.float() if v.is_floating_point() else v for k, v in ours.items()}
    model.load_state_dict(ours, strict=True, assign=True)
    return model.eval()


def save_official_checkpoint(path: str | Path, model: UHMR, wrap: bool = True) -> None:
    """Write the model under official names: ``{"state_dict": ...}`` or a bare state dict."""
    state = official_state_dict(model)
    torch.save({"state_dict": state} if wrap else state, Path(path))
