"""The Predictor off the CPU: the network and the body on the device, the refinement's round
trip through the CPU, batching, and no tensor left behind on the wrong device.

Without a GPU (CPU tests): `simulated_device` stands in for ``cuda:0``. Tensors "on" it are
CPU tensors in a wrapper that says ``cuda:0`` and refuses what a GPU refuses: an operation
that meets a CPU tensor of one or more dimensions (CPU scalars and index tensors pass, as on
CUDA) and ``.numpy()`` without ``.cpu()``. Factory calls that name the device
(``torch.eye(3, device=x.device)``) and ``.to(device)`` give wrapped tensors, ``.cpu()`` a
plain one; the numbers are computed by the CPU kernels, so the results must equal the CPU
predictor's. A ``torch.tensor(...)`` without ``device=`` that then meets the network's
outputs, a buffer left on the CPU, or a ``.numpy()`` on a device tensor fails these tests
the way it would fail on a GPU.

With CUDA (tests marked ``gpu``, skipped without it): the same run on ``cuda:0`` in float32
against the CPU, and float16 / bfloat16 against float32 on the GPU, for `Predictor.run` with
refinement and for concurrent requests batched by the app (httpx's ASGI transport).
"""

from __future__ import annotations

import asyncio
import copy
import dataclasses
import io
import json
import unittest.mock
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import httpx
import numpy as np
import pytest
import torch
from PIL import Image
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_map

from model.inference import Predictor, PreparedRequest, Reconstruction
from tests.support.keypoints import fake_keypoints
from tests.support.precision import (
    REFINED_TOLERANCES,
    TOLERANCES,
    VIEW_SETS,
    differences,
    synthetic_boxes,
    synthetic_images,
)
from tests.support.waiting import wait_until_async

SIMULATED = torch.device("cuda", 0)
_ATEN = torch.ops.aten
# indexing a device tensor with CPU indices is allowed on CUDA (the indices are copied over)
_INDEX_OPS = {_ATEN.index.Tensor, _ATEN.index_put_.default, _ATEN.index_put.default,
              _ATEN._index_put_impl_.default}


class DeviceMixError(RuntimeError):
    """An operation met tensors of the simulated device and CPU tensors, as a GPU refuses."""


class OnDevice(torch.Tensor):
    """A CPU tensor (`payload`) that says it lives on `SIMULATED`."""

    payload: torch.Tensor

    @staticmethod
    def __new__(cls, payload: torch.Tensor) -> OnDevice:
        t = torch.Tensor._make_wrapper_subclass(
            cls, payload.shape, strides=payload.stride(), storage_offset=payload.storage_offset(),
            dtype=payload.dtype, device="cpu", requires_grad=False)
        t.payload = payload
        return t

    @property  # type: ignore[override]
    def device(self) -> torch.device:
        return SIMULATED

    def cpu(self, memory_format: torch.memory_format = torch.preserve_format) -> torch.Tensor:
        return self.payload.clone(memory_format=memory_format)

    def to(self, *args: Any, **kwargs: Any) -> torch.Tensor:  # type: ignore[override]
        if args and isinstance(args[0], torch.Tensor):  # .to(other)
            args = (args[0].device, args[0].dtype, *args[1:])
        device, dtype, _, memory_format = torch._C._nn._parse_to(*args, **kwargs)
        if device is not None and device.type == "cpu":
            return self.payload.to(dtype=dtype, memory_format=memory_format
                                   or torch.preserve_format)
        return super().to(*args, **kwargs)

    def tolist(self) -> Any:  # allowed on a GPU (it synchronises)
        return self.payload.tolist()

    def numpy(self, *, force: bool = False) -> Any:
        raise TypeError(f"can't convert {SIMULATED} device type tensor to numpy. Use "
                        "Tensor.cpu() to copy the tensor to host memory first.")

    def __repr__(self, *, tensor_contents: Any = None) -> str:
        return f"OnDevice({self.payload!r})"

    @classmethod
    def __torch_dispatch__(cls, func: Any, types: Any, args: Any = (),
                           kwargs: Any = None) -> Any:
        return _dispatch(func, args, kwargs or {})


def _dispatch(func: Any, args: Any, kwargs: dict[str, Any]) -> Any:
    tensors: list[torch.Tensor] = []
    devices: list[torch.device] = []

    def collect(x: Any) -> None:
        if isinstance(x, torch.Tensor):
            tensors.append(x)
        elif isinstance(x, torch.device):
            devices.append(x)

    tree_map(collect, (args, kwargs))
    wrapped = [t for t in tensors if isinstance(t, OnDevice)]
    to_device = any(d.type == SIMULATED.type for d in devices)
    if wrapped and devices and not to_device and func.overloadpacket in (_ATEN._to_copy,
                                                                            _ATEN.to):
        return func(args[0].payload, *args[1:], **kwargs)  # leaving the device
    if func is _ATEN.copy_.default:  # copies cross devices
        dst, src = args[0], args[1]
        target = dst.payload if isinstance(dst, OnDevice) else dst
        target.copy_(src.payload if isinstance(src, OnDevice) else src, *args[2:], **kwargs)
        return dst
    if not wrapped and not to_device:
        return func(*args, **kwargs)
    if wrapped and func in _INDEX_OPS:
        if not isinstance(args[0], OnDevice):
            raise DeviceMixError(f"{func}: a CPU tensor indexed with a tensor on {SIMULATED}")
    elif wrapped:
        for t in tensors:
            if not isinstance(t, OnDevice) and t.dim() > 0:
                raise DeviceMixError(f"{func}: a CPU tensor {tuple(t.shape)} {t.dtype} meets "
                                     f"a tensor on {SIMULATED}")
    payload = {id(t): t.payload for t in wrapped}
    wrapper = {id(t.payload): t for t in wrapped}

    def unwrap(x: Any) -> Any:
        if isinstance(x, torch.device):
            return torch.device("cpu")
        return payload[id(x)] if isinstance(x, OnDevice) else x

    def wrap(x: Any) -> Any:
        if not isinstance(x, torch.Tensor):
            return x
        same = wrapper.get(id(x))  # in-place operations return their input
        return OnDevice(x) if same is None else same

    return tree_map(wrap, func(*tree_map(unwrap, args), **tree_map(unwrap, kwargs)))


class _SimulatedDevice(TorchDispatchMode):
    def __torch_dispatch__(self, func: Any, types: Any, args: Any = (),
                           kwargs: Any = None) -> Any:
        return _dispatch(func, args, kwargs or {})


@contextmanager
def simulated_device() -> Iterator[torch.device]:
    """`SIMULATED` while the context lasts (see the module docstring)."""
    overwrite = torch.__future__.get_overwrite_module_params_on_conversion()
    # Module.to must put wrapped tensors in the parameters, not copy them into the old ones
    torch.__future__.set_overwrite_module_params_on_conversion(True)
    try:
        lazy_init = (unittest.mock.patch("torch.cuda._lazy_init", lambda: None)
                     if not torch.cuda.is_available() else unittest.mock.MagicMock())
        with lazy_init, _SimulatedDevice():
            yield SIMULATED
    finally:
        torch.__future__.set_overwrite_module_params_on_conversion(overwrite)


# ---- CPU: the simulated device --------------------------------------------------------------


def test_the_simulated_device_refuses_what_a_gpu_refuses() -> None:
    with simulated_device() as device:
        x = torch.arange(6.0).reshape(2, 3).to(device)
        assert x.device == device and isinstance(x, OnDevice)
        with pytest.raises(DeviceMixError):
            _ = x + torch.ones(3)  # a CPU tensor created without device=
        with pytest.raises(DeviceMixError):
            _ = torch.ones(3, 2) @ torch.eye(3, device=device)[:2, :2]
        with pytest.raises(TypeError, match="numpy"):
            x.numpy()
        y = (x * 2 + torch.tensor(1.0))[:, [0, 2]]  # CPU scalars and CPU indices are fine
        y[0] = torch.zeros(2, device=device)
        back = y.cpu()
    assert type(back) is torch.Tensor
    torch.testing.assert_close(back, torch.tensor([[0.0, 0.0], [7.0, 11.0]]))


@pytest.fixture(scope="module")
def demo() -> Predictor:
    return Predictor.from_files()  # the demo checkpoint, the default body, no detector


def _requests(predictor: Predictor, refine: tuple[bool, ...]) -> list[PreparedRequest]:
    images, boxes = synthetic_images(), synthetic_boxes()
    sets = ((0, 1, 2, 3), (1,), (2, 0), (3, 1, 2))
    return [predictor.prepare([images[i] for i in s], [boxes[i] for i in s], refine=r)
            for s, r in zip(sets, refine, strict=True)]


def _assert_same(a: Reconstruction, b: Reconstruction, atol: float = 0.0) -> None:
    tol = {"atol": atol, "rtol": 0.0}
    close = torch.testing.assert_close
    close(torch.from_numpy(a.vertices), torch.from_numpy(b.vertices), **tol)
    close(torch.from_numpy(a.betas), torch.from_numpy(b.betas), **tol)
    close(torch.from_numpy(a.body_pose), torch.from_numpy(b.body_pose), **tol)
    for va, vb in zip(a.views, b.views, strict=True):
        close(torch.from_numpy(va.full_image_camera.translation),
              torch.from_numpy(vb.full_image_camera.translation), **tol)
        close(torch.from_numpy(va.keypoints_2d), torch.from_numpy(vb.keypoints_2d), **tol)
    assert (a.refinement is None) == (b.refinement is None)
    if a.refinement is not None and b.refinement is not None:
        assert [v.applied for v in a.refinement.views] == [v.applied for v in b.refinement.views]


def test_the_predictor_on_a_device_gives_the_cpu_results(demo: Predictor) -> None:
    cpu = Predictor(demo.loaded, keypoints=fake_keypoints)
    requests = _requests(cpu, refine=(True, False, True, True))
    expected = cpu.run(requests)
    loaded = dataclasses.replace(demo.loaded, network=copy.deepcopy(demo.loaded.network),
                                 body=copy.deepcopy(demo.loaded.body))
    with simulated_device() as device:
        on_device = Predictor(loaded, device=str(device), keypoints=fake_keypoints)
        assert all(isinstance(p, OnDevice) for p in on_device.network.parameters())
        assert isinstance(on_device.body.v_template, OnDevice)
        results = on_device.run(requests)
        on_device.warm_up()
    assert any(r.refinement is not None and r.refinement.applied for r in results)
    for a, b in zip(expected, results, strict=True):
        _assert_same(a, b)


def test_the_refiner_answers_on_its_input_device(demo: Predictor) -> None:
    from model.inference.refinement import KeypointStage

    cpu = Predictor(demo.loaded, keypoints=fake_keypoints)
    request = _requests(cpu, refine=(True, False, False, False))[:1]
    assert cpu.refiner is not None
    body = copy.deepcopy(demo.loaded.body)
    b, v = 1, request[0].num_views
    args = (torch.zeros(b, 10), torch.eye(3).expand(b, 23, 3, 3),
            torch.eye(3).expand(b, v, 3, 3), torch.tensor([[[0.0, 0.2, 8.0]] * v]),
            torch.full((b, v), 1500.0), torch.full((b, v, 2), 320.0))
    points, confidence, _ = cpu.refiner.targets(request, v)
    with simulated_device() as device:
        stage = KeypointStage(body.to(device))
        refiner = stage.refiner
        on = [x.to(device) for x in args]
        out = refiner.refine(*on, torch.ones(b, v, dtype=torch.bool, device=device),
                             points.to(device, torch.float32),
                             confidence.to(device, torch.float32))
        projected = refiner.project(*on)
        assert projected.device == device and projected.dtype == torch.float32
        for field in dataclasses.fields(out):
            value = getattr(out, field.name)
            if isinstance(value, torch.Tensor):
                assert value.device == device, field.name
        assert out.betas.dtype == torch.float32
    reference = cpu.refiner.refiner.refine(*args, torch.ones(b, v, dtype=torch.bool),
                                           points.float(), confidence.float())
    torch.testing.assert_close(out.betas.cpu(), reference.betas)
    torch.testing.assert_close(out.translation.cpu(), reference.translation)


# ---- CUDA -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def keypoints() -> Any:
    from model.inference.detection import build_detectors

    return build_detectors("blazepose")[1]


def _worst(a: list[Reconstruction], b: list[Reconstruction]) -> dict[str, float]:
    worst: dict[str, float] = {}
    for ra, rb in zip(a, b, strict=True):
        for key, value in differences(ra, rb).items():
            worst[key] = max(worst.get(key, 0.0), value)
    return worst


def _over(worst: dict[str, float], tol: dict[str, float]) -> dict[str, float]:
    return {k: worst[k] for k in tol if worst[k] > tol[k]}


# float32 on a GPU: cuDNN convolutions may use TF32 (10-bit mantissa, as float16) by default
GPU_FLOAT32 = TOLERANCES["float16"]


@pytest.mark.gpu
def test_cuda_float32_matches_the_cpu_and_the_lower_precisions_match_cuda_float32(
        demo: Predictor, keypoints: Any) -> None:
    cpu = Predictor(demo.loaded, keypoints=keypoints)
    images, boxes = synthetic_images(), synthetic_boxes()
    plain = [cpu.prepare([images[i] for i in s], [boxes[i] for i in s]) for s in VIEW_SETS]
    refined = [cpu.prepare([images[i] for i in s], [boxes[i] for i in s], refine=True)
               for s in ((0,), (0, 1), (0, 1, 2, 3))]
    expected_plain, expected_refined = cpu.run(plain), cpu.run(refined)
    loaded = dataclasses.replace(demo.loaded, network=copy.deepcopy(demo.loaded.network),
                                 body=copy.deepcopy(demo.loaded.body))
    gpu = Predictor(loaded, device="cuda:0", keypoints=keypoints)
    assert next(gpu.network.parameters()).is_cuda and gpu.body.v_template.is_cuda
    assert gpu.refiner is not None
    gpu.warm_up()
    gpu_plain, gpu_refined = gpu.run(plain), gpu.run(refined)
    assert not _over(_worst(expected_plain, gpu_plain), GPU_FLOAT32)
    assert all(r.refinement is not None and r.refinement.applied for r in gpu_refined)
    assert not _over(_worst(expected_refined, gpu_refined), REFINED_TOLERANCES)
    for precision in ("float16", "bfloat16"):
        if precision == "bfloat16" and not torch.cuda.is_bf16_supported():
            continue
        low = Predictor(loaded, device="cuda:0", keypoints=keypoints,
                        precision=precision)  # type: ignore[arg-type]
        over = _over(_worst(gpu_plain, low.run(plain)), TOLERANCES[precision])
        assert not over, f"{precision} on cuda:0 against float32 on cuda:0: {over}"
        over = _over(_worst(gpu_refined, low.run(refined)), REFINED_TOLERANCES)
        assert not over, f"refined {precision} on cuda:0 against float32 on cuda:0: {over}"


def _jpeg(image: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(image).save(out, format="JPEG", quality=95)
    return out.getvalue()


@pytest.mark.gpu
@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_concurrent_requests_are_batched_on_cuda(demo: Predictor, precision: str) -> None:
    from service.app import create_app
    from service.settings import Settings

    if precision == "bfloat16" and not torch.cuda.is_bf16_supported():
        pytest.skip("bfloat16 needs an Ampere or later GPU")
    files = [_jpeg(image) for image in synthetic_images()]
    boxes = synthetic_boxes()
    sets = ((0, 1, 2, 3), (1,), (2, 0), (3, 1, 2), (0,), (1, 2))
    cpu = Predictor(demo.loaded)
    expected = [cpu.run([cpu.prepare_files([files[i] for i in s], [boxes[i] for i in s])])[0]
                for s in sets]
    app = create_app(Settings(device="cuda:0", precision=precision,  # type: ignore[arg-type]
                              detector="none", refine="none", max_batch_delay_ms=50.0))

    async def go() -> list[dict[str, Any]]:
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://gpu") as c:
                last = {"text": ""}

                async def ready() -> bool:
                    r = await c.get("/ready")
                    last["text"] = r.text
                    return r.status_code == 200

                await wait_until_async(ready, timeout_s=60, interval_s=0.1,
                                       what=lambda: f"/ready answering 200 ({last['text']})")

                async def one(s: tuple[int, ...]) -> dict[str, Any]:
                    r = await c.post("/reconstruct?mesh=none", files=[
                        ("images", (f"{i}.jpg", files[i], "image/jpeg")) for i in s],
                        data={"boxes": json.dumps([boxes[i] for i in s])})
                    assert r.status_code == 200, r.text
                    body: dict[str, Any] = r.json()
                    return body

                return list(await asyncio.gather(*(one(s) for s in sets)))

    answers = asyncio.run(go())
    assert max(a["batch"]["requests"] for a in answers) > 1  # some were batched together
    tol = GPU_FLOAT32 if precision == "float32" else TOLERANCES[precision]
    for answer, rec in zip(answers, expected, strict=True):
        betas = np.asarray(answer["betas"])
        assert float(np.abs(betas - rec.betas).max()) <= tol["betas"]
        for view, ref in zip(answer["views"], rec.views, strict=True):
            kp = np.asarray(view["keypoints_2d"])
            assert float(np.abs(kp - ref.keypoints_2d).max()) <= tol["keypoints_px"]
