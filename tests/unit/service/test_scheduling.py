"""The prepare pool runs the earliest deadline first and drops what its caller gave up."""

import asyncio
import contextlib
import threading

from service.scheduling import DeadlinePool


def test_the_earliest_deadline_runs_first() -> None:
    pool = DeadlinePool(1)
    gate, order = threading.Event(), []
    pool.submit(gate.wait, 10)  # hold the one thread while the rest queue
    futures = [pool.submit(order.append, name, deadline=d)
               for name, d in [("c", 3.0), ("a", 1.0), ("none", float("inf")), ("b", 2.0),
                               ("a2", 1.0)]]
    gate.set()
    for f in futures:
        f.result(timeout=10)
    assert order == ["a", "a2", "b", "c", "none"]
    pool.shutdown()


def test_a_caller_that_gives_up_before_the_start_drops_its_task() -> None:
    async def main() -> list[str]:
        pool = DeadlinePool(1)
        gate, ran = threading.Event(), []
        holder = pool.submit(gate.wait, 10)
        task = asyncio.create_task(pool.run(1.0, ran.append, "dropped"))
        await asyncio.sleep(0)  # the task is queued behind the holder
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task  # cancelled on the loop: the pool's task with it, before it starts
        gate.set()
        await asyncio.wrap_future(holder)
        await asyncio.wrap_future(pool.submit(ran.append, "after"))
        pool.shutdown()
        return ran

    assert asyncio.run(main()) == ["after"]


def test_an_exception_reaches_the_caller_and_the_thread_goes_on() -> None:
    pool = DeadlinePool(1)
    failed = pool.submit(int, "not a number")
    assert isinstance(failed.exception(timeout=10), ValueError)
    assert pool.submit(int, "7").result(timeout=10) == 7
    pool.shutdown()
