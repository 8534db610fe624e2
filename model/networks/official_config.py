"""An official U-HMR experiment YAML (``experiments/<dataset>/<name>.yaml``) as a `UHMRConfig`.

The official runner reads these files with yacs (``get_config(..., merge=False)``, so only the
code's own ``.get`` defaults apply); here they are read with plain YAML (`yaml.safe_load`, the
parser yacs itself uses). Only the keys that shape the network are read:

- ``MODEL.BACKBONE.TYPE`` ``resnet`` with ``NUM_LAYERS: 50`` -> ``backbone``: ResNet-50;
  ``vit`` -> ``backbone``: ViT-H/16 (the official ``vit()`` builds ViT-H whatever else is set);
- ``MODEL.IMAGE_SIZE`` ``[256, 256]`` (the default) -> ``image_size`` 256;
- ``MODEL.SMPL_HEAD.TYPE`` ``transformer_decoder`` -> ``head`` ``uhmr``;
- ``MODEL.SMPL_HEAD.POSITIONAL_ENCODING`` ``SinePositionalEncoding3D`` -> ``position.enabled``
  True; absent (the older ``resnet50.yaml``) -> False;
- ``MODEL.SMPL_HEAD.TRANSFORMER_DECODER`` ``dim`` (default 1024), ``depth``, ``heads``,
  ``dim_head`` (default 64), ``mlp_dim``, ``dropout`` (default 0) -> the same ``decoder``
  fields; ``context_dim`` is checked against the backbone's width (2048 or 1280).

The attention split ``heads`` x ``dim_head`` is one of the things only the YAML can say: the
checkpoint's tensors hold the product (``to_q`` is ``(heads*dim_head, dim)``), so 2 x 32 and
4 x 16 load the same tensors and compute different functions.

Refused with an `OfficialConfigError` naming the key, unless they hold the one value this
project builds (the official default applies when a key is absent):
- ``MODEL.BACKBONE.TYPE``: ``swin_v2`` and unknown backbones; ``MODEL.BACKBONE.NUM_LAYERS``:
  101 and 152 (only 50), or missing for a ResNet;
- ``MODEL.IMAGE_SIZE`` other than 256 x 256;
- ``MODEL.SMPL_HEAD.TYPE``: ``fcn``, ``transformer_decoder_token``, ``fcn_fusion`` (Table 1
  (a)-(c): built here, but their official weights do not load) and unknown heads;
- ``MODEL.SMPL_HEAD.IEF_ITERS`` (1), ``JOINT_REP`` (``6d``), ``TRANSFORMER_INPUT``
  (``zero``), ``POSITIONAL_ENCODING`` (``SinePositionalEncoding3D`` or none);
- under ``TRANSFORMER_DECODER``: ``num_tokens`` (1), ``token_dim`` (1), ``emb_dropout`` (0),
  ``emb_dropout_type`` (drop / zero / normal, all no-ops at 0), ``norm`` (``layer``),
  ``skip_token_embedding`` (false), a ``context_dim`` that is not the backbone's width, a
  missing ``depth`` / ``heads`` / ``mlp_dim`` / ``context_dim``, and any unknown key (the
  official ``TransformerDecoder`` would fail on it);
- ``SMPL.NUM_BODY_JOINTS`` (23), ``EXTRA.FOCAL_LENGTH`` (5000).

Ignored on purpose, as they do not change the function a checkpoint computes:
``MODEL.SMPL_HEAD.IN_CHANNELS`` (read by the MLP heads only; the released ViT file says 2048),
``TRANSFORMER_DECODER.norm_cond_dim`` (``ada`` norm only) and ``pos_embedding`` (an unused
argument), ``INIT_DECODER_XAVIER`` (initialisation; every weight comes from the checkpoint),
``SMPL.MEAN_PARAMS`` (the checkpoint holds the mean-parameter buffers), and every path,
dataset, training, loss and test setting. The CPE and position-adapter sizes are fixed in the
official code, and they are our defaults.
"""

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from model.config import (
    VIT_SIZES,
    BackboneConfig,
    DecoderConfig,
    PositionConfig,
    ResNetConfig,
    UHMRConfig,
)
from model.networks.errors import NetworkConfigError

HEAD = "MODEL.SMPL_HEAD"
DECODER = f"{HEAD}.TRANSFORMER_DECODER"
DECODER_KEYS = (  # the official TransformerDecoder's arguments
    "num_tokens", "token_dim", "dim", "depth", "heads", "mlp_dim", "dim_head", "dropout",
    "emb_dropout", "emb_dropout_type", "norm", "norm_cond_dim", "context_dim",
    "skip_token_embedding", "pos_embedding",
)
OTHER_HEADS = {  # official SMPL_HEAD.TYPE -> what it is (Table 1 of the paper)
    "fcn": "the MLP head, variant (a)",
    "transformer_decoder_token": "the independent-tokens head, variant (b)",
    "fcn_fusion": "the decoupled MLP head, variant (c)",
}
RESNET_DEPTHS = (50, 101, 152)  # the official resnet_spec
BACKBONE_WIDTH = {"resnet": 2048, "vit": VIT_SIZES["huge"].embed_dim}
_MISSING = object()


class OfficialConfigError(NetworkConfigError):
    """An official experiment YAML this project cannot build; `key` names the YAML key.

    Attributes:
        key: the dotted YAML key, e.g. ``MODEL.SMPL_HEAD.IEF_ITERS`` ("" for the whole file).
    """

    def __init__(self, key: str, message: str, source: str = "") -> None:
        self.key = key
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{key}: {message}" if key else f"{where}{message}")


class _Reader:
    """Typed look-ups in the nested YAML mapping; every error names its key."""

    def __init__(self, data: Mapping[str, Any], source: str) -> None:
        self.data = data
        self.source = source

    def error(self, key: str, message: str) -> OfficialConfigError:
        return OfficialConfigError(key, message, self.source)

    def get(self, key: str, default: Any = _MISSING) -> Any:
        node: Any = self.data
        for part in key.split("."):
            if not isinstance(node, Mapping) or part not in node:
                if default is _MISSING:
                    raise self.error(key, "is missing; is this an official experiment YAML?")
                return default
            node = node[part]
        return node

    def integer(self, key: str, default: Any = _MISSING) -> int:
        value = self.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise self.error(key, f"must be a positive integer, got {value!r}")
        return value

    def number(self, key: str, default: Any = _MISSING) -> float:
        value = self.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float) or value < 0:
            raise self.error(key, f"must be a non-negative number, got {value!r}")
        return float(value)

    def require(self, key: str, default: Any, allowed: tuple[Any, ...], why: str) -> Any:
        """The value at `key` (`default` when absent), refused unless it is in `allowed`."""
        value = self.get(key, default)
        if isinstance(value, bool) and not any(isinstance(a, bool) for a in allowed):
            raise self.error(key, f"{value!r} is not one of {list(allowed)}")
        if value not in allowed:
            shown = allowed[0] if len(allowed) == 1 else list(allowed)
            raise self.error(key, f"{value!r} is not implemented here ({why}); only "
                                  f"{shown!r} is")
        return value


def read_official_yaml(path: str | Path) -> dict[str, Any]:
    """The mapping in an official experiment YAML file (plain YAML, no yacs).

    Raises:
        OfficialConfigError: no such file, not YAML, or not a mapping.
    """
    file = Path(path)
    try:
        data = yaml.safe_load(file.read_text())
    except FileNotFoundError as exc:
        raise OfficialConfigError("", f"no such official experiment YAML: {file}") from exc
    except OSError as exc:
        raise OfficialConfigError("", f"cannot read {file}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise OfficialConfigError("", f"{file} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise OfficialConfigError("", f"{file} holds no mapping; an official experiment YAML "
                                      f"has MODEL, SMPL, TRAIN, ... sections")
    return data


def _backbone(r: _Reader) -> BackboneConfig:
    kind = r.get("MODEL.BACKBONE.TYPE")
    if kind == "vit":
        return BackboneConfig(kind="vit", vit=VIT_SIZES["huge"])
    if kind == "resnet":
        depth = r.integer("MODEL.BACKBONE.NUM_LAYERS")
        if depth not in RESNET_DEPTHS:
            raise r.error("MODEL.BACKBONE.NUM_LAYERS",
                          f"{depth} is not an official ResNet depth {list(RESNET_DEPTHS)}")
        if depth != 50:
            raise r.error("MODEL.BACKBONE.NUM_LAYERS",
                          f"ResNet-{depth} is not implemented here; only ResNet-50 is")
        return BackboneConfig(kind="resnet", resnet=ResNetConfig(depth=50))
    if kind == "swin_v2":
        raise r.error("MODEL.BACKBONE.TYPE", "the Swin-V2 backbone is not implemented here; "
                                             "only 'resnet' (50) and 'vit' (ViT-H) are")
    raise r.error("MODEL.BACKBONE.TYPE", f"unknown backbone {kind!r}; the official code knows "
                                         f"'resnet', 'vit' and 'swin_v2'")


def _decoder(r: _Reader) -> DecoderConfig:
    section = r.get(DECODER)
    if not isinstance(section, Mapping):
        raise r.error(DECODER, f"must be a mapping of TransformerDecoder arguments, got "
                               f"{section!r}")
    unknown = sorted(set(section) - set(DECODER_KEYS))
    if unknown:
        raise r.error(f"{DECODER}.{unknown[0]}",
                      f"is not an argument of the official TransformerDecoder {DECODER_KEYS}")
    r.require(f"{DECODER}.num_tokens", 1, (1,), "one SMPL query token")
    r.require(f"{DECODER}.token_dim", 1, (1,), "a zero input token of width 1")
    r.require(f"{DECODER}.skip_token_embedding", False, (False,), "the token embedding")
    r.require(f"{DECODER}.norm", "layer", ("layer",), "pre-norm LayerNorm layers")
    emb_dropout = r.number(f"{DECODER}.emb_dropout", 0.0)
    if emb_dropout != 0.0:
        raise r.error(f"{DECODER}.emb_dropout",
                      f"{emb_dropout} is not implemented here (token dropout); only 0 is")
    r.require(f"{DECODER}.emb_dropout_type", "drop", ("drop", "zero", "normal"),
              "the official kinds")
    return DecoderConfig(
        dim=r.integer(f"{DECODER}.dim", 1024),
        depth=r.integer(f"{DECODER}.depth"),
        heads=r.integer(f"{DECODER}.heads"),
        dim_head=r.integer(f"{DECODER}.dim_head", 64),
        mlp_dim=r.integer(f"{DECODER}.mlp_dim"),
        dropout=r.number(f"{DECODER}.dropout", 0.0),
    )


def official_config_from_dict(data: Mapping[str, Any], source: str = "") -> UHMRConfig:
    """The `UHMRConfig` of an official experiment YAML already read into a mapping.

    Args:
        data: the YAML's top-level mapping (``MODEL``, ``SMPL``, ``EXTRA``, ...).
        source: the file name for messages ("" for none).

    Returns:
        The network the official code builds from `data` (the module docstring lists
        which key sets which field).

    Raises:
        OfficialConfigError: a missing key or a value this project does not implement; the
            message names the YAML key.
    """
    r = _Reader(data, source)
    head = r.get(f"{HEAD}.TYPE")
    if head in OTHER_HEADS:
        raise r.error(f"{HEAD}.TYPE", f"{head!r} is {OTHER_HEADS[head]}, whose official "
                                      f"weights cannot be loaded here; only "
                                      f"'transformer_decoder' (U-HMR) can")
    if head != "transformer_decoder":
        raise r.error(f"{HEAD}.TYPE", f"unknown head {head!r}")
    iterations = r.integer(f"{HEAD}.IEF_ITERS", 1)
    if iterations != 1:
        raise r.error(f"{HEAD}.IEF_ITERS", f"{iterations} decoder iterations are not "
                                           f"implemented here; only 1 is")
    r.require(f"{HEAD}.JOINT_REP", "6d", ("6d",), "SPIN's 6D rotations")
    r.require(f"{HEAD}.TRANSFORMER_INPUT", "zero", ("zero",), "a zero query token")
    encoding = r.get(f"{HEAD}.POSITIONAL_ENCODING", None)
    if encoding not in (None, "None", "SinePositionalEncoding3D"):
        raise r.error(f"{HEAD}.POSITIONAL_ENCODING",
                      f"{encoding!r} is not implemented here; only 'SinePositionalEncoding3D' "
                      f"(or none) is")
    size = r.get("MODEL.IMAGE_SIZE", [256, 256])
    if not isinstance(size, list | tuple) or list(size) != [256, 256]:
        raise r.error("MODEL.IMAGE_SIZE", f"{size!r}: the official networks are built for "
                                          f"256x256 crops only")
    r.require("SMPL.NUM_BODY_JOINTS", 23, (23,), "SMPL's 23 body joints")
    r.require("EXTRA.FOCAL_LENGTH", 5000, (5000, 5000.0), "the camera model's 5000 px")
    backbone = _backbone(r)
    decoder = _decoder(r)
    context = r.integer(f"{DECODER}.context_dim")
    width = BACKBONE_WIDTH[backbone.kind]
    if context != width:
        raise r.error(f"{DECODER}.context_dim",
                      f"{context} does not match the {backbone.kind} backbone's {width} "
                      f"channels, which the decoder attends to and the camera head pools")
    return UHMRConfig(backbone=backbone, image_size=256, head="uhmr", decoder=decoder,
                      position=PositionConfig(enabled=encoding == "SinePositionalEncoding3D"))


def load_official_config(path: str | Path) -> UHMRConfig:
    """The `UHMRConfig` of an official experiment YAML file (see `official_config_from_dict`).

    Raises:
        OfficialConfigError: unreadable file, or a value this project does not implement.
    """
    return official_config_from_dict(read_official_yaml(path), source=str(path))
