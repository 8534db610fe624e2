"""Does batching BlazePose's views help on LiteRT? CPU ms per view at batch 1, 2, 4, 8.

The BlazePose graphs take one image ([1, H, W, 3]); LiteRT can resize the input to [N, H, W, 3]
and run N images in one invoke (XNNPACK, one thread, as `model.keypoints` runs them). This
times both models, in one process, on one real synthetic view, as process CPU time per image.

    nice .venv/bin/python bench/litert_batch.py
"""

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.serve_load import machine, render_pool  # noqa: E402


def cpu_ms_per_image(content: bytes, shape: tuple[int, int, int], batch: int,
                     repeats: int) -> float:
    from ai_edge_litert.interpreter import Interpreter

    it = Interpreter(model_content=content, num_threads=1)
    index = it.get_input_details()[0]["index"]
    it.resize_tensor_input(index, [batch, *shape])
    it.allocate_tensors()
    x = np.random.default_rng(0).uniform(0, 1, (batch, *shape)).astype(np.float32)
    it.set_tensor(index, x)
    it.invoke()  # warm-up
    start = time.process_time()
    for _ in range(repeats):
        it.set_tensor(index, x)
        it.invoke()
    return 1000.0 * (time.process_time() - start) / (repeats * batch)


def main() -> int:
    from model.keypoints.runtime import DETECTOR_PATH, LANDMARK_PATH

    render_pool(1, 0, (640, 480))  # the same import path as the serving benchmarks
    rows = []
    for name, path, shape in (("detector", DETECTOR_PATH, (224, 224, 3)),
                              ("landmarks (full)", LANDMARK_PATH, (256, 256, 3))):
        content = path.read_bytes()
        for batch in (1, 2, 4, 8):
            rows.append((name, batch, cpu_ms_per_image(content, shape, batch, max(4, 32 // batch))))
    lines = [
        f"Command: `nice .venv/bin/python {' '.join(sys.argv)}`; machine: {machine()}.",
        "",
        "| model | batch | CPU ms per image |",
        "|---|---|---|",
        *[f"| {n} | {b} | {ms:.1f} |" for n, b, ms in rows],
    ]
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
