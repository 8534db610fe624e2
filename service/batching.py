"""Dynamic batching across requests: one inference worker per process.

Requests (each with its number of views) wait in one FIFO queue. The worker forms a batch
from the head of the queue as soon as the queued views reach ``max_batch_views``, the oldest
request has waited ``max_delay_s``, or no other request is on its way (being received or
decoded, see `Batcher.arriving`), whichever comes first. Requests are packed whole, never
split; a request larger than the budget runs alone. The batch runs on a dedicated thread so
the event loop stays free, and different view counts share one forward pass (the caller's
``run_batch`` pads them with a view mask).

Backpressure: beyond ``max_queued_views`` a request waits for room in the queue, in arrival
order, until its deadline (its views are already decoded: refusing it would throw that work
away; requests are refused at the door instead, see `service.admission`). A request whose
deadline passes while waiting or queued is dropped without being computed
(`DeadlineExceeded`). A batch that raises fails only its own requests (`BatchFailed`); the
worker carries on.
"""

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Generic, Literal, TypeVar

from service.metrics import Metrics
from service.scheduling import lower_priority
from service.stages import Stage

logger = logging.getLogger(__name__)

P = TypeVar("P")  # what a request carries into the batch
R = TypeVar("R")  # what it gets back
T = TypeVar("T")


class DeadlineExceeded(Exception):
    """The request's deadline passed; ``computed`` says whether its batch had started (504)."""

    def __init__(self, computed: bool) -> None:
        super().__init__("deadline passed " + ("during compute" if computed else "in the queue"))
        self.computed = computed


class BatchFailed(Exception):
    """The forward pass of the request's batch raised (HTTP 500)."""


class BatcherClosed(Exception):
    """The batcher is not running (shutting down or not started)."""


@dataclass(frozen=True)
class BatchInfo:
    """How a request was served: its wait, its batch's compute time and size."""

    queue_s: float  # admission -> its batch started
    compute_s: float  # the batch's run_batch call
    batch_requests: int
    batch_views: int


@dataclass(eq=False)
class _Job(Generic[P, R]):
    payload: P
    views: int
    enqueued: float
    deadline: float
    future: "asyncio.Future[tuple[R, BatchInfo]]"
    state: Literal["queued", "running", "done"] = "queued"


class Arrival:
    """One request on its way to the queue (`Batcher.arriving`); `close` is idempotent."""

    def __init__(self, batcher: "Batcher[Any, Any]") -> None:
        self._batcher = batcher
        self._open = True
        batcher._arriving += 1

    def close(self) -> None:
        if self._open:
            self._open = False
            self._batcher._arriving -= 1
            self._batcher._wakeup.set()


@dataclass
class Batcher(Generic[P, R]):
    """Packs queued requests into batches for ``run_batch(payloads) -> results`` (same order).

    Args:
        run_batch: runs one batch; called on the inference thread, one call at a time.
        max_batch_views: view budget of a batch; 1 turns batching off (one request per pass).
        max_delay_s: the longest the oldest queued request waits for companions.
        max_queued_views: the queue's bound, in views; a request beyond it waits for room (a
            request larger than the bound is queued alone).
        metrics: where queue depth, batch sizes and timings go.
    """

    run_batch: Callable[[Sequence[P]], Sequence[R]]
    max_batch_views: int
    max_delay_s: float
    max_queued_views: int
    metrics: Metrics = field(default_factory=Metrics)

    def __post_init__(self) -> None:
        self._queue: deque[_Job[P, R]] = deque()
        self._queued_views = 0
        self._arriving = 0  # requests being received or decoded, see `arriving`
        self._wakeup = asyncio.Event()
        self._room = asyncio.Event()  # set whenever the queue changes; waiters re-check
        self._room_line: deque[object] = deque()  # requests waiting for room, in order
        self._worker: asyncio.Task[None] | None = None
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="uhmr-infer",
                                            initializer=lower_priority)

    @property
    def queued_views(self) -> int:
        return self._queued_views

    async def run_on_worker_thread(self, fn: Callable[[], T]) -> T:
        """Run `fn` on the inference thread (model load, warm-up) between batches."""
        return await asyncio.get_running_loop().run_in_executor(self._executor, fn)

    def start(self) -> None:
        if self._worker is None:
            self._worker = asyncio.get_running_loop().create_task(self._work(), name="batcher")

    async def stop(self) -> None:
        """Stop the worker; queued requests fail with `BatcherClosed`."""
        if self._worker is not None:
            self._worker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._worker
            self._worker = None
        while self._queue:
            job = self._queue.popleft()
            if not job.future.done():
                job.future.set_exception(BatcherClosed("the service is shutting down"))
        self._queued_views = 0
        self._update_gauges()
        self._executor.shutdown(wait=True)

    async def submit(
        self, payload: P, views: int, timeout_s: float, arrival: "Arrival | None" = None
    ) -> tuple[R, BatchInfo]:
        """Queue one request and wait for its result.

        `arrival`, the request's mark from `arriving`, ends once the request is queued, in
        the same step, so the worker never sees it as neither arriving nor queued.

        Raises:
            DeadlineExceeded, BatchFailed, BatcherClosed.
        """
        if self._worker is None:
            raise BatcherClosed("the inference worker is not running")
        deadline = time.monotonic() + timeout_s
        await self._wait_for_room(views, deadline)
        loop = asyncio.get_running_loop()
        now = time.monotonic()
        job: _Job[P, R] = _Job(payload, views, now, deadline, loop.create_future())
        job.future.add_done_callback(_consume_exception)
        self._queue.append(job)
        self._queued_views += views
        self._update_gauges()
        if arrival is not None:
            arrival.close()
        self._wakeup.set()
        try:
            return await asyncio.wait_for(asyncio.shield(job.future),
                                          timeout=max(deadline - now, 0.0))
        except TimeoutError:
            computed = job.state != "queued"
            self._drop(job)
            self.metrics.rejections.labels(reason="deadline").inc()
            if computed:
                self.metrics.late_results.inc()
            raise DeadlineExceeded(computed) from None
        except asyncio.CancelledError:  # the client went away
            self._drop(job)
            raise

    def _fits(self, views: int) -> bool:
        return self._queued_views == 0 or self._queued_views + views <= self.max_queued_views

    async def _wait_for_room(self, views: int, deadline: float) -> None:
        """Wait, in arrival order, until `views` more views fit in the queue (a request that
        comes while others wait goes behind them); `DeadlineExceeded` at `deadline`."""
        if not self._room_line and self._fits(views):
            return
        place = object()
        self._room_line.append(place)
        try:
            while self._room_line[0] is not place or not self._fits(views):
                self._room.clear()
                await asyncio.wait_for(self._room.wait(), deadline - time.monotonic())
        except TimeoutError:
            self.metrics.expired.labels(stage=Stage.QUEUE, reason="deadline").inc()
            raise DeadlineExceeded(computed=False) from None
        finally:
            self._room_line.remove(place)
            self._room.set()  # the next in line checks again

    def _drop(self, job: _Job[P, R]) -> None:
        if job.state == "queued" and job in self._queue:
            self._queue.remove(job)
            self._queued_views -= job.views
            self._update_gauges()
        job.state = "done"

    def _update_gauges(self) -> None:
        self._room.set()
        self.metrics.queue_views.set(self._queued_views)
        self.metrics.queue_requests.set(len(self._queue))

    @contextlib.contextmanager
    def arriving(self) -> Iterator["Arrival"]:
        """Mark a request that will be submitted soon (its body is being received or decoded).

        The worker waits for companions only while such requests exist: a lone request (one
        client, or a quiet service) goes at once instead of waiting ``max_delay_s``. The mark
        ends when the request is handed to `submit` (pass the `Arrival`) or the block exits.
        """
        arrival = Arrival(self)
        try:
            yield arrival
        finally:
            arrival.close()

    async def _wait_for_companions(self) -> None:
        """Return when the head of the queue should go: budget full, its delay passed, or no
        other request on its way."""
        oldest = self._queue[0]
        while self._queued_views < self.max_batch_views and self._arriving > 0:
            remaining = oldest.enqueued + self.max_delay_s - time.monotonic()
            if remaining <= 0 or not self._queue or self._queue[0] is not oldest:
                return
            self._wakeup.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wakeup.wait(), timeout=remaining)

    def _take_batch(self) -> list[_Job[P, R]]:
        batch: list[_Job[P, R]] = []
        views = 0
        now = time.monotonic()
        while self._queue:
            job = self._queue[0]
            if job.deadline <= now:  # expired while queued: never computed
                self._queue.popleft()
                self._queued_views -= job.views
                job.state = "done"
                self.metrics.expired.labels(stage=Stage.COMPUTE, reason="deadline").inc()
                if not job.future.done():
                    job.future.set_exception(DeadlineExceeded(computed=False))
                continue
            if batch and views + job.views > self.max_batch_views:
                break
            self._queue.popleft()
            self._queued_views -= job.views
            job.state = "running"
            batch.append(job)
            views += job.views
        self._update_gauges()
        return batch

    async def _work(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            if not self._queue:
                self._wakeup.clear()
                await self._wakeup.wait()
                continue
            await self._wait_for_companions()
            batch = self._take_batch()
            if not batch:
                continue
            views = sum(j.views for j in batch)
            start = time.monotonic()
            for job in batch:
                self.metrics.queue_wait.observe(start - job.enqueued)
            self.metrics.batch_views.observe(views)
            self.metrics.batch_requests.observe(len(batch))
            self.metrics.running_views.set(views)
            try:
                results = await loop.run_in_executor(
                    self._executor, self.run_batch, [j.payload for j in batch]
                )
                if len(results) != len(batch):
                    raise RuntimeError(f"run_batch returned {len(results)} results for "
                                       f"{len(batch)} requests")
            except Exception as e:
                self.metrics.running_views.set(0)
                compute = time.monotonic() - start
                self.metrics.compute.observe(compute)
                self.metrics.batch_failures.inc()
                logger.exception("a batch of %d requests (%d views) failed", len(batch), views)
                for job in batch:
                    job.state = "done"
                    if not job.future.done():
                        job.future.set_exception(BatchFailed(f"{type(e).__name__}: {e}"))
                continue
            self.metrics.running_views.set(0)
            compute = time.monotonic() - start
            self.metrics.compute.observe(compute)
            for job, result in zip(batch, results, strict=True):
                job.state = "done"
                if not job.future.done():
                    info = BatchInfo(start - job.enqueued, compute, len(batch), views)
                    job.future.set_result((result, info))


def _consume_exception(future: "asyncio.Future[Any]") -> None:
    """Mark a future's exception retrieved (a request that timed out no longer awaits it)."""
    if not future.cancelled():
        future.exception()
