"""The forecast's seed: every stage's cost measured at start-up, before the first request.

`seed_forecast` runs the service's own steps (`service.pipeline.prepare`, `forward`,
`service.answer.encode_measured`) on four views (twice each of two views of a person shipped
with the service, `VIEW_FILES`: renders of the default body, see service/assets/README.md) on
each path (boxes given, parameters only; detection, with refinement where the predictor has a
keypoint model, and a mesh answer), under load: every prepare thread preparing while the
inference thread runs a batch of the request as each is done. The mean CPU seconds seed the
stages (`Admission.seed`; the paths that run a stage weigh alike), so the first burst is
admitted by what its path costs on a busy machine;
the two paths' plans for these views, by their bytes, are the door's first guesses of a
request (`Admission.learn`).
"""

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import as_completed
from pathlib import Path as FilePath
from typing import TYPE_CHECKING

from service.answer import Mesh, Options, encode_measured
from service.batching import BatchInfo
from service.forecast import PER_REQUEST, CostStage, Path, Spent, Work, add
from service.pipeline import Received, forward, prepare, runs_detection
from service.state import ServiceState

if TYPE_CHECKING:
    from model.inference import Predictor

logger = logging.getLogger("service")

VIEW_FILES = tuple(FilePath(__file__).parent / "assets" / f"warmup_view{i}.jpg" for i in (0, 1))
_BOX = [0.0, 0.0, 640.0, 480.0]  # the views' size: a given box that is the whole image
_RUNS = 2  # preparations of the request per prepare thread while the seed measures


def seed_forecast(state: ServiceState, predictor: "Predictor") -> None:
    """Measure every stage on the warm-up views and seed the admission's costs (on the
    inference thread, before /ready; `state.predictor` is `predictor`)."""
    # each shipped view twice: a refined request of 4 views runs the fit's consistency check
    # (from 3 views, `RefineConfig.consistency_min_views`) as a multi-view request does; 2
    # views alone seeded the refinement at half its cost a view in 4-view requests
    files = [p.read_bytes() for p in VIEW_FILES] * 2
    refine = predictor.keypoints is not None
    paths: list[tuple[list[list[float]] | None, bool, Mesh]] = [
        ([_BOX] * len(files), False, "none"), (None, refine, "glb")]
    measured: dict[CostStage, tuple[float, int, float]] = {}  # CPU s, units, wall s: summed
    runs: list[tuple[float, float]] = []
    for boxes, refined, mesh in paths:
        path = Path(detection=runs_detection(predictor, boxes, False, refined),
                    refinement=refined, mesh=mesh != "none")
        spent, (loaded, last, wall_s) = _measure(state, predictor,
                                                 Received(files, boxes, path), refined, mesh)
        # the loaded run's wall against its ideal (its last step behind the rest): the
        # calibration's seed (`service.forecast.Calibration.seed`)
        runs.append((state.admission.forecast.until(add(dict(loaded), last, -1.0), last),
                     wall_s))
        for stage, (cpu_s, wall_s) in spent.items():
            units = 1 if stage in PER_REQUEST else len(files)
            cpu0, units0, wall0 = measured.get(stage, (0.0, 0, 0.0))
            measured[stage] = (cpu0 + cpu_s, units0 + units, wall0 + wall_s)
    # each stage seeded once, the paths that ran it weighing alike (a moving average over
    # them gave the first, the boxes path, 0.8 of the forward pass's seed)
    for stage, (cpu_s, units, wall_s) in measured.items():
        state.admission.seed(stage, cpu_s, units, wall_s)
    state.admission.seed_calibration(runs)
    # the door's first guesses, by bytes: a refined request on the default path, another one
    # with boxes (the door cannot see them; the plan, once the body is read, will)
    size = sum(len(f) for f in files)
    costs, admission = state.admission.costs, state.admission
    admission.default_refine = refine and predictor.refiner is not None
    admission.learn(costs.plan(Path(True, True, False), len(files)), size, True)
    admission.learn(costs.plan(Path(False, False, False), len(files)), size, False)
    logger.info("forecast seeded, CPU ms a view (a request for mesh, respond): %s; "
                "calibration %.2f x ideal + %.2f s", ", ".join(
                    f"{stage} {c / n * 1000:.1f}" for stage, (c, n, _) in measured.items()),
                state.admission.forecast.calibration.slope,
                state.admission.forecast.calibration.delay_s)


def _measure(state: ServiceState, predictor: "Predictor", received: Received, refine: bool,
             mesh: Mesh) -> tuple[Spent, tuple[Work, Work, float]]:
    """The mean CPU seconds by stage of one request, measured under load: the prepare pool's
    threads each prepare it `_RUNS` times while the inference thread runs it (a batch of its
    own) as each is done (as a burst keeps them busy: on shared or hyper-threaded cores a stage
    costs more CPU then than alone); and the loaded run's CPU seconds by stage, those of its
    last step (a preparation and the batch after it) and its wall seconds."""
    options = Options(boxes=None, mesh=mesh, refine=None, keypoints=False, accept=None)
    settings = state.settings
    prepared, _ = prepare(predictor, settings, None, received, False, refine)
    if received.path.detection:  # the keypoint interpreters, built before the load is timed
        _on_every_thread(state, prepare, predictor, settings, None, received, False, refine)
    start = time.monotonic()
    load = [state.prepare_pool.submit(prepare, predictor, settings, None, received, False,
                                      refine) for _ in range(_RUNS * state.prepare_pool.threads)]
    shares: list[Spent] = []
    for _ in as_completed(load):  # a batch for each request prepared: a pipeline's duty
        # a batch of the one request: as a closed loop's and a burst's first batches run (quiet,
        # the forward pass cost 8.3-11.1 ms a view so against 5.6-7.7 in a batch of 8 views;
        # seeded by batches of 8, a fresh server's first burst took 1.5-2x its forecast)
        (reconstruction, share), *_ = forward(state, [prepared])
        shares.append(share)
    wall_s = time.monotonic() - start
    loaded: Work = {}
    for f in load:
        add(loaded, {s: c for s, (c, _) in f.result()[1].items()})
    for share in shares:
        add(loaded, {s: c for s, (c, _) in share.items()})
    spent = _mean([f.result()[1] for f in load]) | _mean(shares)
    last = {s: c for s, (c, _) in spent.items()}
    _, _, encode_s = encode_measured(reconstruction, options, BatchInfo(0.0, 0.0, 1, 1), {},
                                     time.monotonic(), predictor.body)
    spent["mesh" if options.with_mesh else "respond"] = encode_s
    return spent, (loaded, last, wall_s)


def _on_every_thread(state: ServiceState, fn: Callable[..., object], *args: object) -> None:
    """Run ``fn(*args)`` once on each prepare thread, unmeasured: each thread has its own
    keypoint interpreter (`model.keypoints.runtime`), whose first run builds it: built inside
    the measured load, it seeded the default path's detection at 1.5-1.9x its cost."""
    threads = state.prepare_pool.threads
    together = threading.Barrier(threads)

    def once() -> None:
        fn(*args)
        together.wait(timeout=120)  # holds each thread until all have run it: one each

    for future in [state.prepare_pool.submit(once) for _ in range(threads)]:
        future.result()


def _mean(measured: list[Spent]) -> Spent:
    cpu: Work = {}
    wall: Work = {}
    for spent in measured:
        add(cpu, {s: c for s, (c, _) in spent.items()}, 1.0 / len(measured))
        add(wall, {s: w for s, (_, w) in spent.items()}, 1.0 / len(measured))
    return {s: (cpu[s], wall[s]) for s in cpu}
