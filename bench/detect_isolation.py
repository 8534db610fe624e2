"""What running the person detector in a worker process would cost, against in-process.

A worker process would turn a native crash in detection into one failed request instead of a
dead server, at the price of shipping every image to the worker and the box back. This times
HOG on the same synthetic 640x480 views in-process (the service's way) and through a
`ProcessPoolExecutor` of one worker (pickled image out, box back), one view at a time, in one
run; the difference is the isolation's cost per view.

    nice .venv/bin/python bench/detect_isolation.py --out bench/results/detect_isolation.md
"""

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.serve_load import machine, render_pool  # noqa: E402
from model.inference.detection import HogPersonDetector  # noqa: E402
from model.inference.images import decode_image  # noqa: E402

_DETECTOR = HogPersonDetector()


def detect(image: np.ndarray) -> object:
    return _DETECTOR(image)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    pool, source = render_pool(2, 0, (640, 480))
    images = [decode_image(v.jpeg, 10**8).pixels for person in pool for v in person]
    with ProcessPoolExecutor(max_workers=1) as workers:
        for image in images[:2]:  # start the worker and warm both paths
            workers.submit(detect, image).result()
            detect(image)
        times: dict[str, list[float]] = {"in-process": [], "worker process": []}
        for _ in range(args.repeats):  # interleaved, so load drifts hit both alike
            for image in images:
                t = time.perf_counter()
                detect(image)
                times["in-process"].append(time.perf_counter() - t)
                t = time.perf_counter()
                workers.submit(detect, image).result()
                times["worker process"].append(time.perf_counter() - t)
    base = float(np.median(times["in-process"]))
    lines = [
        "# Detection in a worker process vs in-process (`bench/detect_isolation.py`)",
        "",
        f"Machine: {machine()}. Views: {source}, {len(images)} views x {args.repeats}, HOG "
        "(`model.inference.detection`), one view a call. Command: `nice .venv/bin/python "
        f"bench/detect_isolation.py --repeats {args.repeats}`.",
        "",
        "| path | median ms / view | p90 ms / view | vs in-process |",
        "|---|---:|---:|---:|",
    ]
    for name, values in times.items():
        median, p90 = np.median(values) * 1000, np.percentile(values, 90) * 1000
        lines.append(f"| {name} | {median:.1f} | {p90:.1f} | {median / 1000 / base:.2f}x |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
