"""LiteRT (the TFLite runtime) behind a thread-safe call: one interpreter per thread.

A `tflite Interpreter` holds its input and output buffers, so two threads must never share
one. `TfliteModel` reads the file once and builds an interpreter lazily in each thread that
calls it. `ai_edge_litert` is imported there, so importing `model` does not import it.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

ASSETS = Path(__file__).resolve().parent / "assets"
DETECTOR_PATH = ASSETS / "pose_detection.tflite"
LANDMARK_PATH = ASSETS / "pose_landmark_full.tflite"


class KeypointModelError(RuntimeError):
    """A BlazePose model file is missing or cannot be loaded by LiteRT."""


class TfliteModel:
    """A .tflite model callable from any thread.

    Args:
        path: the .tflite file.
        num_threads: CPU threads each interpreter may use (XNNPACK).
    """

    def __init__(self, path: str | Path, num_threads: int = 1) -> None:
        self.path = Path(path)
        self.num_threads = num_threads
        try:
            self._content = self.path.read_bytes()
        except OSError as exc:
            raise KeypointModelError(
                f"{self.path}: cannot read the model file ({exc}); re-extract it with "
                "`python -m model.keypoints.extract_assets <mediapipe-0.10.21 wheel>`"
            ) from exc
        self._local = threading.local()

    def _interpreter(self) -> Any:
        it = getattr(self._local, "interpreter", None)
        if it is None:
            try:
                from ai_edge_litert.interpreter import Interpreter
            except ImportError as exc:
                raise KeypointModelError(
                    "ai-edge-litert is not installed: `pip install ai-edge-litert==2.4.1`"
                ) from exc
            it = Interpreter(model_content=self._content, num_threads=self.num_threads)
            it.allocate_tensors()
            outputs = it.get_output_details()
            # "Identity", "Identity_1", ...: the graph's output order
            self._local.outputs = [d["index"] for d in sorted(outputs, key=lambda d: d["name"])]
            self._local.input = it.get_input_details()[0]["index"]
            self._local.interpreter = it
        return it

    @property
    def input_shape(self) -> tuple[int, ...]:
        """The model's input shape, e.g. (1, 224, 224, 3)."""
        it = self._interpreter()
        return tuple(int(s) for s in it.get_input_details()[0]["shape"])

    def __call__(self, x: np.ndarray) -> list[np.ndarray]:
        """Run the model.

        Args:
            x: the input tensor, float32, of `input_shape`.

        Returns:
            The outputs in the graph's order (Identity, Identity_1, ...), each copied out of
            the interpreter with its batch axis.
        """
        it = self._interpreter()
        it.set_tensor(self._local.input, np.ascontiguousarray(x, dtype=np.float32))
        it.invoke()
        return [np.array(it.get_tensor(i)) for i in self._local.outputs]
