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

from collections.abc import Iterator

from starlette.routing import BaseRoute, Match, Route
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from topofield_service.problems import problem, problem_response

__all__ = ["MethodsMiddleware", "allowed_methods"]


def allowed_methods(routes: list[BaseRoute], scope: Scope) -> set[str] | None:
    """The methods the routes offer for the path of ``scope`` (``HEAD`` wherever ``GET`` is),
    or None when a route takes the request as it is (or serves any method: a mount)."""
    methods: set[str] = set()
    for route in _leaves(routes):
        match, _ = route.matches(scope)
        if match == Match.FULL:
            return None
        if match == Match.PARTIAL and isinstance(route, Route) and route.methods:
            methods |= route.methods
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
    ``routes`` list is read per request, so routes added later count)."""

    def __init__(self, app: ASGIApp, routes: object) -> None:
        self.app = app
        self.router = routes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        routes: list[BaseRoute] = self.router.routes  # type: ignore[attr-defined]
        allowed = allowed_methods(routes, scope)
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
