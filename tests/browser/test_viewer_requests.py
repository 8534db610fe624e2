"""The viewer's requests in a real browser: the refine and keypoints toggles as the query the
service takes, a 429 sent again after its Retry-After (a bounded number of times, the wait
shown), and the downloads the service makes on request (the rigged GLB, the SMPL .npz)."""

import io
import json
import struct
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import numpy as np
import pytest

from tests.support.browser import VIEWS, PageLog

pytestmark = pytest.mark.browser

_BUSY = json.dumps({"error": {"code": "too_busy", "message": "the service is at capacity "
                              "(views in flight); retry after 1 s", "field": None}})


def _wait_for(p: Any, status: str, timeout_ms: int = 45_000) -> dict[str, Any]:
    p.wait_for_function(f"window.__uhmrViewer && window.__uhmrViewer.status === '{status}'",
                        timeout=timeout_ms)
    state: dict[str, Any] = p.evaluate("window.__uhmrViewer")
    return state


def _choose(p: Any, files: list[Any]) -> None:
    p.set_input_files("#files", files)
    p.wait_for_function(f"window.__uhmrViewer.views === {len(files)}", timeout=10_000)


def _posts(log_requests: list[Any]) -> list[Any]:
    return [r for r in log_requests if r.method == "POST" and "/reconstruct" in r.url]


def _record(p: Any) -> list[Any]:
    requests: list[Any] = []
    p.on("request", requests.append)
    return requests


def _busy_first(times: int, retry_after: str) -> tuple[Any, list[int]]:
    """A route handler that answers the first `times` POSTs with 429 and lets the rest through."""
    answered = [0]

    def handle(route: Any) -> None:
        if answered[0] < times:
            answered[0] += 1
            route.fulfill(status=429, body=_BUSY, content_type="application/json",
                          headers={"Retry-After": retry_after})
        else:
            route.continue_()
    return handle, answered


def test_the_toggles_are_sent_as_the_query(server: str, page: tuple[Any, PageLog]) -> None:
    p, log = page
    requests = _record(p)
    p.goto(server + "/")
    # The page starts from the service's default (the test server's UHMR_REFINE is none).
    assert p.evaluate("JSON.parse(document.getElementById('uhmr-config').textContent)"
                      ".refine") == "none"
    assert not p.is_checked("#opt-refine") and not p.is_checked("#opt-keypoints")
    _choose(p, [str(VIEWS[0])])
    p.click("#send")
    state = _wait_for(p, "done")
    assert state["result"]["refinement"] is None
    p.check("#opt-refine")
    p.check("#opt-keypoints")
    p.click("#send")
    p.wait_for_function("window.__uhmrViewer.result && window.__uhmrViewer.result.refinement")
    state = _wait_for(p, "done")
    queries = [parse_qs(urlsplit(r.url).query) for r in _posts(requests)]
    assert queries == [{"refine": ["none"]}, {"refine": ["keypoints"], "keypoints": ["true"]}]
    # The service took them: refinement was asked for where no keypoint model runs (HOG).
    assert state["result"]["refinement"]["reason"] == "no_keypoint_model"
    assert "no_keypoint_model" in p.locator("#refinement").inner_text()
    assert log.errors == []


def test_a_429_is_sent_again_after_its_retry_after(server: str,
                                                   page: tuple[Any, PageLog]) -> None:
    p, log = page
    requests = _record(p)
    handle, answered = _busy_first(1, "2")
    p.route("**/reconstruct*", handle)
    p.goto(server + "/")
    _choose(p, [str(VIEWS[0])])
    p.click("#send")
    # The wait is shown while it lasts, then the request goes again and is served.
    p.wait_for_function("document.getElementById('progress-text').textContent"
                        ".includes('busy (429): sending again in')", timeout=10_000)
    text = p.locator("#progress-text").inner_text()
    assert "(attempt 2 of 4)" in text and (" 2 s" in text or " 1 s" in text), text
    state = _wait_for(p, "done")
    assert answered[0] == 1 and len(_posts(requests)) == 2
    assert state["waits"] == [2]
    assert state["frusta"] == 1
    assert all("429" in e for e in log.errors), log.errors  # the browser's note of the 429


def test_a_429_that_lasts_is_given_up_after_four_attempts(
        server: str, page: tuple[Any, PageLog]) -> None:
    p, log = page
    requests = _record(p)
    handle, answered = _busy_first(99, "0")
    p.route("**/reconstruct*", handle)
    p.goto(server + "/")
    _choose(p, [str(VIEWS[0])])
    p.click("#send")
    state = _wait_for(p, "error")
    assert answered[0] == 4 and len(_posts(requests)) == 4
    assert state["waits"] == [0, 0, 0]
    assert state["error"]["code"] == "too_busy" and state["error"]["status"] == 429
    assert "sent 4 times" in p.locator("#error").inner_text()
    assert all("429" in e for e in log.errors), log.errors


def _glb_json(data: bytes) -> dict[str, Any]:
    magic, _, _ = struct.unpack_from("<4sII", data)
    assert magic == b"glTF"
    length, kind = struct.unpack_from("<I4s", data, 12)
    assert kind == b"JSON"
    tree: dict[str, Any] = json.loads(data[20:20 + length])
    return tree


def test_the_downloads_are_the_rigged_glb_and_the_npz(
        server: str, page: tuple[Any, PageLog]) -> None:
    p, log = page
    requests = _record(p)
    p.goto(server + "/")
    _choose(p, [str(v) for v in VIEWS[:2]])
    p.click("#send")
    _wait_for(p, "done")
    # A 429 on the download too is waited out.
    handle, answered = _busy_first(1, "0")
    p.route("**/reconstruct*", handle)
    files = {}
    for kind in ("glb", "npz"):
        with p.expect_download() as info:
            p.click(f"#dl-{kind}")
        files[kind] = info.value
    assert answered[0] == 1
    state = p.evaluate("window.__uhmrViewer")
    assert [(d["kind"], d["status"], d["type"]) for d in state["downloads"]] == [
        ("glb", 200, "model/gltf-binary"), ("npz", 200, "application/x-npz")]
    accepts = [r.headers.get("accept") for r in _posts(requests)]
    assert accepts == ["application/json", "model/gltf-binary", "model/gltf-binary",
                       "application/x-npz"]  # the first rigged GLB ask was answered 429

    assert files["glb"].suggested_filename == "body_rigged.glb"
    tree = _glb_json(Path(files["glb"].path()).read_bytes())
    assert len(tree["skins"][0]["joints"]) == 24  # the rigged file, not the JSON's static GLB
    assert "JOINTS_0" in tree["meshes"][0]["primitives"][0]["attributes"]
    assert sum("camera" in node for node in tree["nodes"]) == 2
    assert files["npz"].suggested_filename == "smpl.npz"
    npz = np.load(io.BytesIO(Path(files["npz"].path()).read_bytes()))
    assert npz["betas"].shape == (10,) and npz["global_orient"].shape == (2, 3)
    assert "npz" in p.locator("#dl-status").inner_text()
    assert all("429" in e for e in log.errors), log.errors
