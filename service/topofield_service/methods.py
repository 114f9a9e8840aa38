"""HTTP methods per resource: ``405`` lists every method the path allows, ``HEAD`` answers on
every ``GET`` route.

Starlette answers a method a path does not route with the methods of the *first* route whose
path matches (``OPTIONS /v1/scenes`` said ``Allow: GET`` although ``POST /v1/scenes`` exists),
and FastAPI's routes answer ``HEAD`` with 405. RFC 9110 asks otherwise:

- §15.5.6: a 405 "MUST generate an Allow header field ... containing a list of the target
  resource's currently supported methods" — the union over every route of that path;
- §9.3.2: "The server SHOULD send the same header fields in response to a HEAD request as it
  would have sent if the request method had been GET", without content — so ``HEAD`` runs the
  ``GET`` route and the body is dropped on the way out (``Content-Length`` stays the GET's).
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence

from starlette._utils import get_route_path
from starlette.routing import BaseRoute, Match, Route
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from topofield_service.problems import problem, problem_response

__all__ = ["MethodsMiddleware", "RouteTable", "allowed_methods", "route_table"]


RouteTable = list[tuple[BaseRoute, re.Pattern[str] | None, frozenset[str] | None]]
"""(route, path regex, methods) per route: what :func:`allowed_methods` matches against."""


def route_table(routes: Sequence[BaseRoute]) -> RouteTable:
    """The app's routes as :func:`allowed_methods` reads them: a ``Route`` (FastAPI's too) by
    its path regex and methods, as its own ``matches`` does (without the per-call work: the
    region routes' answer went from ~40 us of matching to ~1 us); any other route (a mount)
    with no regex, asked itself."""
    table: RouteTable = []
    for route in _leaves(list(routes)):
        if isinstance(route, Route):
            methods = frozenset(route.methods) if route.methods else None
            table.append((route, route.path_regex, methods))
        else:
            table.append((route, None, None))
    return table


def allowed_methods(
    routes: list[BaseRoute], scope: Scope, table: RouteTable | None = None
) -> set[str] | None:
    """The methods the routes offer for the path of ``scope`` (``HEAD`` wherever ``GET`` is),
    or None when a route takes the request as it is (or serves any method: a mount).
    ``table``: :func:`route_table` of ``routes``, when the caller keeps one."""
    methods: set[str] = set()
    path = get_route_path(scope)
    method = scope["method"]
    for route, regex, route_methods in route_table(routes) if table is None else table:
        if regex is None:
            match, _ = route.matches(scope)
            if match == Match.FULL:
                return None
            continue
        if regex.match(path) is None:
            continue
        if route_methods is None or method in route_methods:
            return None  # Route.matches: FULL
        methods |= route_methods  # PARTIAL: the path, another method
    if "GET" in methods:
        methods.add("HEAD")
    return methods


def _leaves(routes: list[BaseRoute]) -> Iterator[BaseRoute]:
    """The routes themselves: FastAPI (0.16x) keeps an included router as one route that
    matches for all of its own (``original_router``); its routes carry their full paths."""
    for route in routes:
        inner = getattr(route, "original_router", None)
        if inner is not None:
            yield from _leaves(inner.routes)
        else:
            yield route


class MethodsMiddleware:
    """Answers a method no route of the path takes with a 405 problem whose ``Allow`` lists
    them all, and runs ``HEAD`` as ``GET`` without the body. ``routes``: the app's router (its
    routes are read again whenever their number changes, so routes added later count)."""

    def __init__(self, app: ASGIApp, routes: object) -> None:
        self.app = app
        self.router = routes
        self._table: tuple[int, RouteTable] | None = None

    def _route_table(self, routes: list[BaseRoute]) -> RouteTable:
        if self._table is None or self._table[0] != len(routes):
            self._table = (len(routes), route_table(routes))
        return self._table[1]

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        routes: list[BaseRoute] = self.router.routes  # type: ignore[attr-defined]
        allowed = allowed_methods(routes, scope, self._route_table(routes))
        if allowed is None or not allowed:  # routed as it is, or no such path (404 below)
            await self.app(scope, receive, send)
            return
        method = scope["method"]
        if method == "HEAD" and "GET" in allowed:
            await self.app({**scope, "method": "GET"}, receive, _without_body(send))
            return
        listed = ", ".join(sorted(allowed))
        doc = problem(
            405,
            f"{method} is not allowed on {scope['path']}; allowed: {listed}",
            slug="method-not-allowed",
            instance=scope["path"],
        )
        await problem_response(doc, {"Allow": listed})(scope, receive, send)


def _without_body(send: Send) -> Send:
    """A ``send`` that passes the response's start (status, headers) and ends the body at
    once: what a HEAD answer is. Later body messages of a long response are dropped."""
    done = False

    async def head_send(message: Message) -> None:
        nonlocal done
        if message["type"] == "http.response.body":
            if not done:
                done = True
                await send({"type": "http.response.body", "body": b"", "more_body": False})
            return
        await send(message)

    return head_send
