"""Admission's forecast: what a request costs on the path it takes, and when the work admitted
ahead of it will be done.

A request's path is which stages its options run (`Path`): every request is received (the
event loop's work: the connection, the body and its multipart parsing, the answer sent; learned
as the loop thread's CPU per view planned, `service.admission`), decoded, computed
(the forward pass and the read-out) and answered; a view without a box (or a request asking for
keypoints or refinement) also runs the keypoint model's detection; a refined request is fitted;
a mesh answer builds a GLB or OBJ (its cost, ``mesh``, includes the rest of the answer,
``respond`` otherwise). Each stage's cost is learned online (`Costs.observe`: a
moving average of the CPU seconds it took per view, or per request for the answer), seeded by
the warm-up (`service.warmup`), so the forecast knows the default path's 75 ms a view of
detection and refinement from the first request on.

Seconds are CPU seconds, read from the thread's own clock (`time.thread_time`; the forward
pass's times its intra-op threads): contention does not inflate them, so costs measured in a
quiet warm-up and under a burst agree. `Forecast.seconds` turns them into wall seconds with
the parallelism that runs them:

- all the work ahead over the cores the process may use;
- the prepare pool's stages over its threads (each one core at most);
- the inference thread's stages, run serially (the forward pass over its intra-op cores);
- the event loop's, run serially;

the largest of the four (`Forecast.ideal`). A request behind a queue is done once the work
ahead and its own are (that bound), and its own stages have then still run one after another:
a pipeline drains a queue at its throughput and adds one request's latency (`Forecast.until`:
the bound plus the request's own chain, `Forecast.serial`; a request with nothing ahead, its
chain alone). That ideal time through the forecast's calibration (`Calibration`) is the
forecast: a line, ``slope x ideal + delay``, fitted by least squares to the (ideal seconds
forecast, wall seconds taken) of the planned requests, from their plan to their last stage
(`service.admission`), forgetting over `MEMORY_REQUESTS` requests. Its slope is drawn towards a
prior at the weight `SLOPE_PRIOR_S2`: a closed loop's requests, all behind about the same
queue, do not tell a slope (on the mixed path its cheap and dear requests took the same wall,
and at a weight of 1 s^2 the slope fell to 0.65 and the next 50-burst missed 8 deadlines). The
prior is the warm-up's ratio of wall to ideal seconds, giving way to 1 over the first
`MEMORY_REQUESTS` requests, and the warm-up's loaded runs are the line's first points: a fresh
server's first burst is forecast as the warm-up ran (with a prior of 1 from the start, 5-11 of
a cold 200-burst missed). The line holds what the ideal times leave out, whatever its cause:
the event loop receiving and parsing bodies, the batcher's wait, the GIL, a client or another
process on the same cores; its delay is what every request pays whatever is ahead of it. Logged
on the default path (AMD EPYC, bench/results/overload.md), the requests of a closed loop
(0.6-0.9 ideal s) and of two 200-bursts (0.2-3.4 ideal s) took about 0.92-0.95 s per ideal
second plus 0.26-0.36 s, a line through both; a ratio, the calibration before, learnt 1.3-1.4
from the closed loop, and so forecast the burst's last admitted requests 30-40% too long.
Admission compares the forecast with the request's remaining time (`service.admission`).
"""

import math
import os
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Literal, get_args

CostStage = Literal["receiving", "decoding", "detection", "forward", "refinement", "mesh",
                    "respond"]
COST_STAGES: tuple[CostStage, ...] = get_args(CostStage)
PER_REQUEST: frozenset[CostStage] = frozenset({"mesh", "respond"})  # cost per request, not view
PREPARE_STAGES: frozenset[CostStage] = frozenset({"decoding", "detection", "mesh", "respond"})
LOOP_STAGES: frozenset[CostStage] = frozenset({"receiving"})  # on the event loop
SMOOTHING = 0.2  # weight of a new measurement in a moving average
MEMORY_REQUESTS = 50.0  # the calibration forgets over this many planned requests
SLOPE_PRIOR_S2 = 10.0  # the weight (ideal seconds squared) of the slope prior
MAX_SLOPE = 8.0  # the slope stays within [1/8, 8]
MAX_DELAY_S = 10.0  # and the fixed delay within [0, 10] s

Work = dict[CostStage, float]  # CPU seconds by stage
Spent = dict[CostStage, tuple[float, float]]  # measured (CPU seconds, wall seconds) by stage


@dataclass(frozen=True)
class Path:
    """Which stages a request runs, from its options and boxes."""

    detection: bool  # the keypoint model runs on some view (no box, keypoints or refinement)
    refinement: bool
    mesh: bool  # the answer carries a GLB or OBJ

    @property
    def label(self) -> str:
        """The ``path`` label of the admission counters: boxes|detection [+refine] [+mesh]."""
        parts = ["detection" if self.detection else "boxes"]
        parts += ["refine"] * self.refinement + ["mesh"] * self.mesh
        return "+".join(parts)

    def stages(self) -> tuple[CostStage, ...]:
        return tuple(s for s in COST_STAGES
                     if (s != "detection" or self.detection)
                     and (s != "refinement" or self.refinement)
                     and (s != "mesh" or self.mesh)
                     and (s != "respond" or not self.mesh))


def usable_cores() -> int:
    """The CPUs this process may run on (its affinity; cgroup quotas are not read)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@dataclass
class Costs:
    """Each stage's moving averages: CPU seconds per view (per request for `PER_REQUEST`), and
    the wall seconds its thread took per CPU second (`wall_per_cpu`, shown in /metrics: 1 alone
    on a core, more when the thread waits for a core or the GIL, less for the forward pass's
    several cores; the forecast's bounds do not use it, see the module doc)."""

    per_unit: dict[CostStage, float] = field(default_factory=dict)
    wall_per_cpu: dict[CostStage, float] = field(default_factory=dict)

    def observe(self, stage: CostStage, cpu_s: float, units: int,
                wall_s: float | None = None) -> None:
        if units <= 0:
            return
        _smooth(self.per_unit, stage, cpu_s / units)
        if wall_s is not None and cpu_s > 0:
            _smooth(self.wall_per_cpu, stage, wall_s / cpu_s)

    def plan(self, path: Path, views: int) -> Work:
        """CPU seconds by stage for a request of `views` views on `path` (stages not yet
        measured cost 0)."""
        return {s: self.per_unit.get(s, 0.0) * (1 if s in PER_REQUEST else views)
                for s in path.stages()}


@dataclass
class Forecast:
    """Seconds until work is done, from its CPU seconds by stage and the parallelism.

    Args:
        cores: CPUs the process may use.
        prepare_threads: the prepare pool's threads.
        forward_cores: cores the forward pass keeps busy (torch's intra-op threads on a CPU;
            1 on a GPU, whose host thread waits).
    """

    cores: int
    prepare_threads: int
    forward_cores: int = 1
    costs: Costs = field(default_factory=Costs)
    calibration: "Calibration" = field(default_factory=lambda: Calibration())

    def _wall(self, stage: CostStage, cpu_s: float) -> float:
        """A stage's CPU seconds as its thread's wall seconds with its cores to itself."""
        return cpu_s / self.forward_cores if stage == "forward" else cpu_s

    def ideal(self, work: Mapping[CostStage, float]) -> float:
        """Seconds for `work` on an ideal machine: the largest of the CPU bound, the two pools'
        and the event loop's (see the module doc)."""
        total = sum(work.values())
        prepare = sum(v for s, v in work.items() if s in PREPARE_STAGES)
        loop = sum(v for s, v in work.items() if s in LOOP_STAGES)
        inference = sum(self._wall(s, v) for s, v in work.items()
                        if s not in PREPARE_STAGES | LOOP_STAGES)
        return max(total / self.cores, prepare / min(self.prepare_threads, self.cores),
                   inference, loop)

    def serial(self, work: Mapping[CostStage, float]) -> float:
        """How long one request's own `work` takes at the least, ideally: its stages run one
        after another (its views are decoded and detected in one thread)."""
        return sum(self._wall(s, v) for s, v in work.items())

    def until(self, ahead: Mapping[CostStage, float], own: Mapping[CostStage, float]) -> float:
        """Ideal seconds until a request's `own` work is done behind the work `ahead` of it, run
        in deadline order: both over the machine's parallelism, then its own chain; with
        nothing ahead, its chain (see the module doc)."""
        if not any(v > 0 for v in ahead.values()):
            return self.serial(own)
        return self.ideal(add(dict(ahead), own)) + self.serial(own)

    def seconds(self, ahead: Mapping[CostStage, float], own: Mapping[CostStage, float]
                ) -> float:
        """`until`, on this machine: through the calibration."""
        return self.calibration.wall(self.until(ahead, own))


@dataclass
class Calibration:
    """Wall seconds as a line in ideal seconds, ``slope x ideal + delay``, fitted by least
    squares to the planned requests' (ideal, wall) pairs, forgetting over `MEMORY_REQUESTS`,
    the slope drawn at the weight `SLOPE_PRIOR_S2` towards the warm-up's ratio, which gives way
    to 1 as requests come (see the module doc)."""

    seed_ratio: float = 1.0  # the warm-up's wall over ideal seconds
    seen: int = 0  # requests observed since the seed
    _n: float = 0.0  # the forgetting sums of weights, x, y, x^2 and xy
    _x: float = 0.0
    _y: float = 0.0
    _xx: float = 0.0
    _xy: float = 0.0

    def seed(self, runs: list[tuple[float, float]]) -> None:
        """The warm-up's loaded runs, (ideal, wall) seconds: points, and the slope's prior."""
        for ideal_s, wall_s in runs:
            self.observe(ideal_s, wall_s)
        ratios = [wall_s / ideal_s for ideal_s, wall_s in runs if ideal_s > 0]
        if ratios:
            self.seed_ratio = sum(ratios) / len(ratios)
        self.seen = 0

    def observe(self, ideal_s: float, wall_s: float) -> None:
        """A request forecast at `ideal_s` ideal seconds took `wall_s`."""
        keep = math.exp(-1.0 / MEMORY_REQUESTS)
        self.seen += 1
        self._n = keep * self._n + 1.0
        self._x = keep * self._x + ideal_s
        self._y = keep * self._y + wall_s
        self._xx = keep * self._xx + ideal_s * ideal_s
        self._xy = keep * self._xy + ideal_s * wall_s

    @property
    def slope(self) -> float:
        """Wall seconds per ideal second of work (the prior before any request)."""
        prior = 1.0 + (self.seed_ratio - 1.0) * math.exp(-self.seen / MEMORY_REQUESTS)
        sxx = max(0.0, self._xx - self._x * self._x / self._n) if self._n > 0 else 0.0
        sxy = self._xy - self._x * self._y / self._n if self._n > 0 else 0.0
        fitted = (sxy + SLOPE_PRIOR_S2 * prior) / (sxx + SLOPE_PRIOR_S2)  # centred sums
        return min(MAX_SLOPE, max(1.0 / MAX_SLOPE, fitted))

    @property
    def delay_s(self) -> float:
        """The wall seconds a request takes beyond its slope x ideal seconds (0 before any)."""
        return self._delay(self.slope)

    def _delay(self, slope: float) -> float:
        if self._n <= 0:
            return 0.0
        return min(MAX_DELAY_S, max(0.0, (self._y - slope * self._x) / self._n))

    def wall(self, ideal_s: float) -> float:
        slope = self.slope  # fitted once for both terms
        return slope * ideal_s + self._delay(slope)


@dataclass
class LoopMeter:
    """The event loop's CPU seconds per view planned (the ``receiving`` stage: the connections,
    the bodies and their multipart parsing, the answers sent), from the loop thread's own clock
    over windows of at least `window_s` CPU seconds. Call `sample` on the loop as each request
    is planned, with its views."""

    window_s: float = 0.05
    _start: tuple[float, int] | None = None  # (the loop's CPU seconds, views planned since)

    def sample(self, costs: Costs, views: int) -> bool:
        """Count `views`; at a window's end observe the stage into `costs` (then True)."""
        now = time.thread_time()
        if self._start is None:
            self._start = (now, 0)
            return False
        start, planned = self._start[0], self._start[1] + views
        if now - start < self.window_s:
            self._start = (start, planned)
            return False
        costs.observe("receiving", now - start, planned)
        self._start = (now, 0)
        return True


def _smooth(averages: dict[CostStage, float], stage: CostStage, value: float) -> None:
    old = averages.get(stage)
    averages[stage] = value if old is None else (1 - SMOOTHING) * old + SMOOTHING * value


def add(into: Work, more: Mapping[CostStage, float], times: float = 1.0) -> Work:
    """`into` += `times` x `more`, stage by stage (returns `into`)."""
    for stage, value in more.items():
        into[stage] = into.get(stage, 0.0) + times * value
    return into


def total(works: Iterable[Mapping[CostStage, float]]) -> Work:
    out: Work = {}
    for work in works:
        add(out, work)
    return out


class StageClock:
    """This thread's CPU and wall seconds by stage, between marks: ``mark(stage)`` ends the stage
    running (if any) and starts `stage`; `stop` ends the last and returns the spent work.

    The prepare step marks it through the Predictor's ``before_view`` (``decoding``,
    ``detection``), the forward pass through `Predictor.run`'s ``mark``.
    """

    def __init__(self, rename: Mapping[str, CostStage] | None = None) -> None:
        self.spent: Spent = {}
        self._rename = rename or {}
        self._stage: CostStage | None = None
        self._start = (time.thread_time(), time.monotonic())

    def _close(self) -> tuple[float, float]:
        now = (time.thread_time(), time.monotonic())
        if self._stage is not None:
            cpu, wall = self.spent.get(self._stage, (0.0, 0.0))
            self.spent[self._stage] = (cpu + now[0] - self._start[0],
                                       wall + now[1] - self._start[1])
        return now

    def mark(self, stage: str) -> None:
        now = self._close()
        named = self._rename.get(stage, stage)
        if named not in COST_STAGES:
            raise ValueError(f"not a cost stage: {stage!r}")
        self._stage = named
        self._start = now

    def stop(self) -> Spent:
        self._close()
        self._stage = None
        return self.spent
