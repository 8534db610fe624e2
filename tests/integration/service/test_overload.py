"""Admission from the first byte, deadlines at every stage, disconnects, and a burst, each on
a live uvicorn of its own (instrumented: decode and compute calls are counted)."""

import asyncio
import hashlib
import socket
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.admission import DEADLINE_MARGIN_S, HEADROOM
from service.app import create_app
from tests.support.images import person_image
from tests.support.service import live_server, metric, running_apps, tiny_settings, upload_files
from tests.support.waiting import wait_until


def _counting(monkeypatch: pytest.MonkeyPatch, predictor: Any) -> dict[str, int]:
    """Count decoded views and computed views of a running app's predictor."""
    import model.inference.predictor as module

    counts = {"decoded": 0, "computed": 0}
    real_decode, real_run = module.decode_image, predictor.run

    def decode(*args: Any, **kwargs: Any) -> Any:
        counts["decoded"] += 1
        return real_decode(*args, **kwargs)

    def run(requests: Any, mark: Any = None) -> Any:
        counts["computed"] += sum(r.num_views for r in requests)
        return real_run(requests, mark)

    monkeypatch.setattr(module, "decode_image", decode)
    monkeypatch.setattr(predictor, "run", run)
    return counts


def _hold_preparation(monkeypatch: pytest.MonkeyPatch, predictor: Any
                      ) -> tuple[threading.Event, threading.Event]:
    """Hold every `prepare_files` call until the returned gate is set (at most 10 s).

    Returns (gate, held): `held` is set once a call is being held.
    """
    gate, held = threading.Event(), threading.Event()
    real_prepare = predictor.prepare_files

    def held_prepare(*args: Any, **kwargs: Any) -> Any:
        held.set()
        gate.wait(10)
        return real_prepare(*args, **kwargs)

    monkeypatch.setattr(predictor, "prepare_files", held_prepare)
    return gate, held


def _drain(pool: ThreadPoolExecutor) -> None:
    """Return once a one-thread pool has run (or dropped) everything queued on it before."""
    pool.submit(lambda: None).result(timeout=10)


def _sample(url: str, line: str = "uhmr_inflight_requests") -> float:
    """One sample of the server's /metrics now."""
    return metric(httpx.get(url + "/metrics").text, line)


def _open_slow_request(url: str, body_len: int = 10_000) -> socket.socket:
    """A POST whose headers are sent and whose body never comes: in flight, receiving."""
    host, port = url.removeprefix("http://").split(":")
    s = socket.create_connection((host, int(port)), timeout=30)
    s.sendall((f"POST /reconstruct HTTP/1.1\r\nHost: x\r\nContent-Length: {body_len}\r\n"
               "Content-Type: multipart/form-data; boundary=B\r\n\r\n--B\r\n").encode())
    return s


def test_admission_counts_a_request_from_its_first_byte(tiny_body: Path) -> None:
    settings = tiny_settings(tiny_body, max_inflight_requests=1, max_waiting_requests=0,
                             retry_after_s=3)
    with live_server(create_app(settings)) as url:
        slow = _open_slow_request(url)
        wait_until(lambda: _sample(url) == 1, what="the slow request in flight")
        metrics = httpx.get(url + "/metrics").text
        assert metric(metrics, 'uhmr_inflight_requests_by_stage{stage="receiving"}') == 1
        # a second request is refused at once, before its body is read
        start = time.monotonic()
        r = httpx.post(url + "/reconstruct", files=upload_files(1), timeout=10)
        assert r.status_code == 429 and r.json()["error"]["code"] == "too_busy"
        assert r.headers["retry-after"] == "3" and time.monotonic() - start < 2
        slow.close()  # the client leaves: its slot is freed
        wait_until(lambda: _sample(url) == 0, what="the slow request's slot freed")
        ok = httpx.post(url + "/reconstruct", files=upload_files(1), params={"mesh": "none"},
                        timeout=30)
        assert ok.status_code == 200, ok.text
        metrics = httpx.get(url + "/metrics").text
        assert metric(metrics, 'uhmr_rejections_total{reason="inflight_requests"}') == 1
        assert metric(metrics, "uhmr_inflight_requests") == 0


def test_a_request_waits_at_the_door_until_a_slot_frees(tiny_body: Path) -> None:
    settings = tiny_settings(tiny_body, max_inflight_requests=1, max_waiting_requests=4)
    with live_server(create_app(settings)) as url:
        slow = _open_slow_request(url)
        result: dict[str, Any] = {}

        def post() -> None:
            result["r"] = httpx.post(url + "/reconstruct", files=upload_files(1),
                                     params={"mesh": "none"}, timeout=30)

        waiting = threading.Thread(target=post)
        waiting.start()
        wait_until(lambda: _sample(url, "uhmr_waiting_requests") == 1,
                   what="a request waiting at the door")
        assert "r" not in result  # held at the door, its body unread
        slow.close()
        waiting.join(30)
        assert result["r"].status_code == 200, result["r"].text
        assert metric(httpx.get(url + "/metrics").text, "uhmr_waiting_requests") == 0


def test_views_in_flight_are_bounded(tiny_body: Path) -> None:
    settings = tiny_settings(tiny_body, max_inflight_views=3)
    with live_server(create_app(settings)) as url:
        slow = _open_slow_request(url)  # holds no views: they are counted once parsed
        r = httpx.post(url + "/reconstruct", files=upload_files(3), params={"mesh": "none"},
                       timeout=30)
        assert r.status_code == 200, r.text
        slow.close()


def test_an_expired_request_is_never_decoded_or_computed(
        tiny_body: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    timeout = 1.0
    settings = tiny_settings(tiny_body, request_timeout_s=timeout, prepare_threads=1,
                             detector="none")
    with live_server(create_app(settings)) as url:
        state = running_apps[url].state.uhmr
        counts = _counting(monkeypatch, state.predictor)
        gate, _ = _hold_preparation(monkeypatch, state.predictor)  # busy past both deadlines

        async def burst() -> list[tuple[httpx.Response, float]]:
            async with httpx.AsyncClient(base_url=url, timeout=30) as c:
                async def one(seed: int) -> tuple[httpx.Response, float]:
                    start = time.monotonic()
                    r = await c.post("/reconstruct", files=upload_files(2), params={"mesh": "none"})
                    return r, time.monotonic() - start
                return await asyncio.gather(one(0), one(1))

        results = asyncio.run(burst())
        gate.set()
        for r, seconds in results:
            assert r.status_code == 504 and r.json()["error"]["code"] == "deadline_exceeded"
            assert timeout <= seconds < timeout + DEADLINE_MARGIN_S + 0.5, seconds
        _drain(state.prepare_pool)  # the held thread woke: it must have found both expired
        assert counts == {"decoded": 0, "computed": 0}
        metrics = httpx.get(url + "/metrics").text
        expired = sum(metric(metrics, f'uhmr_expired_total{{reason="deadline",stage="{s}"}}')
                      for s in ("decoding", "queue", "compute"))
        assert expired >= 2  # the door's 504s, and the held thread's checks
        assert metric(metrics, "uhmr_inflight_requests") == 0
        assert metric(metrics, "uhmr_late_results_total") == 0
        monkeypatch.undo()


def test_a_disconnected_clients_request_is_cancelled(
        tiny_body: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    settings = tiny_settings(tiny_body, prepare_threads=1, detector="none")
    with live_server(create_app(settings)) as url:
        state = running_apps[url].state.uhmr
        counts = _counting(monkeypatch, state.predictor)
        gate, held = _hold_preparation(monkeypatch, state.predictor)
        first = threading.Thread(target=lambda: httpx.post(
            url + "/reconstruct", files=upload_files(1), params={"mesh": "none"}, timeout=30))
        first.start()  # holds the preparing thread
        assert held.wait(10), "the first request never reached its preparation"
        with pytest.raises(httpx.ReadTimeout):  # the second client gives up and hangs up
            httpx.post(url + "/reconstruct", files=upload_files(3), timeout=0.5)
        wait_until(lambda: _sample(
            url, 'uhmr_expired_total{reason="disconnected",stage="decoding"}') >= 1,
            what="the disconnect noticed")
        gate.set()
        first.join(30)
        _drain(state.prepare_pool)  # the second request's preparation: dropped or refused
        assert counts == {"decoded": 1, "computed": 1}  # the first request only
        assert metric(httpx.get(url + "/metrics").text, "uhmr_inflight_requests") == 0
        monkeypatch.undo()


def test_a_burst_is_answered_within_the_limits(tiny_body: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    settings = tiny_settings(tiny_body, max_inflight_requests=4, max_waiting_requests=6,
                             detector="none", max_batch_delay_ms=5.0)
    with live_server(create_app(settings)) as url:
        admission_peak = {"n": 0}
        app_state = running_apps[url].state.uhmr
        real_run = app_state.predictor.run
        batch_views: list[int] = []

        def run(requests: Any, mark: Any = None) -> Any:
            batch_views.append(sum(r.num_views for r in requests))
            return real_run(requests, mark)

        monkeypatch.setattr(app_state.predictor, "run", run)

        async def watch(stop: asyncio.Event) -> None:
            async with httpx.AsyncClient(base_url=url) as c:
                while not stop.is_set():
                    text = (await c.get("/metrics")).text
                    n = metric(text, "uhmr_inflight_requests")
                    admission_peak["n"] = max(admission_peak["n"], int(n))
                    await asyncio.sleep(0.01)  # the watcher's sampling period; orders nothing

        async def burst() -> list[httpx.Response]:
            stop = asyncio.Event()
            watcher = asyncio.create_task(watch(stop))
            async with httpx.AsyncClient(base_url=url, timeout=60,
                                         limits=httpx.Limits(max_connections=64)) as c:
                files = [("images", (f"{i}.jpg", person_image(seed=i), "image/jpeg"))
                         for i in range(2)]
                responses = await asyncio.gather(*[
                    c.post("/reconstruct", files=files, params={"mesh": "none"})
                    for _ in range(30)])
            stop.set()
            await watcher
            return responses

        codes = [r.status_code for r in asyncio.run(burst())]
        assert set(codes) <= {200, 429} and codes.count(200) >= 4 + 6, codes
        assert 429 in codes and admission_peak["n"] <= 4
        assert all(v <= 4 * 2 for v in batch_views)  # never more than the admitted views
        metrics = httpx.get(url + "/metrics").text
        refused = sum(metric(metrics, f'uhmr_rejections_total{{reason="{r}"}}')
                      for r in ("waiting_requests", "deadline_forecast"))
        assert refused == codes.count(429)
        assert metric(metrics, "uhmr_inflight_requests") == 0
        monkeypatch.undo()


def test_a_burst_gets_what_the_forecast_admits_served_in_order_and_the_rest_refused_undecoded(
        tiny_body: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Detection made slow (200 ms of CPU a view): after the forecast has learned it, a burst of
    twice what the deadline allows is served up to the forecast, first come first served,
    nothing admitted misses its deadline, and the refused requests are never decoded."""
    import model.inference.predictor as module

    timeout, burn_s, views, size = 2.5, 0.2, 1, 24
    # one prepare thread: the forecast's bound is then that thread's, which a loaded machine
    # (this process also runs the client) still gives a core
    settings = tiny_settings(tiny_body, request_timeout_s=timeout, max_inflight_requests=256,
                             max_inflight_views=512, max_queued_views=512, prepare_threads=1)
    with live_server(create_app(settings)) as url:
        state = running_apps[url].state.uhmr
        counts = _counting(monkeypatch, state.predictor)
        real_locate = module.locate_person

        # about 30 ms of hashing a call, the GIL let go throughout (as LiteRT's invoke does):
        # few hand-overs, so the in-process client's Python does not slow the stage's thread
        block = bytes(16 << 20)

        def slow_locate(*args: Any, **kwargs: Any) -> Any:
            """CPU as a detector spends it, outside the GIL (hashlib lets it go)."""
            start = time.thread_time()
            while time.thread_time() - start < burn_s:
                hashlib.sha256(block).digest()
            return real_locate(*args, **kwargs)

        monkeypatch.setattr(module, "locate_person", slow_locate)
        files = upload_files(views)
        for _ in range(15):  # the forecast learns the slow detection from served requests
            r = httpx.post(url + "/reconstruct", files=files, params={"mesh": "none"},
                           timeout=30)
            assert r.status_code == 200, r.text
        learned = state.admission.costs.per_unit["detection"]
        # the wall seconds a request took per ideal second (and its fixed delay), served one at
        # a time: on a shared machine its thread gets less than a core, which it has learned
        calibration = state.admission.forecast.calibration
        assert learned > 0.8 * burn_s
        decoded_before = counts["decoded"]

        async def fire() -> list[httpx.Response]:
            limits = httpx.Limits(max_connections=size)
            async with httpx.AsyncClient(base_url=url, timeout=60, limits=limits) as c:
                tasks = []
                for _ in range(size):  # in a known order: each sent after the last started
                    tasks.append(asyncio.create_task(
                        c.post("/reconstruct", files=files, params={"mesh": "none"})))
                    await asyncio.sleep(0.002)  # orders the arrivals; not a timing claim
                return await asyncio.gather(*tasks)

        codes = [r.status_code for r in asyncio.run(fire())]
        admitted = [i for i, c in enumerate(codes) if c != 429]
        first = next(i for i, c in enumerate(codes) if c == 429)  # the admitted first comers
        # what the forecast can admit: the deadline's share of the one thread at the cost, less
        # the last one's own chain (`Forecast.until`: the work ahead and its own, then its own)
        per_request = views * learned * calibration.slope
        forecast = int((HEADROOM * timeout - calibration.delay_s) / per_request) - 1
        assert set(codes) <= {200, 429, 504}, codes
        # the client shares this process's GIL with the server, which the calibration and the
        # headroom cover but for the last admitted request at most; more 504s: it erred
        assert codes.count(504) <= 1 and codes[:first].count(504) == codes.count(504), codes
        # one fewer: the deadline runs from each arrival, and the door's clock from its own read
        assert first >= forecast - 1 >= 1, (codes, per_request, forecast)
        # in arrival order: the first comers, and at most a few later ones that fit in room
        # the forecast found once the early requests were planned
        assert len(admitted) - first <= 2, codes
        assert counts["decoded"] - decoded_before == views * len(admitted)  # refused: undecoded
        assert metric(httpx.get(url + "/metrics").text, "uhmr_inflight_requests") == 0
        monkeypatch.undo()
