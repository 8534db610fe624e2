"""One error shape for every failure: ``{"error": {"code", "message", "field"}}``."""

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.formparsers import MultiPartException


class ServiceError(Exception):
    """A user-facing error with its HTTP status, a stable code and the offending field."""

    def __init__(
        self,
        status: int,
        code: str,
        message: str,
        field: str | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.field = field
        self.headers = headers


def error_body(code: str, message: str, field: str | None = None) -> dict[str, Any]:
    return {"error": {"code": code, "message": message, "field": field}}


def error_response(exc: ServiceError) -> JSONResponse:
    return JSONResponse(
        error_body(exc.code, exc.message, exc.field), status_code=exc.status, headers=exc.headers
    )


_HTTP_CODES = {
    400: "bad_request", 401: "unauthorized", 404: "not_found", 405: "method_not_allowed",
    406: "not_acceptable", 413: "payload_too_large", 415: "unsupported_media_type",
    422: "validation_error", 429: "too_many_requests", 500: "internal_error",
    503: "not_ready", 504: "deadline_exceeded",
}


def _multipart_error(exc: MultiPartException) -> ServiceError:
    """Starlette's form-parser refusals (limits set in `create_app`), in our terms."""
    text = str(exc)
    if text.startswith("Too many files"):
        return ServiceError(422, "too_many_views", f"too many images: {text}", "images")
    if "exceeded maximum size" in text:
        return ServiceError(413, "boxes_too_large",
                            f"a text field (boxes) is too large: {text}", "boxes")
    return ServiceError(400, "malformed_multipart", f"the multipart body is malformed: {text}")


def install_error_handlers(app: FastAPI) -> None:
    """Map our errors, FastAPI's validation errors and Starlette's HTTP errors to one shape."""

    async def on_service_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, ServiceError)
        return error_response(exc)

    async def on_validation_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        first = exc.errors()[0] if exc.errors() else {}
        loc = [str(p) for p in first.get("loc", ()) if p not in ("body", "query", "header")]
        field = ".".join(loc) or None
        message = str(first.get("msg", "invalid request"))
        code = "missing_field" if first.get("type") == "missing" else "validation_error"
        if field == "images" and code == "missing_field":
            code, message = "no_views", "send at least one image in the multipart field 'images'"
        return JSONResponse(error_body(code, message, field), status_code=422)

    async def on_http_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, StarletteHTTPException)
        origin = exc.__cause__ or exc.__context__  # Starlette re-raises parser errors as 400
        if exc.status_code == 400 and isinstance(origin, MultiPartException):
            return error_response(_multipart_error(origin))
        code = _HTTP_CODES.get(exc.status_code, "http_error")
        return JSONResponse(
            error_body(code, str(exc.detail)), status_code=exc.status_code,
            headers=getattr(exc, "headers", None),
        )

    app.add_exception_handler(ServiceError, on_service_error)
    app.add_exception_handler(RequestValidationError, on_validation_error)
    app.add_exception_handler(StarletteHTTPException, on_http_error)
