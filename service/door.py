"""The app's one ASGI door: every request's id and last-resort 500, and the guard of `PATH`.

Every HTTP request gets an id, the client's ``X-Request-ID`` when it is 1-64 characters of
``[A-Za-z0-9._:-]``, else a fresh uuid4 hex, echoed in the answer's ``X-Request-ID``. An
exception that escapes the app before the answer has started becomes a JSON 500
``internal_error`` naming the id (logged with the traceback); the process carries on.

POST /reconstruct (`PATH`, matched here and nowhere else, inside whatever ``root_path`` the app
is mounted at: Ray Serve's ``route_prefix``, a proxy's prefix) also passes, in this order:

1. its answer is counted by status (``uhmr_requests_total``), whoever gives it;
2. admission, its body unread (`service.pipeline.admit`): it waits at the door or is refused
   (429; 504 when its deadline passes while it waits);
3. in flight (`service.pipeline.in_flight`): its ticket and the batcher's arrival mark, handed to
   the route as one `RequestContext` through `request_context` (the route's ``Context``);
4. its deadline: at the deadline plus `DEADLINE_MARGIN_S` the door answers 504 and cancels what
   is left; a client that disconnects after sending its body cancels it the same way;
5. the body cap: a declared Content-Length over ``max_request_bytes`` is refused with 413
   before admission and before the body is read; the bytes that arrive are counted (into the
   ticket, and against the cap), and once past the cap whatever the app answers is replaced
   by the 413.

Everything the door answers itself goes out through `service.errors.send_error`.
"""

import asyncio
import logging
import re
import time
import uuid
from typing import Annotated, Any
from urllib.parse import parse_qsl

from fastapi import Depends, Request
from prometheus_client import Counter
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.admission import DEADLINE_MARGIN_S, Admission, Ticket
from service.batching import Batcher
from service.errors import ServiceError, send_error
from service.metrics import Metrics
from service.pipeline import RequestContext, admit, in_flight

logger = logging.getLogger("service")

PATH = "/reconstruct"  # the path the door guards; the route serves it
REQUEST_ID_HEADER = "X-Request-ID"
_CLIENT_ID = re.compile(r"[A-Za-z0-9._:-]{1,64}")  # a client's own id is kept when it looks sane
_CONTEXT = "uhmr.request_context"  # the scope key under which the door leaves the context


def request_context(request: Request) -> RequestContext:
    """The `RequestContext` the door made for this request (a FastAPI dependency: `Context`)."""
    context = request.scope.get(_CONTEXT)
    if not isinstance(context, RequestContext):
        raise RuntimeError(f"{PATH} was reached without passing service.door.Door")
    return context


Context = Annotated[RequestContext, Depends(request_context)]


def app_path(scope: Scope) -> str:
    """The request's path inside the app: ``scope["path"]`` without the ``root_path`` the app is
    mounted at, so that `PATH` is found under any prefix."""
    path: str = scope["path"]
    root: str = scope.get("root_path", "")
    if root and path.startswith(root):
        return path[len(root):] or "/"
    return path


def request_id(scope: Scope) -> str:
    """The client's ``X-Request-ID`` when it looks sane, else a fresh uuid4 hex."""
    for name, value in scope.get("headers", []):
        if name == b"x-request-id":
            text: str = value.decode("latin-1")
            if _CLIENT_ID.fullmatch(text):
                return text
    return uuid.uuid4().hex


def content_length(scope: Scope) -> int:
    """The declared Content-Length in bytes; 0 when absent (chunked) or not a number."""
    for name, value in scope.get("headers", []):
        if name == b"content-length":
            try:
                return max(0, int(value))
            except ValueError:
                return 0
    return 0


def asks_refinement(scope: Scope, default: bool) -> bool:
    """Whether the query asks for refinement (``?refine=`` other than none), or leaves it to
    `default`: all the door knows of a request's path before its body."""
    query: bytes = scope.get("query_string", b"")
    for key, value in parse_qsl(query.decode("latin-1")):
        if key == "refine":
            return value != "none"
    return default


class BodyTooLarge(Exception):
    """The request body passed the byte cap (raised from ``receive``)."""


class Reply:
    """The answer's side of one request: every message goes out through `send`, which adds the
    request id (and counts the status, given a counter), and `started` says whether it has."""

    def __init__(self, send: Send, request_id: str, counter: Counter | None) -> None:
        self.request_id = request_id
        self.started = False
        self._send = send
        self._counter = counter
        self._header = (REQUEST_ID_HEADER.lower().encode(), request_id.encode())

    async def send(self, message: Message) -> None:
        if message["type"] == "http.response.start":
            self.started = True
            if self._counter is not None:
                self._counter.labels(status=str(message["status"])).inc()
            message = {**message, "headers": [*message.get("headers", []), self._header]}
        await self._send(message)

    async def error(self, exc: ServiceError) -> None:
        await send_error(self.send, exc)


class Body:
    """The request's side of an admitted request: `receive` counts the bytes that arrive into
    its ticket (beyond the declared length) and against the cap; `ended` is set with the body."""

    def __init__(self, receive: Receive, ticket: Ticket, declared: int, max_bytes: int) -> None:
        self.ended = asyncio.Event()
        self.exceeded = False
        self._receive = receive
        self._ticket = ticket
        self._received = 0
        self._counted = declared  # bytes counted in the ticket so far: the declared length first
        self._max_bytes = max_bytes

    async def receive(self) -> Message:
        message = await self._receive()
        if message["type"] == "http.request":
            self._received += len(message.get("body", b""))
            if self._received > self._counted:  # chunked or understated: count what arrives
                self._ticket.add_bytes(self._received - self._counted)
                self._counted = self._received
            if not message.get("more_body", False):
                self.ended.set()
            if self._received > self._max_bytes:
                self.exceeded = True
                raise BodyTooLarge()
        return message


class Door:
    """The app's outermost layer but CORS (see the module doc); one per app."""

    def __init__(self, app: ASGIApp, admission: Admission, batcher: "Batcher[Any, Any]",
                 metrics: Metrics, max_request_bytes: int) -> None:
        self.app = app
        self.admission = admission
        self.batcher = batcher
        self.metrics = metrics
        self.max_request_bytes = max_request_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        guarded = app_path(scope) == PATH
        reply = Reply(send, request_id(scope), self.metrics.requests if guarded else None)
        try:
            if guarded:
                await self._reconstruct(scope, receive, reply)
            else:
                await self.app(scope, receive, reply.send)
        except Exception:
            logger.exception("request %s (%s %s) failed", reply.request_id, scope.get("method"),
                             scope.get("path"))
            if reply.started:  # too late for an error response: the connection is closed
                return
            await reply.error(ServiceError(
                500, "internal_error", f"the service failed on this request (request id "
                f"{reply.request_id}); it has been logged, and the service keeps running"))

    async def _reconstruct(self, scope: Scope, receive: Receive, reply: Reply) -> None:
        """Admit the request, then serve it in flight (steps 2-5 of the module doc)."""
        arrived = time.monotonic()
        declared = content_length(scope)
        refined = asks_refinement(scope, self.admission.default_refine)
        if declared > self.max_request_bytes:  # a 4xx whatever the load: before admission
            await reply.error(self._too_large())
            return
        try:
            await admit(self.admission, declared, arrived, refined)
        except ServiceError as refusal:  # the body is never read
            await reply.error(refusal)
            self.metrics.refused_at_door.observe(time.monotonic() - arrived)
            return
        with in_flight(self.admission, self.batcher, reply.request_id, declared, arrived,
                       refined) as context:
            scope[_CONTEXT] = context
            body = Body(receive, context.ticket, declared, self.max_request_bytes)
            await self._until_deadline(scope, context.ticket, body, receive, reply)

    async def _until_deadline(self, scope: Scope, ticket: Ticket, body: Body, receive: Receive,
                              reply: Reply) -> None:
        """Run the app for an admitted request until its answer, its deadline (504) or its
        client's disconnect (the app cancelled, nothing answered)."""
        task = asyncio.current_task()
        assert task is not None

        async def watch_disconnect() -> None:
            """After the body, the next message from the client can only be a disconnect."""
            await body.ended.wait()
            message = await receive()
            if message["type"] == "http.disconnect" and not reply.started:
                ticket.cancelled = True
                task.cancel()

        watcher = asyncio.get_running_loop().create_task(watch_disconnect())
        try:
            async with asyncio.timeout_at(loop_deadline(ticket)):
                await self._capped(scope, body, reply)
        except TimeoutError:
            self.metrics.expired.labels(stage=ticket.stage, reason="deadline").inc()
            if not reply.started:
                await reply.error(ServiceError(
                    504, "deadline_exceeded", f"the request's deadline of "
                    f"{ticket.timeout_s:g} s passed during its {ticket.stage} stage"))
        except asyncio.CancelledError:
            if not ticket.cancelled:
                raise
            task.uncancel()
            self.metrics.expired.labels(stage=ticket.stage, reason="disconnected").inc()
        finally:
            watcher.cancel()

    def _too_large(self) -> ServiceError:
        return ServiceError(
            413, "request_too_large", f"the request body is over {self.max_request_bytes} "
            "bytes (UHMR_MAX_REQUEST_BYTES)", headers={"Connection": "close"})

    async def _capped(self, scope: Scope, body: Body, reply: Reply) -> None:
        """The app behind the body cap: 413 once the body counted passes it (a declared
        length over it was refused before admission)."""
        too_large = self._too_large()

        async def send(message: Message) -> None:
            if not body.exceeded:
                await reply.send(message)
            elif message["type"] == "http.response.start" and not reply.started:
                await reply.error(too_large)  # the app's own answer to the cut body is dropped

        try:
            await self.app(scope, body.receive, send)
        except Exception:
            if not body.exceeded:
                raise
            if not reply.started:  # the app let BodyTooLarge (or what it became) escape
                await reply.error(too_large)


def loop_deadline(ticket: Ticket) -> float:
    """The ticket's deadline on the event loop's clock, plus the door's margin."""
    return asyncio.get_running_loop().time() + ticket.remaining() + DEADLINE_MARGIN_S
