"""The answer to POST /reconstruct: what it asks for (`Options`, from the query and the Accept
header) and its bytes (`encode_answer`): the JSON with the plain GLB, or one export file in the
body (the rigged GLB, the SMPL parameters as .npz, the body as OBJ). Step 8 of
`service.pipeline` runs it on the prepare pool.
"""

import base64
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import orjson

from model.export.glb import GLB_MEDIA_TYPE
from model.export.npz import NPZ_MEDIA_TYPE
from model.export.obj import OBJ_MEDIA_TYPE
from service.batching import BatchInfo

if TYPE_CHECKING:
    import torch

    from model.inference import Reconstruction
    from model.inference.choices import RefineMode

Mesh = Literal["glb", "none"]  # ?mesh: the GLB in the JSON, or parameters only
# What the answer is, chosen by the Accept header: the JSON, or one file in the body.
Answer = Literal["json", "glb", "npz", "obj"]
FILE_MEDIA_TYPES: dict[Answer, str] = {"glb": GLB_MEDIA_TYPE, "npz": NPZ_MEDIA_TYPE,
                                       "obj": OBJ_MEDIA_TYPE}


@dataclass(frozen=True)
class Options:
    """What the request asks for besides its images: the form's boxes and the query."""

    boxes: str | None  # the ``boxes`` field as sent (JSON), parsed by `receive`
    mesh: Mesh
    refine: "RefineMode | None"  # ?refine; None: the service's default (`Predictor.should_refine`)
    keypoints: bool  # also run the keypoint model inside given boxes
    accept: str | None  # the Accept header

    @property
    def answer(self) -> Answer:
        """The file the Accept header names (the rigged GLB, the SMPL parameters as .npz, the
        body as OBJ), else the JSON."""
        for answer, media_type in FILE_MEDIA_TYPES.items():
            if self.accept is not None and media_type in self.accept:
                return answer
        return "json"

    @property
    def with_mesh(self) -> bool:
        """Whether the answer carries a mesh: the GLB or OBJ file, or the JSON's GLB."""
        return self.answer in ("glb", "obj") or (self.answer == "json" and self.mesh == "glb")


def encode_answer(reconstruction: "Reconstruction", options: Options, info: BatchInfo,
                  model: dict[str, Any], start: float,
                  body_model: "torch.nn.Module") -> tuple[bytes, dict[str, float]]:
    """The answer's bytes, off the event loop: the file the Accept header asked for (the
    rigged GLB of `body_model`, the .npz or the OBJ), or the JSON with the plain GLB; and the
    timing, whose total (from `start`) includes building them."""
    from model.export.glb import reconstruction_glb

    if options.answer != "json":
        content = export_file(options.answer, reconstruction, body_model)
        return content, _timing(info, start)
    glb = reconstruction_glb(reconstruction) if options.mesh == "glb" else None
    body = reconstruction.to_dict()
    timing = _timing(info, start)
    body["mesh_glb_base64"] = base64.b64encode(glb).decode() if glb is not None else None
    body["timing"] = timing
    body["batch"] = {"requests": info.batch_requests, "views": info.batch_views}
    body["model"] = model
    return encode_response(body), timing


def encode_measured(*args: Any) -> tuple[bytes, dict[str, float], tuple[float, float]]:
    """`encode_answer` (same arguments), and the CPU and wall seconds it took on this
    thread."""
    cpu_start, wall_start = time.thread_time(), time.monotonic()
    content, timing = encode_answer(*args)
    return content, timing, (time.thread_time() - cpu_start, time.monotonic() - wall_start)


def export_file(answer: Answer, reconstruction: "Reconstruction",
                body_model: "torch.nn.Module") -> bytes:
    """The bytes of one export format (`model.export`): the rigged GLB, the .npz or the OBJ."""
    if answer == "glb":
        from model.body.smpl import SMPL
        from model.export.rigged import rigged_glb

        if not isinstance(body_model, SMPL):
            raise TypeError(f"a rigged GLB needs an SMPL body, got {type(body_model).__name__}")
        return rigged_glb(reconstruction, body_model)
    if answer == "npz":
        from model.export.npz import smpl_npz

        return smpl_npz(reconstruction)
    from model.export.obj import body_obj

    return body_obj(reconstruction)


def _timing(info: BatchInfo, start: float) -> dict[str, float]:
    return {"queue_ms": info.queue_s * 1000.0, "inference_ms": info.compute_s * 1000.0,
            "total_ms": (time.monotonic() - start) * 1000.0}


def without_none(value: Any) -> Any:
    """`value` with every None-valued dict entry left out, at any depth (the layout of
    ``model_dump(exclude_none=True)``)."""
    if isinstance(value, dict):
        return {k: without_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list) and value and isinstance(value[0], dict):
        return [without_none(v) for v in value]
    return value


def encode_response(body: dict[str, Any]) -> bytes:
    """The JSON bytes of a response body this module built.

    The body is built by our own code from typed results, so it is not validated again
    against `ReconstructResponse` (that cost more than the JSON itself); a test checks that
    these bytes equal the validated model's dump for every kind of response. orjson writes
    floats in the same shortest round-trip form as the json module.
    """
    return orjson.dumps(without_none(body))
