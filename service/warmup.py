"""The forecast's seed: every stage's cost measured at start-up, before the first request.

`seed_forecast` runs the service's own steps (`service.pipeline.prepare`, `forward`,
`encode_measured`) on two views of a person shipped with the service (`VIEW_FILES`: renders of
the default body, see service/assets/README.md) on each path: boxes given, parameters only;
detection (with refinement where the predictor has a keypoint model: the default path) and a
mesh answer. Each path runs twice and the second run's CPU seconds seed the stages
(`Admission.seed`), so the first burst is admitted by what its path costs.
"""

import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING

from service.batching import BatchInfo
from service.forecast import PER_REQUEST, Work
from service.pipeline import Mesh, Options, Received, encode_measured, forward, prepare
from service.state import ServiceState

if TYPE_CHECKING:
    from model.inference import Predictor

logger = logging.getLogger("service")

VIEW_FILES = tuple(Path(__file__).parent / "assets" / f"warmup_view{i}.jpg" for i in (0, 1))
_BOX = [0.0, 0.0, 640.0, 480.0]  # the views' size: a given box that is the whole image
_RUNS = 2  # the first run of a path may pay for lazy set-up; the last one seeds


def seed_forecast(state: ServiceState, predictor: "Predictor") -> None:
    """Measure every stage on the warm-up views and seed the admission's costs (on the
    inference thread, before /ready; `state.predictor` is `predictor`)."""
    files = [p.read_bytes() for p in VIEW_FILES]
    refine = predictor.keypoints is not None
    paths: list[tuple[list[list[float]] | None, bool, Mesh]] = [
        ([_BOX] * len(files), False, "none"), (None, refine, "glb")]
    seeded: Work = {}
    for boxes, refined, mesh in paths:
        spent = _measure(state, predictor, Received(files, boxes), refined, mesh)
        for stage, cpu_s in spent.items():
            units = 1 if stage in PER_REQUEST else len(files)
            state.admission.seed(stage, cpu_s, units)
            seeded[stage] = cpu_s / units
    logger.info("forecast seeded, CPU ms a view (a request for mesh, respond): %s",
                ", ".join(f"{stage} {s * 1000:.1f}" for stage, s in seeded.items()))


def _measure(state: ServiceState, predictor: "Predictor", received: Received, refine: bool,
             mesh: Mesh) -> Work:
    """The CPU seconds by stage of the last of `_RUNS` runs of one request."""
    options = Options(boxes=None, mesh=mesh, refine=None, keypoints=False, accept=None)
    spent: Work = {}
    for _ in range(_RUNS):
        prepared, spent = prepare(predictor, state.settings, None, received, False, refine)
        [(reconstruction, share)] = forward(state, [prepared])
        _, _, encode_s = encode_measured(reconstruction, options, BatchInfo(0.0, 0.0, 1, 1),
                                         {}, time.monotonic(), predictor.body)
        spent |= share
        spent["mesh" if options.with_mesh else "respond"] = encode_s
    return spent
