"""POST /reconstruct against a real uvicorn: view counts, boxes, GLB, concurrency, docs."""

import asyncio
import base64
import json
import re
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from model.export.glb import read_glb
from service.app import create_app
from service.schemas import ReconstructResponse
from tests.support.glb import validate_glb
from tests.support.images import person_image
from tests.support.paths import FIXTURES
from tests.support.service import API_KEY, assert_validated_layout, live_server, tiny_settings

W, H = 160, 200
RENDERS = FIXTURES / "service"  # views rendered by the project's synthetic renderer


def _files(n: int, seed: int = 0) -> list[tuple[str, tuple[str, bytes, str]]]:
    fmts = ["JPEG", "PNG", "WEBP"]
    # Names and content types lie on purpose: the service sniffs the bytes.
    return [("images", (f"view{i}.bin", person_image(W, H, seed + i, fmts[i % 3]),
                        "application/octet-stream")) for i in range(n)]


@pytest.mark.parametrize("views", [1, 3, 8, 16])
def test_views_with_and_without_boxes(client: httpx.Client, views: int) -> None:
    boxes = [[10 + i, 12, 150, 190] if i % 2 == 0 else None for i in range(views)]
    r = client.post("/reconstruct", files=_files(views), data={"boxes": json.dumps(boxes)})
    assert r.status_code == 200, r.text
    assert_validated_layout(r)
    body = ReconstructResponse.model_validate(r.json())
    assert len(body.views) == views and len(body.betas) == 10
    assert len(body.body_pose_aa) == 23 and len(body.body_pose_rotmat) == 23
    for i, view in enumerate(body.views):
        assert view.image_size == [W, H]
        if boxes[i] is not None:
            assert view.box_source == "given" and view.box == boxes[i]
        else:
            assert view.box_source in ("detected", "full_image")
        assert np.asarray(view.keypoints_2d).shape == (17, 2)
        assert np.asarray(view.joints_3d).shape == (17, 3)
        k = np.asarray(view.full_image_camera.intrinsics)
        assert k[0, 2] == pytest.approx(W / 2) and k[1, 2] == pytest.approx(H / 2)
    assert body.batch.views >= views and body.batch.requests >= 1
    assert body.timing.total_ms >= body.timing.inference_ms > 0
    assert body.model["random_weights"] is True and body.model["trained_on"] == "nothing"
    glb = read_glb(base64.b64decode(body.mesh_glb_base64 or ""))
    assert len(glb.cameras) == views
    assert glb.extras["betas"] == pytest.approx(body.betas)


def test_without_boxes_the_detector_finds_the_rendered_person(client: httpx.Client) -> None:
    views = json.loads((RENDERS / "synthetic_views.json").read_text())["views"]
    files = [("images", (v["file"], (RENDERS / v["file"]).read_bytes(), "image/jpeg"))
             for v in views]
    r = client.post("/reconstruct", files=files, params={"mesh": "none"})
    assert r.status_code == 200, r.text
    data = r.json()
    assert "mesh_glb_base64" not in data  # mesh=none omits it
    for got, truth in zip(data["views"], views, strict=True):
        assert got["box_source"] == "detected" and got["image_size"] == [640, 480]
        x1, y1, x2, y2 = got["box"]
        cx, cy = (truth["person_box"][0] + truth["person_box"][2]) / 2, (
            truth["person_box"][1] + truth["person_box"][3]) / 2
        assert x1 < cx < x2 and y1 < cy < y2


def test_accept_glb_returns_the_file_itself(client: httpx.Client, tiny_body: object) -> None:
    r = client.post("/reconstruct", files=_files(3),
                    headers={"Accept": "model/gltf-binary"})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "model/gltf-binary"
    assert int(r.headers["x-uhmr-batch-views"]) >= 3
    glb = read_glb(r.content)
    body = np.load(str(tiny_body))
    assert glb.vertices.shape == body["v_template"].shape  # the body mesh, all vertices
    np.testing.assert_array_equal(glb.faces, body["f"])
    assert len(glb.cameras) == 3
    (report,) = validate_glb([r.content])
    assert report["numErrors"] == 0, report["messages"]


def _histogram_count_above_one(metrics: str, name: str) -> float:
    """Observations of histogram `name` greater than 1 (count minus the le="1.0" bucket)."""
    count = float(re.search(rf"^{name}_count (\S+)$", metrics, re.M).group(1))  # type: ignore[union-attr]
    le1 = float(re.search(rf'^{name}_bucket{{le="1.0"}} (\S+)$', metrics, re.M).group(1))  # type: ignore[union-attr]
    return count - le1


def test_concurrent_mixed_requests_all_succeed_and_share_batches(
        server: str, app_state: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(0)
    counts = [int(v) for v in rng.integers(1, 9, size=32)]
    payloads = [_files(v, seed=i) for i, v in enumerate(counts)]
    # The first batch waits until every other request is queued behind it, so the requests
    # are concurrent by construction, not by how fast a loaded machine sends and decodes them
    # (154 views: within the server's admission and queue limits).
    batcher, real_run = app_state.batcher, app_state.predictor.run
    gate = {"first": True, "all_queued": False}

    def run(requests: Any, mark: Any = None) -> Any:
        if gate.pop("first", False):
            own = sum(r.num_views for r in requests)
            guard = time.monotonic() + 60.0  # a hang guard, not an ordering
            while batcher.queued_views + own < sum(counts) and time.monotonic() < guard:
                time.sleep(0.01)
            gate["all_queued"] = batcher.queued_views + own == sum(counts)
        return real_run(requests, mark)

    monkeypatch.setattr(app_state.predictor, "run", run)

    async def main() -> list[httpx.Response]:
        headers = {"Authorization": f"Bearer {API_KEY}"}
        limits = httpx.Limits(max_connections=64)
        async with httpx.AsyncClient(base_url=server, headers=headers, timeout=120,
                                     limits=limits) as c:
            return await asyncio.gather(*[
                c.post("/reconstruct", files=p, params={"mesh": "none"}) for p in payloads
            ])

    before = httpx.get(server + "/metrics").text
    responses = asyncio.run(main())
    monkeypatch.undo()
    assert gate["all_queued"], "the other requests never all reached the queue"
    assert [r.status_code for r in responses] == [200] * 32, [r.text for r in responses][:3]
    for r, v in zip(responses, counts, strict=True):
        assert len(r.json()["views"]) == v
    assert max(r.json()["batch"]["requests"] for r in responses) > 1
    # The same request gives the same result whether it ran alone or shared a batch.
    shared = next(i for i, r in enumerate(responses) if r.json()["batch"]["requests"] > 1)
    batched = responses[shared].json()
    alone = httpx.post(server + "/reconstruct", files=payloads[shared], params={"mesh": "none"},
                       headers={"Authorization": f"Bearer {API_KEY}"}, timeout=60).json()
    assert alone["batch"]["requests"] == 1
    np.testing.assert_allclose(batched["betas"], alone["betas"], atol=1e-5)
    np.testing.assert_allclose(batched["body_pose_aa"], alone["body_pose_aa"], atol=1e-4)
    for a, b in zip(alone["views"], batched["views"], strict=True):
        np.testing.assert_allclose(b["weak_cam"], a["weak_cam"], atol=1e-5)
        np.testing.assert_allclose(b["keypoints_2d"], a["keypoints_2d"], atol=2e-3)
    after = httpx.get(server + "/metrics").text
    grew = (_histogram_count_above_one(after, "uhmr_batch_requests")
            - _histogram_count_above_one(before, "uhmr_batch_requests"))
    assert grew >= 1  # /metrics saw batches of more than one request
    assert 'uhmr_requests_total{status="200"}' in after


def test_health_ready_info_docs(server: str, client: httpx.Client) -> None:
    assert httpx.get(server + "/health").json() == {"status": "ok"}  # open, no key
    assert httpx.get(server + "/ready").status_code == 200
    assert httpx.get(server + "/metrics").status_code == 200
    info = client.get("/info").json()
    assert info["model"]["random_weights"] is True and "RANDOM WEIGHTS" in info["warning"]
    assert info["model"]["trained_on"] == "nothing"
    assert info["limits"]["max_views"] == 16
    assert info["model"]["body_model"]["file"].endswith(".npz")
    assert info["batching"]["device"] == "cpu" and info["batching"]["precision"] == "float32"
    docs = httpx.get(server + "/docs")
    assert docs.status_code == 200 and "swagger" in docs.text.lower()
    spec = httpx.get(server + "/openapi.json").json()
    post = spec["paths"]["/reconstruct"]["post"]
    assert "multipart/form-data" in post["requestBody"]["content"]
    assert "model/gltf-binary" in post["responses"]["200"]["content"]
    example = spec["components"]["schemas"]["ReconstructResponse"]["example"]
    ReconstructResponse.model_validate(example)


def test_the_app_serves_under_a_route_prefix(tiny_body: Path) -> None:
    """Mounted at a prefix (Ray Serve's route_prefix, a proxy's path), scope["path"] carries it
    and root_path names it: the door guarding /reconstruct must still see the request."""
    app = create_app(tiny_settings(tiny_body))

    async def mounted(scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            scope = dict(scope, root_path="/uhmr", path="/uhmr" + scope["path"])
        await app(scope, receive, send)

    with live_server(mounted) as url:
        r = httpx.post(url + "/reconstruct", files=_files(2), params={"mesh": "none"},
                       timeout=60)
        assert r.status_code == 200, r.text
        assert "X-Request-ID" in r.headers
        metrics = httpx.get(url + "/metrics", timeout=10).text
    assert 'uhmr_requests_total{status="200"} 1.0' in metrics  # counted at the door
