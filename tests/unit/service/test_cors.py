"""UHMR_CORS_ORIGINS: off by default; listed origins get CORS headers, preflight included."""

import asyncio
from typing import Any

import httpx
import pytest

from service.app import create_app
from service.settings import Settings

ORIGIN = "https://viewer.example.org"
PREFLIGHT = {"Origin": ORIGIN, "Access-Control-Request-Method": "POST",
             "Access-Control-Request-Headers": "authorization"}


class _Client:
    """Requests straight into the ASGI app: the middleware stack runs, the lifespan (model
    loading) does not."""

    def __init__(self, **settings: object) -> None:
        self.app = create_app(Settings(warmup=False, **settings))  # type: ignore[arg-type]

    def request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        async def go() -> httpx.Response:
            transport = httpx.ASGITransport(app=self.app)
            async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
                return await c.request(method, path, **kwargs)

        return asyncio.run(go())

    def get(self, path: str, **kwargs: Any) -> httpx.Response:
        return self.request("GET", path, **kwargs)

    def post(self, path: str, **kwargs: Any) -> httpx.Response:
        return self.request("POST", path, **kwargs)

    def options(self, path: str, **kwargs: Any) -> httpx.Response:
        return self.request("OPTIONS", path, **kwargs)


def _client(**settings: object) -> _Client:
    return _Client(**settings)


def test_the_setting_splits_a_comma_separated_list(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("UHMR_CORS_ORIGINS", f" {ORIGIN}, http://localhost:5173 ,")
    assert Settings().cors_origins == (ORIGIN, "http://localhost:5173")
    monkeypatch.delenv("UHMR_CORS_ORIGINS")
    assert Settings().cors_origins == ()


def test_no_cors_headers_by_default() -> None:
    client = _client()
    r = client.get("/health", headers={"Origin": ORIGIN})
    assert r.status_code == 200 and "access-control-allow-origin" not in r.headers
    r = client.options("/reconstruct", headers=PREFLIGHT)
    assert "access-control-allow-origin" not in r.headers


def test_a_listed_origin_passes_the_preflight_and_reads_the_answer() -> None:
    client = _client(cors_origins=(ORIGIN,), api_keys=("k",))
    r = client.options("/reconstruct", headers=PREFLIGHT)
    assert r.status_code == 200
    assert r.headers["access-control-allow-origin"] == ORIGIN
    assert "POST" in r.headers["access-control-allow-methods"]
    assert "authorization" in r.headers["access-control-allow-headers"].lower()
    # A refusal by the app (no key) still carries the headers, so the page can show it.
    r = client.post("/reconstruct", headers={"Origin": ORIGIN})
    assert r.status_code == 401
    assert r.headers["access-control-allow-origin"] == ORIGIN
    assert "x-request-id" in r.headers["access-control-expose-headers"].lower()


def test_an_unlisted_origin_is_refused() -> None:
    client = _client(cors_origins=(ORIGIN,))
    r = client.options("/reconstruct", headers=PREFLIGHT | {"Origin": "https://evil.example"})
    assert r.status_code == 400 and "access-control-allow-origin" not in r.headers
    r = client.get("/health", headers={"Origin": "https://evil.example"})
    assert "access-control-allow-origin" not in r.headers


def test_a_wildcard_allows_any_origin() -> None:
    r = _client(cors_origins=("*",)).get("/health", headers={"Origin": "https://any.example"})
    assert r.headers["access-control-allow-origin"] == "*"
