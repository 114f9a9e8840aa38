"""The API token, checked before a request's body is read.

:class:`AuthMiddleware` is a pure ASGI middleware: for a request without a valid bearer token
it finds the route the request is for and, when that route needs the token (the mutating
routes; with ``protect_reads`` the reads too), answers the RFC 6750 §3 401 problem at once,
without calling ``receive()``: a body of any size or shape (57 MB of JSON, ``{not json``) is
never read nor parsed. Which routes need the token is read off the routes' own dependencies
(:data:`~topofield_service.deps.WriteAuth` / :data:`~topofield_service.deps.ReadAuth`), which
stay in place so the OpenAPI document keeps describing the bearer auth.
"""

from __future__ import annotations

from typing import Any

from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute
from starlette.routing import Match
from starlette.types import ASGIApp, Receive, Scope, Send

from topofield_service.deps import bearer_token, require_read_token, require_write_token
from topofield_service.deps import token_error as _token_error
from topofield_service.problems import problem_for, problem_response
from topofield_service.settings import Settings

__all__ = ["AuthMiddleware", "route_needs"]


def _calls(dependant: Dependant) -> set[Any]:
    out = {dependant.call}
    for d in dependant.dependencies:
        out |= _calls(d)
    return out


def route_needs(route: APIRoute) -> str | None:
    """``"write"`` (the route needs the token whenever one is set), ``"read"`` (only with
    ``protect_reads``) or None, from the route's dependencies."""
    calls = _calls(route.dependant)
    if require_write_token in calls:
        return "write"
    if require_read_token in calls:
        return "read"
    return None


class AuthMiddleware:
    """401 before the body: see the module docstring. ``routes`` is the app's router (its
    routes are read on the first request, when every router is included)."""

    def __init__(self, app: ASGIApp, settings: Settings, routes: Any) -> None:
        self.app = app
        self.settings = settings
        self.routes = routes
        self._table: list[tuple[APIRoute, str]] | None = None

    def _needs(self, scope: Scope) -> str | None:
        if self._table is None:
            self._table = [
                (r, need)
                for r in self.routes.routes
                if isinstance(r, APIRoute) and (need := route_needs(r)) is not None
            ]
        for route, need in self._table:
            match, _ = route.matches(scope)
            if match == Match.FULL:
                return need
        return None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        settings = self.settings
        if scope["type"] != "http" or settings.api_token is None:
            await self.app(scope, receive, send)
            return
        authorization = None
        body = False
        for name, value in scope.get("headers", ()):
            if name == b"authorization":
                authorization = value.decode("latin-1")
            elif name == b"transfer-encoding" or (name == b"content-length" and value != b"0"):
                body = True
        error = _token_error(settings, bearer_token(authorization))
        if error is not None:
            need = self._needs(scope)
            if need == "write" or (need == "read" and settings.protect_reads):
                p = problem_for(error, scope.get("path"))
                headers = dict(error.headers or {})
                if body:  # it stays unread: close the connection rather than drain it
                    headers["Connection"] = "close"
                await problem_response(p, headers)(scope, receive, send)
                return
        await self.app(scope, receive, send)
