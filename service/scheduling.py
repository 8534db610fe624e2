"""The prepare pool: threads that run the earliest deadline first.

Decoding, detection and the answer's encoding of every request run here. A plain thread pool
runs its tasks in the order they were submitted, so under a burst the answer of a request whose
forward pass is done waits behind the decoding of every request admitted after it, and each
admitted request is a little further along than the next, none finished. `DeadlinePool` runs
the waiting task with the earliest deadline (the request's, so first come first served among
requests of one timeout; ties in submission order): what was admitted first is finished first.
"""

import asyncio
import heapq
import itertools
import math
import os
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

T = TypeVar("T")

# The workers' niceness above the event loop's: under a burst the cores go to decoding,
# detection and the forward pass, and the event loop, which answers refusals (429) and health
# checks, would wait its turn behind them (bench/results/overload.md).
WORKER_NICE = 10

_Task = tuple[float, int, Callable[..., Any], tuple[Any, ...], "Future[Any]"]


def lower_priority() -> None:
    """Give the calling thread (and the threads it starts, such as torch's) `WORKER_NICE`
    (Linux: niceness is a thread's own; elsewhere nothing happens)."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WORKER_NICE)
    except (AttributeError, OSError):  # no per-thread priorities here, or not allowed
        pass


class DeadlinePool:
    """`threads` worker threads over one heap of tasks ordered by deadline.

    Args:
        threads: worker threads, started at once.
        name: the threads' name prefix.
    """

    def __init__(self, threads: int, name: str = "uhmr-prepare") -> None:
        self.threads = threads
        self._heap: list[_Task] = []
        self._order = itertools.count()
        self._ready = threading.Condition()
        self._closed = False
        self._workers = [threading.Thread(target=self._work, name=f"{name}_{i}", daemon=True)
                         for i in range(threads)]
        for worker in self._workers:
            worker.start()

    def submit(self, fn: Callable[..., T], *args: Any, deadline: float = math.inf
               ) -> "Future[T]":
        """Queue ``fn(*args)`` to run once no task with an earlier deadline waits.

        `deadline` is on `time.monotonic`'s clock; the default (none) runs after every task
        queued with one. Raises `RuntimeError` after `shutdown`.
        """
        future: Future[T] = Future()
        with self._ready:
            if self._closed:
                raise RuntimeError("the pool has been shut down")
            heapq.heappush(self._heap, (deadline, next(self._order), fn, args, future))
            self._ready.notify()
        return future

    async def run(self, deadline: float, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)`` on the pool, awaited; cancelling the caller before the task starts
        drops it (a started task runs to its end)."""
        return await asyncio.wrap_future(self.submit(fn, *args, deadline=deadline))

    def _work(self) -> None:
        lower_priority()
        while True:
            with self._ready:
                while not self._heap and not self._closed:
                    self._ready.wait()
                if not self._heap:
                    return  # closed and drained
                _, _, fn, args, future = heapq.heappop(self._heap)
            if not future.set_running_or_notify_cancel():
                continue  # its caller went away before it started
            try:
                result = fn(*args)
            except BaseException as e:  # handed to the caller, whatever it is
                future.set_exception(e)
            else:
                future.set_result(result)

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        """Stop taking tasks; run those queued (or cancel them), then end the threads."""
        with self._ready:
            self._closed = True
            if cancel_futures:
                for *_, future in self._heap:
                    future.cancel()
                self._heap.clear()
            self._ready.notify_all()
        if wait:
            for worker in self._workers:
                worker.join()
