"""POST /reconstruct as a pipeline: the steps of one request, in order, and where each runs.

A request crosses three places: the event loop (the door, the route, the batcher's queue), the
prepare pool (``UHMR_PREPARE_THREADS`` threads) and the inference thread (one per process).
Step 1 runs at the door (`service.door.Door`), before the body is read; `run` calls the rest.

1. admit    `admit`, `in_flight` (event loop, at the door): wait for room or be refused (429;
            504 when the deadline passes first), then hold the admission `Ticket` and the
            batcher's arrival mark in the request's `RequestContext`.
2. receive  `receive` (event loop): the options checked, the views counted (they may wait for
            room in flight), every file read under its limit, the boxes parsed.
3. decode   `decode_and_detect` (prepare pool): `Predictor.prepare_files` decodes each view,
            the ticket checked before each (`Stage.DECODING`); ...
4. detect   ... and, in the same call, finds each view's person box and cuts its crop, the
            ticket checked before each (`Stage.DETECTION`).
5. batch    `batch` (event loop): `Batcher.submit` queues the request (`Stage.QUEUE`) and waits
            while the batcher packs it with other requests into one forward pass.
6. forward  `forward` (inference thread, the batcher's ``run_batch``): `Predictor.run`, one
            padded forward pass over the batch; ...
7. refine   ... and, in the same call, the requests prepared with ``refine`` fitted to their
            keypoints (the decision is `Predictor.should_refine`, taken in `run`).
8. respond  `respond`: the JSON or the GLB built (prepare pool), the `Response` (event loop).

Every step takes what it needs as arguments (the app's `ServiceState`, the request's
`RequestContext`, the route's `Options`) and returns what the next one needs; a refusal is a
`ServiceError`, which FastAPI's handlers (or, at the door, `service.errors.send_error`) answer.
"""

import asyncio
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from fastapi import UploadFile
from fastapi.responses import Response

from service.admission import DEADLINE_MARGIN_S, Admission, Expired, Ticket
from service.answer import FILE_MEDIA_TYPES, Options, encode_measured
from service.batching import (
    Arrival,
    Batcher,
    BatcherClosed,
    BatchFailed,
    BatchInfo,
    DeadlineExceeded,
)
from service.errors import ServiceError
from service.forecast import Path, Spent, StageClock
from service.images import parse_boxes, view_error
from service.settings import Settings
from service.stages import Stage
from service.state import ServiceState

if TYPE_CHECKING:

    from model.inference import Predictor, PreparedRequest, Reconstruction



@dataclass(eq=False)
class RequestContext:
    """What one request carries from the door to its answer; made by `in_flight`.

    The route reaches it through `service.door.request_context` (its ``Context`` dependency).
    """

    request_id: str  # the X-Request-ID of the answer; names the request in the log
    ticket: Ticket  # its admission: stage, views, bytes and deadline
    arrival: Arrival  # the batcher's mark that it is on its way to the queue (ends at `batch`)


@dataclass(frozen=True)
class Received:
    """Step 2's output: the request's files and boxes, checked against the limits, and the
    stages it will run."""

    files: list[bytes]
    boxes: list[Any] | None  # one entry per file: [x1, y1, x2, y2] in pixels, or None
    path: Path


async def run(state: ServiceState, context: RequestContext, images: Sequence[UploadFile],
              options: Options) -> Response:
    """Steps 2-8 of one admitted request, in order (step 1 ran at the door)."""
    start = time.monotonic()
    predictor = ready_predictor(state)
    refine = predictor.should_refine(options.refine, state.settings.refine)
    received = await receive(state.settings, predictor, context.ticket, images, options, refine)
    prepared = await decode_and_detect(state, predictor, context.ticket, received, options,
                                       refine)
    reconstruction, info = await batch(state, context, prepared)
    return await respond(state, context.ticket, reconstruction, info, options, start)


# ---- 1. admit (event loop, at the door) --------------------------------------------------


async def admit(admission: Admission, declared_bytes: int, arrived: float,
                refined: bool = False) -> None:
    """Return once a request that arrived at `arrived` (its body unread) may come in.

    Raises:
        ServiceError: 429 ``too_busy`` (no room in the waiting room, or the forecast says it
            would miss its deadline); 504 ``deadline_exceeded`` (it passed while waiting).
    """
    try:
        async with asyncio.timeout(admission.timeout_s + DEADLINE_MARGIN_S):
            await admission.wait_for_room(declared_bytes, arrived, refined)
    except TimeoutError:
        admission.metrics.expired.labels(stage=Stage.WAITING, reason="deadline").inc()
        raise ServiceError(504, "deadline_exceeded", f"the request's deadline of "
                           f"{admission.timeout_s:g} s passed while it waited to be "
                           "admitted") from None


@contextmanager
def in_flight(admission: Admission, batcher: "Batcher[Any, Any]", request_id: str,
              declared_bytes: int, arrived: float, refined: bool = False
              ) -> Iterator[RequestContext]:
    """An admitted request's context: its ticket (deadline from `arrived`) and arrival mark,
    both held until its answer has been sent."""
    with admission.admit(declared_bytes, arrived, refined) as ticket, \
            batcher.arriving() as arrival:
        yield RequestContext(request_id, ticket, arrival)


# ---- 2. receive (event loop) -------------------------------------------------------------


def ready_predictor(state: ServiceState) -> "Predictor":
    """The loaded predictor; 503 while the model is loading."""
    if not state.ready or state.predictor is None:
        raise ServiceError(503, "not_ready", "the model is still loading; retry shortly",
                           headers={"Retry-After": str(state.settings.retry_after_s)})
    return state.predictor


async def receive(settings: Settings, predictor: "Predictor", ticket: Ticket,
                  images: Sequence[UploadFile], options: Options, refine: bool) -> Received:
    """The request's files and boxes, once its work is planned.

    FastAPI has parsed the multipart body into `images` (spooled files) by now; the boxes are
    parsed and the request's work planned on its path (`Ticket.plan`: its views may wait for
    room in flight, or be refused with 429 by the forecast) before any file is read.
    """
    if options.answer in ("glb", "obj") and options.mesh == "none":
        raise ServiceError(406, "conflicting_options",
                           f"Accept: {FILE_MEDIA_TYPES[options.answer]} asks for the mesh and "
                           "?mesh=none leaves it out; drop one of them", "mesh")
    if len(images) == 0:
        raise ServiceError(422, "no_views", "send at least one image in 'images'", "images")
    if len(images) > settings.max_views:
        raise ServiceError(422, "too_many_views",
                           f"got {len(images)} images; the limit is {settings.max_views}",
                           "images")
    boxes = parse_boxes(options.boxes, len(images), settings.max_boxes_bytes)
    path = request_path(predictor, boxes, options, refine)
    await ticket.plan(path, len(images))
    files = [await read_file(upload, i, settings.max_file_bytes)
             for i, upload in enumerate(images)]
    return Received(files, boxes, path)


def request_path(predictor: "Predictor", boxes: Sequence[Any] | None, options: Options,
                 refine: bool) -> Path:
    """The stages the request will run (`service.forecast.Path`), as `Predictor.prepare` and
    `Predictor.run` will decide them."""
    return Path(detection=runs_detection(predictor, boxes, options.keypoints, refine),
                refinement=refine and predictor.refiner is not None, mesh=options.with_mesh)


def runs_detection(predictor: "Predictor", boxes: Sequence[Any] | None, keypoints: bool,
                   refine: bool) -> bool:
    """Whether preparing the request runs a detector: on a view without a box, or the
    keypoint model inside the given boxes (asked for keypoints, or refined)."""
    unboxed = boxes is None or any(b is None for b in boxes)
    has_keypoints = predictor.keypoints is not None
    return (unboxed and (has_keypoints or predictor.detector is not None)) or (
        has_keypoints and (keypoints or refine))


async def read_file(upload: UploadFile, index: int, max_bytes: int) -> bytes:
    """The bytes of the `index`-th image; 413 over `max_bytes`, 400 when empty."""
    field = f"images[{index}]"
    if upload.size is not None and upload.size > max_bytes:
        raise ServiceError(413, "file_too_large",
                           f"file is {upload.size} bytes; the limit is {max_bytes}", field)
    data = await upload.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise ServiceError(413, "file_too_large",
                           f"file is over the limit of {max_bytes} bytes", field)
    if not data:
        raise ServiceError(400, "empty_file", "the file is empty", field)
    return data


# ---- 3, 4. decode and detect (prepare pool) ----------------------------------------------


async def decode_and_detect(state: ServiceState, predictor: "Predictor", ticket: Ticket,
                            received: Received, options: Options,
                            refine: bool) -> "PreparedRequest":
    """Steps 3 and 4 on the prepare pool (in deadline order), never on the event loop; their
    CPU seconds feed the forecast. 504 when the deadline passes (or the client leaves) first."""
    ticket.move(Stage.DECODING)
    try:
        prepared, spent = await state.prepare_pool.run(
            ticket.deadline, prepare, predictor, state.settings, ticket.check, received,
            options.keypoints, refine)
    except Expired as e:
        raise late(state.settings, f"before {e.stage}") from e
    for stage, (cpu_s, wall_s) in spent.items():
        ticket.done(stage, cpu_s, len(received.files), wall_s)
    return prepared


def prepare(predictor: "Predictor", settings: Settings, check: Callable[[Stage], None] | None,
            received: Received, with_keypoints: bool, refine: bool
            ) -> "tuple[PreparedRequest, Spent]":
    """Decode, detect and crop every view (prepare pool); and the CPU seconds of each stage.

    `Predictor.prepare_files` is the same path as `uhmr reconstruct`: large JPEGs decode at a
    reduced DCT scale when the view's crop does not need every pixel; boxes and results stay
    in full-image pixels. `check` (the ticket's) runs before each view's decoding and
    detection, once each: a request whose deadline passed (or whose client left) while it
    waited for this thread is not decoded at all. On a path without detection the crop's cost
    counts as decoding's.
    """
    from model.inference import InferenceError

    clock = StageClock(None if received.path.detection else {"detection": "decoding"})

    def before_view(stage: str) -> None:  # the Predictor names the stage: decoding, detection
        if check is not None:
            check(Stage(stage))
        clock.mark(stage)

    try:
        prepared = predictor.prepare_files(received.files, received.boxes,
                                           max_pixels=settings.max_image_pixels,
                                           before_view=before_view,
                                           with_keypoints=with_keypoints, refine=refine)
    except InferenceError as e:
        raise view_error(e) from e
    return prepared, clock.stop()


def late(settings: Settings, when: str) -> ServiceError:
    """504: the request's deadline passed `when` (e.g. "before decoding", "in the queue")."""
    return ServiceError(504, "deadline_exceeded", f"the request's deadline of "
                        f"{settings.request_timeout_s:g} s passed {when}")


# ---- 5. batch (event loop) ---------------------------------------------------------------


async def batch(state: ServiceState, context: RequestContext,
                prepared: "PreparedRequest") -> "tuple[Reconstruction, BatchInfo]":
    """Queue the request for the inference thread and wait for its result (steps 6 and 7 run
    there, `forward`). The queue's wait and the batch's cost feed the admission's forecast.

    Raises:
        ServiceError: 504 (deadline before or in the queue, or during compute), 500
            ``inference_failed`` (its batch raised), 503 (the service is shutting down).
    """
    ticket, s = context.ticket, state.settings
    try:
        ticket.check(Stage.QUEUE)
        ticket.move(Stage.QUEUE)
        (reconstruction, share), info = await state.batcher.submit(
            prepared, prepared.num_views, ticket.remaining(), arrival=context.arrival)
    except Expired as e:
        raise late(s, f"before {e.stage}") from e
    except DeadlineExceeded as e:
        raise late(s, "during compute" if e.computed else "in the queue") from e
    except BatchFailed as e:
        raise ServiceError(500, "inference_failed", f"the forward pass failed: {e}") from e
    except BatcherClosed as e:
        raise ServiceError(503, "not_ready", str(e),
                           headers={"Retry-After": str(s.retry_after_s)}) from e
    for stage, (cpu_s, wall_s) in share.items():
        ticket.done(stage, cpu_s, prepared.num_views, wall_s)
    return reconstruction, info


# ---- 6, 7. forward and refine (inference thread) -----------------------------------------


def forward(state: ServiceState, requests: "Sequence[PreparedRequest]"
            ) -> "list[tuple[Reconstruction, Spent]]":
    """The batcher's ``run_batch``: one forward pass over the batch's requests (padded to the
    largest view count), then the refinement of those prepared with ``refine``, both in
    `Predictor.run`. Called on the inference thread, one batch at a time. Each request's
    result comes with its share of the batch's CPU seconds (by its views) for the forecast."""
    if state.predictor is None:
        raise RuntimeError("the model is not loaded")
    clock = StageClock()
    results = state.predictor.run(requests, mark=clock.mark)
    spent = clock.stop()
    forward_cpu, forward_wall = spent.get("forward", (0.0, 0.0))
    forward_cpu *= state.admission.forecast.forward_cores  # its intra-op threads' too
    refine_cpu, refine_wall = spent.get("refinement", (0.0, 0.0))
    views = sum(r.num_views for r in requests)
    refined = sum(r.num_views for r in requests if r.refine)
    shares: list[Spent] = []
    for r in requests:
        part = r.num_views / views
        share: Spent = {"forward": (forward_cpu * part, forward_wall * part)}
        if r.refine and refined:
            share["refinement"] = (refine_cpu * r.num_views / refined,
                                   refine_wall * r.num_views / refined)
        shares.append(share)
    return list(zip(results, shares, strict=True))


# ---- 8. respond (prepare pool, then the event loop) --------------------------------------


async def respond(state: ServiceState, ticket: Ticket, reconstruction: "Reconstruction",
                  info: BatchInfo, options: Options, start: float) -> Response:
    """The answer: the GLB itself (with the timing in headers) or the JSON body."""
    ticket.move(Stage.RESPONDING)
    assert state.predictor is not None  # it served the batch
    content, timing, (cpu_s, wall_s) = await state.prepare_pool.run(
        ticket.deadline, encode_measured, reconstruction, options, info, model_block(state),
        start, state.predictor.body)
    ticket.done("mesh" if options.with_mesh else "respond", cpu_s, 1, wall_s)
    state.metrics.request_seconds.observe(timing["total_ms"] / 1000.0)
    if options.answer != "json":
        headers = {
            "X-UHMR-Queue-Ms": f"{timing['queue_ms']:.3f}",
            "X-UHMR-Inference-Ms": f"{timing['inference_ms']:.3f}",
            "X-UHMR-Total-Ms": f"{timing['total_ms']:.3f}",
            "X-UHMR-Batch-Requests": str(info.batch_requests),
            "X-UHMR-Batch-Views": str(info.batch_views),
        }
        return Response(content, media_type=FILE_MEDIA_TYPES[options.answer], headers=headers)
    return Response(content, media_type="application/json")


def model_block(state: ServiceState) -> dict[str, Any]:
    """Every response's ``model``: the weights served and what they were trained on."""
    info = state.model_info
    return {"weights": info.get("weights"), "checkpoint": info.get("checkpoint"),
            "random_weights": bool(info.get("random_weights")),
            "trained_on": info.get("trained_on")}
