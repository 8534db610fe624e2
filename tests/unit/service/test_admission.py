"""Admission's bookkeeping: limits in requests, bytes and views, the forecast, release."""

import asyncio
import time

import pytest

from service.admission import HEADROOM, Admission, Expired
from service.errors import ServiceError
from service.forecast import Forecast, Path
from service.metrics import Metrics
from tests.support.waiting import wait_until_async

BOXES = Path(detection=False, refinement=False, mesh=False)
DEFAULT = Path(detection=True, refinement=True, mesh=False)


def _admission(**kw: float) -> Admission:
    args = {"max_requests": 2, "max_views": 10, "max_bytes": 1000, "timeout_s": 1.0,
            "retry_after_s": 1} | kw
    return Admission(metrics=Metrics(), forecast=Forecast(cores=2, prepare_threads=2),
                     **args)  # type: ignore[arg-type]


def _seed(a: Admission, **per_view: float) -> None:
    """Seed the stages' CPU seconds a view (a request for respond); forward and respond cost
    nothing unless given."""
    for stage, cpu_s in ({"forward": 0.0, "respond": 0.0} | per_view).items():
        a.seed(stage, cpu_s, 1)  # type: ignore[arg-type]  # test keywords name CostStages


def test_limits_and_release() -> None:
    async def main() -> None:
        a = _admission()
        with a.admit(600, time.monotonic()) as t1:
            assert a._full(300) is None
            with a.admit(300, time.monotonic()) as t2:
                assert a._full(10) == "inflight_requests"
                await t1.plan(BOXES, 6)
                with pytest.raises(TimeoutError):  # 6 + 5 > 10 views: t2 waits for room
                    await asyncio.wait_for(t2.plan(BOXES, 5), 0.1)
            assert a._full(500) == "inflight_bytes"  # 600 + 500 bytes > 1000
        assert (a.requests, a.views, a.bytes) == (0, 0, 0)

    asyncio.run(main())


def test_views_wait_for_room_and_go_when_it_frees() -> None:
    async def main() -> None:
        a = _admission(max_views=10)
        first = a.admit(0, time.monotonic())
        t1 = first.__enter__()
        await t1.plan(BOXES, 8)
        with a.admit(0, time.monotonic()) as t2:
            waiting = asyncio.create_task(t2.plan(BOXES, 5))
            await asyncio.sleep(0.05)  # under test: 0.05 s in which the 5 views must not go
            assert not waiting.done()
            first.__exit__(None, None, None)  # the first request answered: 8 views freed
            await asyncio.wait_for(waiting, 1.0)
            assert a.views == 5

    asyncio.run(main())


def test_the_door_queues_in_order_and_refuses_beyond_the_waiting_room() -> None:
    async def main() -> list[str]:
        a = _admission(max_requests=1, max_waiting=2, timeout_s=10.0)
        order: list[str] = []
        at_door: list[str] = []

        async def request(name: str, hold: bool) -> None:
            at_door.append(name)  # and on to wait_for_room in the same step
            try:
                await a.wait_for_room(0, time.monotonic())
            except ServiceError as e:
                order.append(f"{name}:{e.status}")
                return
            with a.admit(0, time.monotonic()):
                order.append(name)
                if hold:  # the one slot, until the other three have come to the door
                    await wait_until_async(lambda: len(at_door) == 4, what="all at the door")

        await asyncio.gather(request("a", True), request("b", False), request("c", False),
                             request("d", False))
        return order

    assert asyncio.run(main()) == ["a", "d:429", "b", "c"]


def test_the_forecast_refuses_what_would_miss_its_deadline() -> None:
    async def main() -> None:
        a = _admission(max_views=100, max_requests=10)
        _seed(a, decoding=0.01, detection=0.09, forward=0.02, refinement=0.04)  # CPU s a view
        # the default path: 0.16 CPU s a view on 2 cores = 0.08 s a view; the boxes path 0.015,
        # and then a request's own chain: 0.16 and 0.03 s a view
        with a.admit(0, time.monotonic()) as t1:
            await t1.plan(DEFAULT, 8)  # its chain, 1.28 s: nothing ahead, admitted
            with a.admit(0, time.monotonic()) as t2:
                with pytest.raises(ServiceError, match="deadline") as refused:
                    await t2.plan(DEFAULT, 2)  # 10 x 0.08 + 2 x 0.16 = 1.12 s > 0.75 x 1 s
                assert refused.value.headers == {"Retry-After": "1"}
                await t2.plan(BOXES, 2)  # 0.64 + 2 x 0.015 + 2 x 0.03 = 0.73 s fits in 0.75 s
                assert t2.left == pytest.approx({"decoding": 0.02, "forward": 0.04,
                                                 "respond": 0.0})
            t1.done("detection", 0.72, 8)  # its detection measured, off the work ahead
            assert "detection" not in (t1.left or {})
            assert a.costs.per_unit["detection"] == pytest.approx(0.8 * 0.09 + 0.2 * 0.09)
        assert a.metrics.admissions.labels(path="detection+refine",
                                           outcome="rejected")._value.get() == 1

    asyncio.run(main())


def test_only_work_with_earlier_deadlines_counts_ahead() -> None:
    async def main() -> None:
        a = _admission(max_views=100, max_requests=10, timeout_s=1.0)
        _seed(a, decoding=0.1)
        now = time.monotonic()
        with a.admit(0, now) as first, a.admit(0, now + 0.5) as later:
            await later.plan(BOXES, 5)  # its chain, 0.5 s: the one ahead has no plan or guess
            await first.plan(BOXES, 5)  # earlier deadline: the later request is not ahead
            assert first.left is not None

    asyncio.run(main())


def test_the_retry_after_is_when_the_work_ahead_has_drained() -> None:
    async def main() -> None:
        a = _admission(max_views=1000, max_requests=10, timeout_s=1.0)
        _seed(a, decoding=0.2)  # 0.1 s a view on 2 cores
        with a.admit(0, time.monotonic()) as t1, a.admit(0, time.monotonic()) as t2:
            await t1.plan(BOXES, 50)  # 5 s of work
            with pytest.raises(ServiceError) as refused:
                await t2.plan(BOXES, 1)  # 5.1 s, then its own 0.2 s: 5.3 s, 0.75 s of it fits
            wait = float(refused.value.headers["Retry-After"])
            assert wait == pytest.approx(5.3 - HEADROOM * 1.0, abs=1.0)  # ceil, and timing

    asyncio.run(main())


def test_the_door_refuses_by_a_typical_plan_before_the_body_is_read() -> None:
    async def main() -> None:
        a = _admission(max_views=1000, max_requests=10, timeout_s=1.0)
        _seed(a, decoding=0.2)
        await a.wait_for_room(0, time.monotonic())  # no plan seen yet: nothing to forecast
        with a.admit(0, time.monotonic()) as t1:
            await t1.plan(BOXES, 5)  # a typical request: 0.5 s
            with pytest.raises(ServiceError, match="deadline"):
                await a.wait_for_room(0, time.monotonic())  # 0.5 + 0.5 s, + 1 s of its own
        assert a.metrics.admissions.labels(path="unread", outcome="rejected")._value.get() == 1

    asyncio.run(main())


def test_an_expired_ticket_stops_the_next_stage() -> None:
    a = _admission(timeout_s=0.0)
    with a.admit(0, time.monotonic()) as t:
        with pytest.raises(Expired) as e:
            t.check("decoding")
        assert e.value.stage == "decoding"
    assert a.metrics.expired.labels(stage="decoding", reason="deadline")._value.get() == 1


def test_the_event_loops_cpu_per_view_planned_is_learned_and_counted_ahead() -> None:
    async def main() -> None:
        a = _admission(max_views=100, max_requests=10, timeout_s=10.0)
        _seed(a, decoding=0.001)
        with a.admit(0, time.monotonic()) as t1:
            await t1.plan(BOXES, 4)  # the loop's clock starts
            start = time.thread_time()
            while time.thread_time() - start < 0.08:  # the loop parses bodies, say
                pass
            with a.admit(0, time.monotonic()) as t2:
                await t2.plan(BOXES, 4)  # 0.08 CPU s over these 4 views
                assert 0.02 <= a.costs.per_unit["receiving"] < 0.04
                assert "receiving" not in (t2.left or {})  # its own body is received
                # the door's guess of a request not yet planned learns it (a moving average)
                assert (a._guess(0, False) or {})["receiving"] > 0

    asyncio.run(main())
