"""Inference: `Predictor` (images + optional boxes -> `Reconstruction`), the one door the
service uses, and the `uhmr reconstruct` subcommand (`add_arguments` / `run`)."""

from model.inference.cli import add_arguments, run
from model.inference.loading import (
    DEMO_CHECKPOINT,
    RANDOM_WEIGHTS_WARNING,
    LoadedModel,
    ModelLoadError,
    load_model,
    parse_network_config,
)
from model.inference.outputs import (
    CameraEstimate,
    Reconstruction,
    ViewReconstruction,
    reconstruction_to_dict,
)
from model.inference.predictor import (
    BOX_EXPAND,
    InferenceError,
    Predictor,
    PreparedRequest,
    PreparedView,
)

__all__ = [
    "BOX_EXPAND",
    "DEMO_CHECKPOINT",
    "RANDOM_WEIGHTS_WARNING",
    "CameraEstimate",
    "InferenceError",
    "LoadedModel",
    "ModelLoadError",
    "PreparedRequest",
    "PreparedView",
    "Predictor",
    "Reconstruction",
    "ViewReconstruction",
    "add_arguments",
    "load_model",
    "parse_network_config",
    "reconstruction_to_dict",
    "run",
]
