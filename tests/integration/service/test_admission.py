"""Admission and failure paths on their own small servers: 429, 504, 500, 503."""

import asyncio
import threading
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.app import create_app
from tests.support.service import live_server, metric, running_apps, tiny_settings, upload_files
from tests.support.waiting import wait_until, wait_until_async


def test_a_full_queue_holds_decoded_requests_and_the_door_refuses_the_rest(
        tiny_body: Path) -> None:
    settings = tiny_settings(tiny_body, max_queued_views=3, max_batch_views=1,
                             max_batch_delay_ms=0.0, retry_after_s=2, detector="none",
                             max_inflight_requests=12, max_waiting_requests=0)
    with live_server(create_app(settings)) as url:
        async def main() -> list[httpx.Response]:
            async with httpx.AsyncClient(base_url=url, timeout=120,
                                         limits=httpx.Limits(max_connections=64)) as c:
                return await asyncio.gather(*[
                    c.post("/reconstruct", files=upload_files(2), params={"mesh": "none"})
                    for _ in range(24)])

        responses = asyncio.run(main())
        codes = [r.status_code for r in responses]
        assert set(codes) <= {200, 429} and 429 in codes and codes.count(200) >= 12, codes
        refused = next(r for r in responses if r.status_code == 429)
        assert refused.headers["retry-after"] == "2"
        assert refused.json()["error"]["code"] == "too_busy"
        metrics = httpx.get(url + "/metrics").text
        assert metric(metrics, 'uhmr_rejections_total{reason="inflight_requests"}') == (
            codes.count(429))
        assert metric(metrics, 'uhmr_requests_total{status="429"}') == codes.count(429)
        assert httpx.get(url + "/ready").status_code == 200


def test_deadline_in_the_queue_gets_504_and_is_not_computed(
        tiny_body: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    settings = tiny_settings(tiny_body, request_timeout_s=0.6, max_batch_delay_ms=0.0,
                             detector="none")
    with live_server(create_app(settings)) as url:
        predictor = running_apps[url].state.uhmr.predictor
        real_run = predictor.run
        batches: list[int] = []
        release = threading.Event()

        def slow_run(requests: list[object], mark: Any = None) -> object:
            batches.append(len(requests))
            release.wait(10)  # hold the worker past both deadlines: until both have answers
            return real_run(requests, mark)

        monkeypatch.setattr(predictor, "run", slow_run)

        async def main() -> tuple[httpx.Response, httpx.Response]:
            async with httpx.AsyncClient(base_url=url, timeout=30) as c:
                first = asyncio.create_task(c.post("/reconstruct", files=upload_files(1)))
                await wait_until_async(lambda: batches == [1], what="the first one computing")
                second = await c.post("/reconstruct", files=upload_files(1))
                return await first, second

        try:
            first, second = asyncio.run(main())
        finally:
            release.set()
        assert first.status_code == 504 and "during compute" in first.json()["error"]["message"]
        assert second.status_code == 504, second.text
        assert second.json()["error"]["code"] == "deadline_exceeded"
        assert "in the queue" in second.json()["error"]["message"]

        def worker_idle() -> bool:
            """The slow batch is done and no other runs: the worker sets uhmr_running_views
            before it leaves the event loop to a batch, and /metrics answers on that loop."""
            text = httpx.get(url + "/metrics").text
            return (metric(text, "uhmr_compute_seconds_count") >= 1
                    and metric(text, "uhmr_running_views") == 0)

        wait_until(worker_idle, what="the worker done with the slow batch, no other running")
        assert batches == [1]  # the second request never reached a forward pass
        metrics = httpx.get(url + "/metrics").text
        assert metric(metrics, "uhmr_batch_views_count") == 1
        assert metric(metrics, 'uhmr_rejections_total{reason="deadline"}') == 2


def test_a_failing_batch_fails_its_requests_and_the_service_stays_ready(
        tiny_body: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    settings = tiny_settings(tiny_body, detector="none")
    with live_server(create_app(settings)) as url:
        predictor = running_apps[url].state.uhmr.predictor
        real_run = predictor.run
        calls = {"n": 0}

        def flaky_run(requests: object, mark: Any = None) -> object:
            calls["n"] += 1
            if calls["n"] == 1:
                raise RuntimeError("simulated out-of-memory")
            return real_run(requests, mark)

        monkeypatch.setattr(predictor, "run", flaky_run)
        r = httpx.post(url + "/reconstruct", files=upload_files(2), timeout=30)
        assert r.status_code == 500 and r.json()["error"]["code"] == "inference_failed"
        assert "simulated" in r.json()["error"]["message"]
        assert httpx.get(url + "/ready").status_code == 200
        r = httpx.post(url + "/reconstruct", files=upload_files(2), params={"mesh": "none"},
                       timeout=30)
        assert r.status_code == 200, r.text
        assert metric(httpx.get(url + "/metrics").text, "uhmr_batch_failures_total") == 1


def test_not_ready_until_the_model_loads(tiny_body: Path, tmp_path: Path) -> None:
    # A file that exists but does not load (a missing one is refused by the settings already).
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"not a safetensors file")
    settings = tiny_settings(tiny_body, network_config=None, checkpoint=corrupt)
    with live_server(create_app(settings), wait_ready=False) as url:
        wait_until(lambda: "failed" in httpx.get(url + "/ready").json()["detail"],
                   interval_s=0.05, what="/ready reporting the failed load")
        ready = httpx.get(url + "/ready")
        assert ready.status_code == 503 and "corrupt.safetensors" in ready.json()["detail"]
        assert "retry-after" in ready.headers
        assert httpx.get(url + "/health").status_code == 200
        r = httpx.post(url + "/reconstruct", files=upload_files(1))
        assert r.status_code == 503 and r.json()["error"]["code"] == "not_ready"
