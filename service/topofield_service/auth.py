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

import re
from collections.abc import Sequence

from fastapi.dependencies.models import Dependant
from starlette.routing import BaseRoute, Router
from starlette.types import ASGIApp, Receive, Scope, Send

from topofield_service.deps import (
    TOKEN_CHECKED,
    bearer_token,
    require_read_token,
    require_write_token,
)
from topofield_service.deps import token_error as _token_error
from topofield_service.problems import problem_for, problem_response
from topofield_service.settings import Settings

__all__ = ["AuthMiddleware", "route_needs", "route_table"]


def _calls(dependant: Dependant) -> set[object]:
    out: set[object] = {dependant.call}
    for d in dependant.dependencies:
        out |= _calls(d)
    return out


def route_needs(dependant: Dependant) -> str | None:
    """``"write"`` (the route needs the token whenever one is set), ``"read"`` (only with
    ``protect_reads``) or None, from a route's dependencies."""
    calls = _calls(dependant)
    if require_write_token in calls:
        return "write"
    if require_read_token in calls:
        return "read"
    return None


def route_table(
    routes: Sequence[BaseRoute],
) -> list[tuple[re.Pattern[str], frozenset[str], str | None]]:
    """(path regex, methods, need) of the app's routes, in routing order.
    The routes as FastAPI's OpenAPI generator walks them (``iter_route_contexts``: included
    routers flattened, router-level dependencies on each route); older FastAPI versions list
    plain ``APIRoute`` objects. Routes that need nothing are there too (need None): the first
    route that matches decides, as in routing."""
    try:
        from fastapi.routing import iter_route_contexts

        items: list[object] = list(iter_route_contexts(routes))
    except ImportError:
        items = list(routes)
    table = []
    for r in items:
        dependant = getattr(r, "dependant", None)
        regex = getattr(r, "path_regex", None)
        methods = getattr(r, "methods", None)
        if dependant is None or regex is None or not methods:
            continue
        table.append((regex, frozenset(methods), route_needs(dependant)))
    return table


class AuthMiddleware:
    """401 before the body: see the module docstring. ``routes`` is the app's router (its
    routes are read on the first request, when every router is included)."""

    def __init__(self, app: ASGIApp, settings: Settings, routes: Router) -> None:
        self.app = app
        self.settings = settings
        self.routes = routes
        self._table: list[tuple[re.Pattern[str], frozenset[str], str | None]] | None = None

    def _needs(self, scope: Scope) -> str | None:
        if self._table is None:
            self._table = route_table(self.routes.routes)
        path = scope.get("path", "")
        root = scope.get("root_path", "")
        if root and path.startswith(root):
            path = path[len(root) :]
        method = scope.get("method", "GET")
        method = "GET" if method == "HEAD" else method  # HEAD is answered by the GET route
        for regex, methods, need in self._table:
            if method in methods and regex.match(path):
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
        token = bearer_token(authorization)
        error = _token_error(settings, token)
        if error is None:  # compared once: the routes' dependencies take this answer
            scope[TOKEN_CHECKED] = token
        else:
            need = self._needs(scope)
            if need == "write" or (need == "read" and settings.protect_reads):
                p = problem_for(error, scope.get("path"))
                headers = dict(error.headers or {})
                if body:  # it stays unread: close the connection rather than drain it
                    headers["Connection"] = "close"
                await problem_response(p, headers)(scope, receive, send)
                return
        await self.app(scope, receive, send)
