"""Errors as ``application/problem+json`` (RFC 9457), for HTTP and zenoh alike.

The library's exceptions map to statuses by class (never by message): unknown scene 404,
bad input 422 (planning failures carry their ``reason``), a busy scene 409, too much data 413.
:func:`problem_for` turns any exception into a :class:`~topofield_client.models.Problem`; the
HTTP handlers and the zenoh bridge both use it, so a client sees the same error either way.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from topofield.errors import (
    BundleError,
    InputError,
    ModelNotFoundError,
    PlanningError,
    ScanFormatError,
    SceneNotFoundError,
    TopoFieldError,
    UnknownNameError,
)
from topofield_client.models import Problem

__all__ = [
    "PROBLEM_RESPONSES",
    "SERVER_PROBLEM_RESPONSES",
    "BusyError",
    "ProblemResponse",
    "ServiceError",
    "TooLargeError",
    "install_problem_handlers",
    "problem",
    "problem_for",
    "hide_paths",
    "problem_response",
    "short_detail",
    "validation_problem",
]

log = logging.getLogger(__name__)

PROBLEM_TYPE = "urn:topofield:problem:"

_TITLES = {
    400: "Bad request",
    401: "Unauthorized",
    403: "Forbidden",
    404: "Not found",
    405: "Method not allowed",
    409: "Conflict",
    413: "Content too large",
    415: "Unsupported media type",
    422: "Invalid input",
    500: "Internal error",
    503: "Unavailable",
    507: "Insufficient storage",
}


class ProblemResponse(JSONResponse):
    """A JSON response with the problem media type."""

    media_type = "application/problem+json"


class ServiceError(Exception):
    """An error the service raises on purpose, with its status and problem slug."""

    status: int = 500
    slug: str = "internal"

    def __init__(
        self,
        detail: str,
        *,
        status: int | None = None,
        slug: str | None = None,
        headers: dict[str, str] | None = None,
        **extra: Any,
    ) -> None:
        super().__init__(detail)
        self.detail = detail
        if status is not None:
            self.status = status
        if slug is not None:
            self.slug = slug
        self.headers = headers
        self.extra = extra


class BusyError(ServiceError):
    """409: the scene is busy (a build or update runs) or exists already."""

    status = 409
    slug = "busy"


class TooLargeError(ServiceError):
    """413: too many points, too large an image or body."""

    status = 413
    slug = "too-large"


class NotFoundError(ServiceError):
    """404: unknown job, vertex or edge."""

    status = 404
    slug = "not-found"


MAX_DETAIL = 400
"""Longest problem ``detail``, characters: a sentence or two that names what is wrong (an
exception's text can be huge or name server paths; it never goes into a reply whole)."""


_HIDDEN: dict[str, str] = {}


def hide_paths(**paths: Path) -> None:
    """Name these server folders in every problem detail by their keyword instead of their
    path (``hide_paths(store=...)``: ``/srv/data/store/.scans`` reads ``<store>/.scans``)."""
    for name, path in paths.items():
        for form in {str(Path(path)), str(Path(path).absolute()), str(Path(path).resolve())}:
            if len(form) > 1:  # never "/" (or ".")
                _HIDDEN[form] = f"<{name}>"


def short_detail(detail: str) -> str:
    """``detail`` with the hidden server paths replaced (:func:`hide_paths`), cut to
    :data:`MAX_DETAIL` characters (an ellipsis marks the cut)."""
    text = str(detail)
    for path in sorted(_HIDDEN, key=len, reverse=True):
        if path in text:
            text = text.replace(path, _HIDDEN[path])
    return text if len(text) <= MAX_DETAIL else text[: MAX_DETAIL - 1] + "\u2026"


def problem(
    status: int,
    detail: str,
    slug: str | None = None,
    instance: str | None = None,
    title: str | None = None,
    **extra: Any,
) -> Problem:
    """A problem document; its ``detail`` is cut to :data:`MAX_DETAIL` characters."""
    return Problem(
        type=PROBLEM_TYPE + (slug or _TITLES.get(status, "error").lower().replace(" ", "-")),
        title=title or _TITLES.get(status, "Error"),
        status=status,
        detail=short_detail(detail),
        instance=instance,
        **extra,
    )


def _clean_errors(errors: list[Any]) -> list[dict[str, Any]]:
    """Validation errors without the offending input (it may be huge, NaN or secret)."""
    out = []
    for e in errors[:20]:
        out.append(
            {
                "loc": [x if isinstance(x, int | str) else str(x) for x in e.get("loc", ())],
                "msg": str(e.get("msg", "")),
                "type": str(e.get("type", "")),
            }
        )
    return out


def validation_problem(errors: list[Any], instance: str | None = None) -> Problem:
    """422 for request validation errors (FastAPI's or pydantic's)."""
    clean = _clean_errors(errors)
    parts = [f"{'.'.join(str(x) for x in e['loc'])}: {e['msg']}" for e in clean[:5]]
    more = f" (+{len(errors) - 5} more)" if len(errors) > 5 else ""
    return problem(422, "; ".join(parts) + more, "validation", instance, errors=clean or None)


def problem_for(exc: BaseException, instance: str | None = None) -> Problem:
    """The problem document of any exception (unexpected ones: a 500 without internals)."""
    if isinstance(exc, ServiceError):
        return problem(exc.status, exc.detail, exc.slug, instance, **exc.extra)
    if isinstance(exc, RequestValidationError):
        return validation_problem(list(exc.errors()), instance)
    if isinstance(exc, ValidationError):
        return validation_problem(exc.errors(), instance)
    if isinstance(exc, SceneNotFoundError):  # without the store's path on disk
        return problem(404, str(exc).split(" in store ")[0], "scene-not-found", instance)
    if isinstance(exc, PlanningError):
        return problem(422, str(exc), "planning", instance, reason=exc.reason)
    if isinstance(exc, InputError | ScanFormatError | UnknownNameError):
        return problem(422, str(exc), "invalid-input", instance)
    if isinstance(exc, ModelNotFoundError):
        return problem(503, str(exc), "model-not-found", instance)
    if isinstance(exc, BundleError):
        return problem(500, str(exc), "bundle", instance, title="Scene bundle unusable")
    if isinstance(exc, TopoFieldError):
        return problem(500, str(exc), "library", instance)
    log.error("unexpected error on %s", instance, exc_info=exc)
    return problem(
        500, f"unexpected {type(exc).__name__}; see the service log", "internal", instance
    )


def problem_response(p: Problem, headers: dict[str, str] | None = None) -> ProblemResponse:
    return ProblemResponse(
        p.model_dump(mode="json", exclude_none=True), status_code=p.status, headers=headers
    )


def install_problem_handlers(app: FastAPI) -> None:
    """Every error of ``app`` as problem+json: ours, the library's, validation, HTTP, any."""

    async def on_service(request: Request, exc: Exception) -> ProblemResponse:
        headers = exc.headers if isinstance(exc, ServiceError) else None
        return problem_response(problem_for(exc, request.url.path), headers)

    async def on_http(request: Request, exc: Exception) -> ProblemResponse:
        assert isinstance(exc, StarletteHTTPException)
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if exc.status_code == 400:
            # the framework could not parse the body (bytes that are not UTF-8 JSON, broken
            # multipart): bad input like any other, 422 as documented
            p = problem(
                422,
                f"the request body cannot be parsed: {detail}",
                "invalid-body",
                request.url.path,
            )
        else:
            p = problem(exc.status_code, detail, None, request.url.path)
        return problem_response(p, dict(exc.headers) if exc.headers else None)

    app.add_exception_handler(ServiceError, on_service)
    app.add_exception_handler(TopoFieldError, on_service)
    app.add_exception_handler(RequestValidationError, on_service)
    app.add_exception_handler(ValidationError, on_service)
    app.add_exception_handler(StarletteHTTPException, on_http)
    app.add_exception_handler(Exception, on_service)


def _problem_schema() -> dict[str, Any]:
    return {"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}}


SERVER_PROBLEM_RESPONSES: dict[int | str, dict[str, Any]] = {
    500: {
        "description": "Internal error: an unusable scene bundle, or a bug (see the service log "
        "under the response's X-Request-ID)",
        "content": _problem_schema(),
    },
    503: {
        "description": "Unavailable: the service is starting or stopping, or a model the scene "
        "needs is not installed",
        "content": _problem_schema(),
    },
}
"""``responses=`` of every route: what the server itself may answer, as problem documents."""


def problem_response_doc(description: str) -> dict[str, Any]:
    """An OpenAPI response entry whose body is a problem document (for a route's own codes)."""
    return {"description": description, "content": _problem_schema()}


PROBLEM_RESPONSES: dict[int | str, dict[str, Any]] = {
    **{
        status: {"description": _TITLES[status], "content": _problem_schema()}
        for status in (401, 403, 404, 409, 413, 422)
    },
    **SERVER_PROBLEM_RESPONSES,
}
"""``responses=`` for routes: the error statuses, documented as problem documents."""
