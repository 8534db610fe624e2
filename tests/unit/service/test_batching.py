"""The dynamic batcher: whole requests, view budget, bounded queue, deadlines, failures."""

import asyncio
import threading
from collections.abc import Sequence
from typing import Any, Literal

import pytest

from service.batching import Batcher, BatchFailed, DeadlineExceeded
from service.metrics import Metrics
from tests.support.waiting import wait_until_async


class Recorder:
    """run_batch that records each batch's payloads; can be held closed or made to fail."""

    def __init__(self) -> None:
        self.entered: list[list[str]] = []  # each batch as it reaches the gate
        self.batches: list[list[str]] = []
        self.gate = threading.Event()
        self.gate.set()
        self.fail_on: str | None = None

    def __call__(self, payloads: Sequence[str]) -> list[str]:
        self.entered.append(list(payloads))
        self.gate.wait(timeout=10)
        self.batches.append(list(payloads))
        if self.fail_on is not None and self.fail_on in payloads:
            raise RuntimeError("boom")
        return [p.upper() for p in payloads]


class HoldWatch(asyncio.Event):
    """The batcher's wake-up event, watched: `holding` is set when the worker waits on it with
    requests queued, i.e. holds them back for companions (its idle wait has an empty queue).

    The worker waits on nothing else, so the tests order themselves by this event instead of
    by sleeps that a loaded machine stretches.
    """

    def __init__(self, batcher: Batcher[str, str]) -> None:
        super().__init__()
        self.batcher = batcher
        self.holding = asyncio.Event()

    @classmethod
    def install(cls, batcher: Batcher[str, str]) -> "HoldWatch":
        watch = cls(batcher)
        batcher._wakeup = watch  # before start(): the worker's only wait
        return watch

    async def wait(self) -> Literal[True]:
        if self.batcher.queued_views > 0:
            self.holding.set()
        return await super().wait()


async def _first(task: "asyncio.Task[Any]", event: asyncio.Event) -> object:
    """`task` if it finishes before `event` is set, else `event` (no clock involved)."""
    flag = asyncio.create_task(event.wait())
    done, _ = await asyncio.wait({task, flag}, return_when=asyncio.FIRST_COMPLETED)
    flag.cancel()
    return event if flag in done else task


def _batcher(rec: Recorder, **kw: float) -> Batcher[str, str]:
    args = {"max_batch_views": 8, "max_delay_s": 0.05, "max_queued_views": 64} | kw
    return Batcher(run_batch=rec, metrics=Metrics(), **args)  # type: ignore[arg-type]


async def _submit_all(b: Batcher[str, str], items: list[tuple[str, int]],
                      timeout: float = 10.0) -> list[object]:
    tasks = [asyncio.create_task(b.submit(p, v, timeout)) for p, v in items]
    return await asyncio.gather(*tasks, return_exceptions=True)


async def _computing(rec: Recorder, payload: str, **kw: float
                     ) -> tuple[Batcher[str, str], "asyncio.Task[str]"]:
    """A started batcher (`kw` its limits) whose worker is held computing `payload` (1 view),
    the queue empty; and that request's task."""
    b = _batcher(rec, **kw)
    b.start()
    rec.gate.clear()
    running = asyncio.create_task(b.submit(payload, 1, 10))
    await wait_until_async(lambda: rec.entered == [[payload]], what=f"{payload!r} computing")
    return b, running


def test_concurrent_requests_share_batches_within_the_view_budget() -> None:
    async def main() -> tuple[Recorder, list[object]]:
        rec = Recorder()
        b = _batcher(rec)
        b.start()
        rec.gate.clear()  # hold the first batch so the rest queue up behind it
        first = asyncio.create_task(b.submit("a", 1, 10))
        await wait_until_async(lambda: rec.entered == [["a"]], what='"a" computing')
        items = [("b", 3), ("c", 2), ("d", 4), ("e", 1), ("f", 8), ("g", 9)]
        rest = asyncio.create_task(_submit_all(b, items))
        await wait_until_async(lambda: b.queued_views == 27, what="all 27 views queued")
        rec.gate.set()
        out = [await first, *await rest]
        await b.stop()
        return rec, out

    rec, out = asyncio.run(main())
    views = {"a": 1, "b": 3, "c": 2, "d": 4, "e": 1, "f": 8, "g": 9}
    assert [r[0] for r in out] == ["A", "B", "C", "D", "E", "F", "G"]  # type: ignore[index]
    assert sorted(p for batch in rec.batches for p in batch) == sorted(views)  # each once
    for batch in rec.batches:
        total = sum(views[p] for p in batch)
        assert total <= 8 or len(batch) == 1  # the 9-view request runs alone
    assert any(len(batch) > 1 for batch in rec.batches)
    assert rec.batches[1] == ["b", "c"]  # FIFO: d (4) does not fit after b + c (5)
    infos = [r[1] for r in out]  # type: ignore[index]
    assert all(i.batch_views == sum(views[p] for p in batch)  # type: ignore[attr-defined]
               for i, batch in zip(infos[1:3], [rec.batches[1]] * 2, strict=True))


def test_a_full_queue_makes_requests_wait_for_room_until_their_deadline() -> None:
    async def main() -> tuple[Recorder, list[object], object]:
        rec = Recorder()
        b, running = await _computing(rec, "a", max_queued_views=4, max_batch_views=4)
        queued = asyncio.create_task(_submit_all(b, [("b", 3), ("c", 1)]))
        await wait_until_async(lambda: b.queued_views == 4, what='"b" and "c" queued')
        assert b.queued_views == 4
        waiting = asyncio.create_task(b.submit("d", 1, 10))
        expiring = asyncio.create_task(_submit_all(b, [("e", 2)], timeout=0.2))
        late = (await expiring)[0]  # "e" waited for room until its deadline
        assert b.queued_views == 4 and not waiting.done()  # "d" waits for room, not refused
        rec.gate.set()
        out = [await running, *await queued, await waiting]
        await b.stop()
        return rec, out, late

    rec, out, late = asyncio.run(main())
    assert [r[0] for r in out] == ["A", "B", "C", "D"]  # type: ignore[index]
    assert isinstance(late, DeadlineExceeded) and not late.computed
    assert all("e" not in batch for batch in rec.batches)  # expired while waiting: not computed


def test_requests_waiting_for_room_enter_the_queue_in_arrival_order() -> None:
    async def main() -> list[str]:
        rec = Recorder()
        b, running = await _computing(rec, "a", max_queued_views=4, max_batch_views=4)
        full = asyncio.create_task(b.submit("b", 2, 10))
        await wait_until_async(lambda: b.queued_views == 2, what='"b" queued')
        big = asyncio.create_task(b.submit("c", 3, 10))  # 2 + 3 > 4: waits for room
        await asyncio.sleep(0)
        small = asyncio.create_task(b.submit("d", 1, 10))  # would fit beside b: waits behind c
        await asyncio.sleep(0)
        assert b.queued_views == 2  # d did not pass c
        rec.gate.set()
        await asyncio.gather(running, full, big, small)
        await b.stop()
        return [p for batch in rec.batches for p in batch]

    assert asyncio.run(main()) == ["a", "b", "c", "d"]


def test_expired_requests_are_not_computed() -> None:
    async def main() -> tuple[Recorder, list[object]]:
        rec = Recorder()
        b, running = await _computing(rec, "slow")
        out = await _submit_all(b, [("late", 1)], timeout=0.05)  # expires behind "slow"
        rec.gate.set()
        await running
        after = await b.submit("next", 1, 10)
        await b.stop()
        return rec, [*out, after]

    rec, out = asyncio.run(main())
    assert isinstance(out[0], DeadlineExceeded) and not out[0].computed
    assert all("late" not in batch for batch in rec.batches)
    assert out[1][0] == "NEXT"  # type: ignore[index]


def test_a_failing_batch_fails_only_its_requests() -> None:
    async def main() -> list[object]:
        rec = Recorder()
        rec.fail_on = "bad"
        b = _batcher(rec, max_batch_views=2)
        b.start()
        out = await _submit_all(b, [("bad", 1), ("peer", 1), ("ok", 2)])
        again = await b.submit("fine", 1, 10)
        await b.stop()
        assert b.metrics.batch_failures._value.get() == 1
        return [*out, again]

    out = asyncio.run(main())
    assert isinstance(out[0], BatchFailed) and isinstance(out[1], BatchFailed)
    assert out[2][0] == "OK" and out[3][0] == "FINE"  # type: ignore[index]


def test_batching_off_runs_one_request_per_pass() -> None:
    async def main() -> Recorder:
        rec = Recorder()
        b = _batcher(rec, max_batch_views=1)
        b.start()
        await _submit_all(b, [(str(i), 1 + i % 3) for i in range(6)])
        await b.stop()
        return rec

    rec = asyncio.run(main())
    assert all(len(batch) == 1 for batch in rec.batches) and len(rec.batches) == 6


def test_submit_before_start_is_refused() -> None:
    from service.batching import BatcherClosed

    async def main() -> None:
        b = _batcher(Recorder())
        with pytest.raises(BatcherClosed):
            await b.submit("x", 1, 1)

    asyncio.run(main())


def test_waits_for_companions_only_while_requests_are_arriving() -> None:
    async def main() -> Recorder:
        rec = Recorder()
        b = _batcher(rec, max_delay_s=3600.0)  # never the delay: only events release a request
        watch = HoldWatch.install(b)
        b.start()
        # Nobody else on the way: a lone request goes without being held for companions.
        alone = asyncio.create_task(b.submit("alone", 1, 60))
        assert await _first(alone, watch.holding) is alone
        assert (await alone)[0] == "ALONE"
        # Another request being decoded: the queued one is held for it; they share a pass.
        on_its_way, decoded = asyncio.Event(), asyncio.Event()

        async def late() -> tuple[str, object]:
            with b.arriving():  # as the route does: decode, then submit without a pause
                on_its_way.set()
                await decoded.wait()
            return await b.submit("second", 1, 60)

        second = asyncio.create_task(late())
        await on_its_way.wait()
        first = asyncio.create_task(b.submit("first", 1, 60))
        assert await _first(first, watch.holding) is watch.holding  # held, not run alone
        decoded.set()
        await asyncio.wait_for(asyncio.gather(first, second), timeout=60)  # a hang guard
        await b.stop()
        return rec

    rec = asyncio.run(main())
    assert rec.batches == [["alone"], ["first", "second"]]


def test_an_arrival_handed_to_submit_ends_when_the_request_is_queued() -> None:
    async def main() -> Recorder:
        rec = Recorder()
        b = _batcher(rec, max_delay_s=3600.0)
        watch = HoldWatch.install(b)
        b.start()
        # Two requests announced at once (as the middleware does at their first byte): the
        # first queued waits for the second, and neither waits out the delay.
        with b.arriving() as a1, b.arriving() as a2:
            first = asyncio.create_task(b.submit("first", 1, 60, arrival=a1))
            assert await _first(first, watch.holding) is watch.holding  # a2 is on its way
            second = asyncio.create_task(b.submit("second", 1, 60, arrival=a2))
            await asyncio.wait_for(asyncio.gather(first, second), timeout=60)  # a hang guard
            a1.close()  # closing again is harmless
        await b.stop()
        return rec

    assert asyncio.run(main()).batches == [["first", "second"]]
