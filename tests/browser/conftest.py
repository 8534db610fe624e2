"""Real-browser tests: Debian's chromium driven by Playwright, against a live uvicorn.

Playwright's own browser download cannot work offline, so the tests drive the system's
chromium through ``executable_path`` (``UHMR_CHROMIUM`` overrides where it is). WebGL runs on
SwiftShader (software), so no GPU is needed. When chromium or the ``playwright`` package is
missing, every test here is skipped with a loud reason (``make test`` installs both where it can).
"""

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from service.app import create_app
from service.settings import Settings
from tests.integration.service.support import TINY_NETWORK, live_server, write_tiny_body

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "service"
VIEWS = [FIXTURES / f"synthetic_view{i}.jpg" for i in range(3)]
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--no-first-run",
]
SKIP_BANNER = "!!! BROWSER TESTS SKIPPED !!! "


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "browser: drives a real chromium (skipped without one)")


def find_chromium() -> str | None:
    """The system chromium (Debian's package), or ``UHMR_CHROMIUM``."""
    override = os.environ.get("UHMR_CHROMIUM")
    if override:
        return override if Path(override).is_file() else None
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.fixture(scope="package")
def browser() -> Iterator[Any]:
    """A headless chromium with software WebGL; skips loudly when it cannot start.

    Package scope: Playwright's sync API runs an event loop in this thread while it is open,
    and the tests after this package call `asyncio.run`, which refuses to start inside one.
    """
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip(SKIP_BANNER + "the playwright package is not installed: "
                    "`.venv/bin/pip install -e '.[dev]'`")
    chromium = find_chromium()
    if chromium is None:
        pytest.skip(SKIP_BANNER + "no chromium found: `apt-get install -y chromium` "
                    "(as root; `make test` does it) or set UHMR_CHROMIUM")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


def tiny_settings(tiny_body: Path, **overrides: object) -> Settings:
    """The integration tests' tiny random network and tiny body, HOG for missing boxes."""
    base: dict[str, object] = {"smpl_file": tiny_body, "network_config": TINY_NETWORK,
                               "torch_threads": 1, "detector": "hog", "refine": "none"}
    return Settings(**(base | overrides))  # type: ignore[arg-type]


@pytest.fixture(scope="package")
def tiny_body(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_body(tmp_path_factory.mktemp("body") / "tiny_body.npz")


@pytest.fixture(scope="package")
def server(tiny_body: Path) -> Iterator[str]:
    """A live server on 127.0.0.1 with no API keys."""
    with live_server(create_app(tiny_settings(tiny_body))) as url:
        yield url


class PageLog:
    """What a page did: console errors, uncaught exceptions, every request URL."""

    def __init__(self, page: Any) -> None:
        self.errors: list[str] = []
        self.requests: list[str] = []
        page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: self.errors.append(f"uncaught: {e}"))
        page.on("request", lambda r: self.requests.append(r.url))


@pytest.fixture
def page(browser: Any) -> Iterator[tuple[Any, PageLog]]:
    """A fresh desktop-sized page and its log."""
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    p = context.new_page()
    log = PageLog(p)
    yield p, log
    context.close()
