"""The viewer at / in a real browser: three views in, the body in 3D with three frusta and the
overlays out, all from the loopback address, with no console errors; refusals are shown."""

import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import pytest
from PIL import Image

from service.app import create_app
from tests.support.browser import VIEWS, PageLog, browser_settings
from tests.support.service import live_server

pytestmark = pytest.mark.browser

API_KEY = "browser-key-1"
CLEAR_RGB = (0x1D, 0x23, 0x30)  # the scene's clear colour (scene.js)


@pytest.fixture(scope="module")
def keyed_server(tiny_body: Path) -> Iterator[str]:
    settings = browser_settings(tiny_body, api_keys=(API_KEY,), max_views=2)
    with live_server(create_app(settings)) as url:
        yield url


def _wait_for(p: Any, status: str, timeout_ms: int = 45_000) -> dict[str, Any]:
    p.wait_for_function(f"window.__uhmrViewer && window.__uhmrViewer.status === '{status}'",
                        timeout=timeout_ms)
    state: dict[str, Any] = p.evaluate("window.__uhmrViewer")
    return state


def _choose(p: Any, files: list[Any]) -> None:
    p.set_input_files("#files", files)
    p.wait_for_function(f"window.__uhmrViewer.views === {len(files)}", timeout=10_000)


def _loopback_only(log: PageLog) -> None:
    hosts = {urlsplit(u).hostname for u in log.requests if not u.startswith(("data:", "blob:"))}
    assert hosts == {"127.0.0.1"}, log.requests


def _draw_box(p: Any, thumb_index: int) -> None:
    """Drag across the middle of a view's thumbnail (the person in the synthetic views)."""
    box = p.locator("canvas.thumb").nth(thumb_index).bounding_box()
    x0, y0 = box["x"] + 0.2 * box["width"], box["y"] + 0.05 * box["height"]
    x1, y1 = box["x"] + 0.8 * box["width"], box["y"] + 0.95 * box["height"]
    p.mouse.move(x0, y0)
    p.mouse.down()
    p.mouse.move((x0 + x1) / 2, (y0 + y1) / 2, steps=3)
    p.mouse.move(x1, y1, steps=3)
    p.mouse.up()


def test_three_views_give_a_body_three_frusta_and_overlays(
        server: str, page: tuple[Any, PageLog]) -> None:
    p, log = page
    p.goto(server + "/")
    assert p.locator("#key-row").is_hidden()  # no keys configured
    _choose(p, [str(v) for v in VIEWS])
    assert p.locator("canvas.thumb").count() == 3
    _draw_box(p, 0)
    assert "box [" in p.locator(".box-text").first.inner_text()
    p.click("#send")
    state = _wait_for(p, "done")

    assert state["frusta"] == 3
    assert state["result"]["views"] == 3 and state["result"]["vertices"] > 0
    assert state["result"]["normals"]  # the GLB carries vertex normals
    boxes = p.evaluate("[...document.querySelectorAll('#overlays figcaption')]"
                       ".map(f => f.textContent)")
    assert boxes[0].startswith("view 0: box given") and len(boxes) == 3
    # Overlays: the body, the box and the 17 joints drawn over every photo.
    for drawn in state["overlays"]:
        assert drawn["faces"] > 0 and drawn["joints"] == 17
    changed = p.evaluate("""() => {
        const thumbs = [...document.querySelectorAll('canvas.thumb')];
        return [...document.querySelectorAll('canvas.overlay')].map((c, i) => {
            const a = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            const b = thumbs[i].getContext('2d').getImageData(0, 0, c.width, c.height).data;
            let n = 0;
            for (let k = 0; k < a.length; k += 4) if (Math.abs(a[k] - b[k]) > 8) n++;
            return n / (a.length / 4);
        });
    }""")
    assert all(0.01 < f < 0.9 for f in changed), changed

    # HOG gives no keypoints; a view that has them gets them drawn (BlazePose's 33, orange).
    keypoints = p.evaluate("""async () => {
        const { drawOverlay } = await import('./static/js/overlay.js');
        const c = document.createElement('canvas');
        const photo = document.createElement('canvas');
        photo.width = photo.height = 100;
        const pts = Array.from({ length: 33 }, (_, i) => [10 + (i % 6) * 15, 5 + i * 2.7]);
        const view = { image_size: [100, 100], box: [5, 5, 95, 95], keypoints_2d: null,
            detected_keypoints: { points: pts, visibility: pts.map(() => 0.9) } };
        const drawn = drawOverlay(c, photo, view, null, { mesh: false, joints: false,
            keypoints: true, css: '#fff' });
        const d = c.getContext('2d').getImageData(0, 0, 100, 100).data;
        let orange = 0;
        for (let k = 0; k < d.length; k += 4) if (d[k] > 200 && d[k + 2] < 80) orange++;
        return { drawn: drawn.keypoints, orange };
    }""")
    assert keypoints["drawn"] == 33 and keypoints["orange"] > 100, keypoints

    # The WebGL canvas is not blank: the body and frusta cover part of it, in several colours.
    shot = np.asarray(Image.open(io.BytesIO(p.locator("#scene").screenshot())).convert("RGB"))
    off_clear = np.abs(shot.astype(int) - np.array(CLEAR_RGB)).sum(axis=2) > 30
    assert 0.01 < off_clear.mean() < 0.95, off_clear.mean()
    assert shot.reshape(-1, 3).std(axis=0).mean() > 5
    assert len(np.unique(shot.reshape(-1, 3)[off_clear.reshape(-1)], axis=0)) > 50

    # The cameras at their estimated distance: the same three frusta, redrawn.
    p.check("#true-distance")
    p.wait_for_function("window.__uhmrViewer.trueDistance === true")
    assert p.evaluate("window.__uhmrViewer.frusta") == 3

    # Timing, batch and the downloads are there (the files: test_viewer_requests.py).
    stats = p.locator("#stats").inner_text()
    assert "inference" in stats and "batch" in stats
    assert p.is_enabled("#dl-glb") and p.is_enabled("#dl-npz")
    assert p.get_attribute("#dl-json", "href").startswith("blob:")
    _loopback_only(log)
    assert log.errors == []


def test_a_refused_request_shows_the_message_and_field(
        server: str, page: tuple[Any, PageLog]) -> None:
    p, log = page
    p.goto(server + "/")
    tiny = io.BytesIO()
    Image.new("RGB", (20, 20), (200, 100, 50)).save(tiny, format="PNG")
    _choose(p, [{"name": "tiny.png", "mimeType": "image/png", "buffer": tiny.getvalue()}])
    p.click("#send")
    state = _wait_for(p, "error")
    assert state["error"]["code"] == "image_too_small" and state["error"]["status"] == 422
    error = p.locator("#error")
    assert error.is_visible()
    assert state["error"]["message"] in error.inner_text()
    assert "field: images[0]" in error.inner_text()
    _loopback_only(log)
    # The one console error is the browser's own note of the 422.
    assert all("422" in e for e in log.errors), log.errors


def test_with_keys_the_page_asks_for_one_and_uses_it(
        keyed_server: str, page: tuple[Any, PageLog]) -> None:
    p, log = page
    p.goto(keyed_server + "/")
    assert p.locator("#key-row").is_visible()
    _choose(p, [str(VIEWS[0])])
    p.click("#send")
    state = _wait_for(p, "error")
    assert state["error"]["status"] == 401
    assert "field: Authorization" in p.locator("#error").inner_text()
    p.fill("#api-key", API_KEY)
    p.click("#send")
    state = _wait_for(p, "done")
    assert state["frusta"] == 1
    _loopback_only(log)
    assert all("401" in e for e in log.errors), log.errors


def test_dropped_files_beyond_max_views_are_left_out_with_a_notice(
        keyed_server: str, page: tuple[Any, PageLog]) -> None:
    p, log = page
    p.goto(keyed_server + "/")  # UHMR_MAX_VIEWS=2 there
    p.evaluate("""async () => {
        const transfer = new DataTransfer();
        for (let i = 0; i < 3; i++) {
            const c = document.createElement('canvas');
            c.width = 80; c.height = 120;
            c.getContext('2d').fillRect(0, 0, 40, 60);
            const blob = await new Promise((ok) => c.toBlob(ok, 'image/png'));
            transfer.items.add(new File([blob], `dropped${i}.png`, { type: 'image/png' }));
        }
        document.getElementById('drop').dispatchEvent(
            new DragEvent('drop', { dataTransfer: transfer, bubbles: true, cancelable: true }));
    }""")
    p.wait_for_function("window.__uhmrViewer.views === 2", timeout=10_000)
    assert "at most 2 views" in p.locator("#notice").inner_text()
    assert p.locator("#count").inner_text() == "2 / 2 views"
    assert log.errors == []


def test_phone_width(server: str, browser: Any) -> None:
    context = browser.new_context(viewport={"width": 390, "height": 844}, is_mobile=True,
                                  has_touch=True, device_scale_factor=2)
    p = context.new_page()
    log = PageLog(p)
    try:
        p.goto(server + "/")
        _choose(p, [str(VIEWS[1])])
        p.click("#send")
        state = _wait_for(p, "done")
        assert state["frusta"] == 1
        width = p.evaluate("document.scrollingElement.scrollWidth")
        assert width <= 390, width  # nothing wider than the phone
        assert p.locator("#scene").bounding_box()["width"] <= 390
        assert log.errors == []
    finally:
        context.close()
