"""Admission and deadlines for POST /reconstruct, from the request's first byte to its answer.

`Admission` holds the limits and counters of the work in flight; the door (`service.door.Door`,
through `service.pipeline.admit`) asks it for room and holds the request's `Ticket` until the
answer has been sent. When the requests in flight, or their bytes (declared Content-Length,
then what actually arrived), are at their limits, a new request waits at the door in FIFO
order, its body unread (a socket is all it costs), up to ``max_waiting`` requests; beyond that,
or when the forecast below says it could not make its deadline, it is refused at once (429
with ``Retry-After``). Once the pipeline knows how many views a request carries, they wait
(before any is decoded) while they would pass ``max_inflight_views``. A `Ticket` holds the
request's `Stage` (receiving, decoding, queue, responding), its bytes and views, and its
deadline, which starts at the first byte. Each stage checks the deadline once before spending
work on it (`Ticket.check`); the batcher drops an expired request unstarted; and the door
answers 504 at the deadline (plus `DEADLINE_MARGIN_S`) whatever the app is doing, cancelling
what is left. A client that disconnects cancels its request the same way.

Shedding by forecast (`service.forecast`): each request's cost on its path (its views times
each stage's learned CPU seconds a view) is planned once its views, boxes and options are known
(`Ticket.plan`), and the work admitted ahead of it (the planned work not yet done of the
requests with earlier deadlines, and a typical request's for those not yet planned) is turned
into seconds by the machine's parallelism and the forecast's calibration. A request that would
then finish past `HEADROOM` x its remaining time is refused with 429 before it is decoded, its
Retry-After the seconds until the work ahead has drained enough; the door refuses the same way
before the body is read, with a typical request's plan (its event loop work, ``receiving``,
included: the loop's CPU per view planned, `service.forecast.LoopMeter`). The admitted work runs in
deadline order (`service.scheduling.DeadlinePool`, the batcher's FIFO queue), so what is
admitted finishes.
"""

import asyncio
import math
import time
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from service.errors import ServiceError
from service.forecast import CostStage, Forecast, LoopMeter, Path, Work, add, total
from service.metrics import Metrics
from service.stages import Stage

DEADLINE_MARGIN_S = 0.05  # the door's 504 comes this long after the deadline at the latest
# Plan to finish within this fraction of the remaining time: the margin for the forecast's
# error (its calibration follows the load with a lag, and on a shared machine a burst's stages
# ran up to 1.8x the CPU just learned; at 0.9, 504s in 6 of 16 bursts, bench/results/overload.md).
HEADROOM = 0.75
MAX_RETRY_AFTER_S = 60


class Expired(Exception):
    """The request's deadline passed (504) or its client went away, before `stage`."""

    def __init__(self, stage: Stage) -> None:
        super().__init__(f"the deadline passed before {stage}")
        self.stage = stage


@dataclass(eq=False)
class _Waiter:
    """A request at the door, its body unread, waiting for room in flight."""

    wake: "asyncio.Future[None]"
    declared_bytes: int
    arrived: float
    refined: bool = False


@dataclass(eq=False)
class Ticket:
    """One admitted request: what it holds and until when."""

    admission: "Admission"
    deadline: float  # time.monotonic() seconds
    timeout_s: float
    bytes: int = 0
    views: int = 0
    stage: Stage = Stage.RECEIVING
    cancelled: bool = False  # the client disconnected
    declared_bytes: int = 0  # its Content-Length (0: not declared)
    refined: bool = False  # what the door saw in its query: it asks to be refined
    left: Work | None = None  # planned CPU seconds of the stages not yet done; None: unplanned
    planned: Work = field(default_factory=dict)  # the whole plan, for the forecast's error
    planned_at: float = 0.0  # time.monotonic() of the plan
    ideal_s: float = 0.0  # the forecast's ideal seconds for it then (with the work ahead)

    def remaining(self) -> float:
        return self.deadline - time.monotonic()

    def expired(self) -> bool:
        return self.cancelled or time.monotonic() >= self.deadline

    def check(self, before: Stage) -> None:
        """Raise `Expired` (and count it) when the request should not go on to `before`."""
        if self.expired():
            reason = "disconnected" if self.cancelled else "deadline"
            self.admission.metrics.expired.labels(stage=before, reason=reason).inc()
            raise Expired(before)

    def move(self, stage: Stage) -> None:
        """Count the request in `stage` from now on (``uhmr_inflight_requests_by_stage``)."""
        self.admission.metrics.inflight.labels(stage=self.stage).dec()
        self.stage = stage
        self.admission.metrics.inflight.labels(stage=stage).inc()

    def add_bytes(self, n: int) -> None:
        self.admission.add_bytes(self, n)

    async def plan(self, path: Path, views: int) -> None:
        """Count the request's views and plan its work (see `Admission.plan`)."""
        await self.admission.plan(self, path, views)

    def done(self, stage: CostStage, cpu_s: float, units: int,
             wall_s: float | None = None) -> None:
        """The request's `stage` took `cpu_s` CPU seconds (`wall_s` on its thread's clock) for
        `units` views (or 1 request)."""
        self.admission.done(self, stage, cpu_s, units, wall_s)


@dataclass
class Admission:
    """The limits and counters of work in flight (one per app, on the event loop)."""

    max_requests: int
    max_views: int
    max_bytes: int
    timeout_s: float
    retry_after_s: int
    max_waiting: int = 0
    forecast: Forecast = field(default_factory=lambda: Forecast(cores=1, prepare_threads=1))
    metrics: Metrics = field(default_factory=Metrics)

    def __post_init__(self) -> None:
        self.requests = 0
        self.views = 0
        self.bytes = 0
        self.costs = self.forecast.costs
        self._tickets: list[Ticket] = []  # admitted, in deadline order
        # moving averages of the planned requests' work, and per declared byte, for refined
        # and unrefined requests apart (the door knows that much from the query)
        self._typical: dict[bool, Work] = {}
        self._per_byte: dict[bool, Work] = {}
        self.default_refine = False  # a request that does not say is refined (set at load)
        self._waiting: deque[_Waiter] = deque()  # FIFO at the door, bodies unread
        self._view_room = asyncio.Event()  # set whenever views in flight are released
        self.loop = LoopMeter()  # the event loop's CPU per view planned (``receiving``)

    # ---- the forecast ---------------------------------------------------------------------

    def seed(self, stage: CostStage, cpu_s: float, units: int,
             wall_s: float | None = None) -> None:
        """A measurement outside any request (the warm-up's)."""
        self.costs.observe(stage, cpu_s, units, wall_s)
        self._show_costs()

    def seed_calibration(self, runs: list[tuple[float, float]]) -> None:
        """The warm-up's loaded runs, (ideal, wall) seconds (`Calibration.seed`)."""
        self.forecast.calibration.seed(runs)
        self._show_costs()

    def done(self, ticket: Ticket, stage: CostStage, cpu_s: float, units: int,
             wall_s: float | None = None) -> None:
        """Learn `stage`'s cost from `ticket`'s measurement and take it off the work ahead."""
        planned = ticket.planned.get(stage)
        if planned is not None and planned > 0:
            self.metrics.forecast_seconds.labels(stage=stage).inc(planned)
            self.metrics.measured_seconds.labels(stage=stage).inc(cpu_s)
            self.metrics.forecast_error.labels(stage=stage).observe(cpu_s / planned)
        if ticket.left is not None:
            ticket.left.pop(stage, None)
            if not ticket.left:  # its last stage: the forecast's calibration learns
                self.forecast.calibration.observe(ticket.ideal_s,
                                                  time.monotonic() - ticket.planned_at)
        self.costs.observe(stage, cpu_s, units, wall_s)
        self._backlog()
        self._show_costs()

    def _backlog(self) -> None:
        """Show the forecast seconds of the planned work admitted and not yet done."""
        backlog = self.forecast.ideal(total(t.left for t in self._tickets if t.left is not None))
        self.metrics.backlog.set(self.forecast.calibration.slope * backlog)

    def _show_costs(self) -> None:
        for stage, value in self.costs.per_unit.items():
            self.metrics.stage_cost.labels(stage=stage).set(value)
        for stage, value in self.costs.wall_per_cpu.items():
            self.metrics.stage_wall.labels(stage=stage).set(value)
        self.metrics.calibration.set(self.forecast.calibration.slope)
        self.metrics.delay.set(self.forecast.calibration.delay_s)

    def _ahead(self, before: float) -> tuple[Work, bool]:
        """The work not yet done of the admitted requests with deadlines before `before`, and
        whether there is any (unplanned ones counted at a typical request's plan)."""
        ahead: Work = {}
        any_ahead = False
        for t in self._tickets:
            if t.deadline >= before:
                break
            any_ahead = True
            add(ahead, t.left if t.left is not None
                else (self._guess(t.declared_bytes, t.refined) or {}))
        return ahead, any_ahead

    def _refusal(self, seconds: float, remaining: float, path: str) -> ServiceError:
        """429 for a request forecast to finish in `seconds` with `remaining` left; its
        Retry-After: when the work ahead will have drained enough for it to fit."""
        self.metrics.admissions.labels(path=path, outcome="rejected").inc()
        wait = math.ceil(seconds - HEADROOM * remaining)
        retry = min(MAX_RETRY_AFTER_S, max(self.retry_after_s, wait))
        return self._busy(f"the work ahead would take about {seconds:.1f} s, past this "
                          "request's deadline", "deadline_forecast", retry)

    def _busy(self, message: str, reason: str, retry_after_s: int | None = None
              ) -> ServiceError:
        self.metrics.rejections.labels(reason=reason).inc()
        retry = self.retry_after_s if retry_after_s is None else retry_after_s
        return ServiceError(429, "too_busy", f"the service is at capacity ({message}); "
                            "retry after Retry-After seconds", None,
                            headers={"Retry-After": str(retry)})

    def _guess(self, declared_bytes: int, refined: bool) -> Work | None:
        """A request's work before it is planned: its declared bytes at the work per byte of
        the requests planned so far that were (or were not) refined, as it asks (views cost
        by their bytes, roughly), or a typical such request's where that is less; None
        before any (`learn` seeds both at the warm-up)."""
        typical = self._typical.get(refined)
        per_byte = self._per_byte.get(refined)
        if declared_bytes <= 0 or per_byte is None or typical is None:
            return typical
        # the smaller of the two: a few large images are not many views, and the door only
        # refuses what surely cannot make it (the plan, once the views are known, is exact)
        by_bytes = {s: v * declared_bytes for s, v in per_byte.items()}
        return by_bytes if sum(by_bytes.values()) < sum(typical.values()) else typical

    def learn(self, work: Work, declared_bytes: int, refined: bool) -> None:
        """A planned request's `work`, size and kind: the door's guess for the next ones."""
        def mix(old: Work | None, new: Work) -> Work:
            return dict(new) if old is None else add({s: 0.9 * v for s, v in old.items()},
                                                     new, 0.1)

        self._typical[refined] = mix(self._typical.get(refined), work)
        if declared_bytes > 0:
            self._per_byte[refined] = mix(self._per_byte.get(refined),
                                          {s: v / declared_bytes for s, v in work.items()})

    # ---- the door ---------------------------------------------------------------------------

    def _full(self, declared_bytes: int) -> str | None:
        """Which in-flight limit a new request of `declared_bytes` would pass, or None."""
        if self.requests >= self.max_requests:
            return "inflight_requests"
        if self.bytes > 0 and self.bytes + declared_bytes > self.max_bytes:
            return "inflight_bytes"
        return None

    def _late_at_door(self, before: Work, waiter: "_Waiter", now: float) -> ServiceError | None:
        """429 for a request at the door whose forecast, behind `before` (the admitted work
        and the waiters ahead of it), misses its deadline."""
        guess = self._guess(waiter.declared_bytes, waiter.refined)
        if guess is None or not any(v > 0 for v in before.values()):
            return None  # nothing ahead: it goes in (as `plan` lets a request in alone)
        forecast = self.forecast.seconds(before, guess)
        remaining = self.timeout_s - (now - waiter.arrived)
        if forecast > HEADROOM * remaining:
            return self._refusal(forecast, remaining, "unread")
        return None

    def _waiting_work(self) -> Work:
        """The admitted work not yet done and the guessed work of the waiters at the door."""
        before = self._ahead(math.inf)[0]
        for waiter in self._waiting:
            if not waiter.wake.done():
                add(before, self._guess(waiter.declared_bytes, waiter.refined) or {})
        return before

    async def wait_for_room(self, declared_bytes: int, arrived: float,
                            refined: bool = False) -> None:
        """Return once a request that arrived at `arrived` may be admitted (`refined`: its
        query asks for refinement, or leaves it to a refining default).

        Waits in FIFO order, its body unread, while the requests or bytes in flight are at
        their limits, up to ``max_waiting`` requests; the caller bounds the wait by the
        deadline. Raises `ServiceError` 429 when the waiting room is full or the forecast says
        the request could not make its deadline (checked on arrival and whenever a request
        leaves).
        """
        full = self._full(declared_bytes)
        waiter = _Waiter(asyncio.get_running_loop().create_future(), declared_bytes, arrived,
                         refined)
        refusal = self._late_at_door(self._waiting_work(), waiter, time.monotonic())
        if refusal is not None:
            raise refusal
        if full is None and not self._waiting:
            return
        if len(self._waiting) >= self.max_waiting:
            reason = "waiting_requests" if self.max_waiting or full is None else full
            self.metrics.admissions.labels(path="unread", outcome="rejected").inc()
            raise self._busy(f"{self.requests} requests in flight and {len(self._waiting)} "
                             f"waiting, the limits are {self.max_requests} and "
                             f"{self.max_waiting}", reason)
        self._waiting.append(waiter)
        self.metrics.waiting_requests.set(len(self._waiting))
        try:
            while True:
                await waiter.wake
                if self._waiting[0] is waiter and self._full(declared_bytes) is None:
                    return
                waiter.wake = asyncio.get_running_loop().create_future()
        finally:
            self._waiting.remove(waiter)
            self.metrics.waiting_requests.set(len(self._waiting))
            self._wake()

    def _wake(self) -> None:
        """Let the head of the waiting room in if it fits; refuse those that cannot make it."""
        now = time.monotonic()
        before = self._ahead(math.inf)[0]  # grows by each waiter kept in the line
        first = True
        for waiter in self._waiting:
            if waiter.wake.done():
                continue
            refusal = self._late_at_door(before, waiter, now)
            if refusal is not None:
                waiter.wake.set_exception(refusal)
                continue
            if first and self._full(waiter.declared_bytes) is None:
                waiter.wake.set_result(None)
            first = False
            add(before, self._guess(waiter.declared_bytes, waiter.refined) or {})

    @contextmanager
    def admit(self, declared_bytes: int, arrived: float, refined: bool = False
              ) -> Iterator[Ticket]:
        """Hold a ticket (deadline from `arrived`) until the request has been answered."""
        ticket = Ticket(self, arrived + self.timeout_s, self.timeout_s,
                        declared_bytes=declared_bytes, refined=refined)
        self.requests += 1
        self._enter(ticket)
        self.metrics.inflight.labels(stage=ticket.stage).inc()
        try:
            self.add_bytes(ticket, declared_bytes)
            yield ticket
        finally:
            self.requests -= 1
            self.views -= ticket.views
            self.bytes -= ticket.bytes
            self._tickets.remove(ticket)
            self.metrics.inflight.labels(stage=ticket.stage).dec()
            self._update()
            self._view_room.set()
            self._wake()

    def _enter(self, ticket: Ticket) -> None:
        """Keep `_tickets` in deadline order (arrivals come almost always in order)."""
        i = len(self._tickets)
        while i > 0 and self._tickets[i - 1].deadline > ticket.deadline:
            i -= 1
        self._tickets.insert(i, ticket)

    def add_bytes(self, ticket: Ticket, n: int) -> None:
        self.bytes += n
        ticket.bytes += n
        self._update()

    # ---- the plan ---------------------------------------------------------------------------

    async def plan(self, ticket: Ticket, path: Path, views: int) -> None:
        """Count `views` views of an admitted request on `path` and plan its work, before any
        is decoded: they wait while they would pass the views in flight (its deadline bounds
        the wait); 429 when the forecast says they cannot make it."""
        if self.loop.sample(self.costs, views):  # this request's body parsed, included
            self._show_costs()
        whole = self.costs.plan(path, views)  # the door's guesses learn it whole
        own: Work = {s: v for s, v in whole.items() if s != "receiving"}  # received: parsed
        while True:
            ahead, any_ahead = self._ahead(ticket.deadline)
            remaining = ticket.remaining()
            ideal = self.forecast.until(ahead, own)
            forecast = self.forecast.calibration.wall(ideal)
            if any_ahead and forecast > HEADROOM * remaining:
                raise self._refusal(forecast, remaining, path.label)
            if self.views == 0 or self.views + views <= self.max_views:
                break
            self._view_room.clear()
            await self._view_room.wait()
        self.metrics.admissions.labels(path=path.label, outcome="admitted").inc()
        self.views += views
        ticket.views += views
        ticket.left, ticket.planned = dict(own), dict(own)
        ticket.planned_at, ticket.ideal_s = time.monotonic(), ideal
        self.learn(whole, ticket.declared_bytes, ticket.refined)
        self._backlog()
        self._update()
        self._wake()  # the work ahead of the waiters is known better now

    def _update(self) -> None:
        self.metrics.inflight_requests.set(self.requests)
        self.metrics.inflight_views.set(self.views)
        self.metrics.inflight_bytes.set(self.bytes)
