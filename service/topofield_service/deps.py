"""Dependencies of the routers, as ``Annotated`` aliases: ``SettingsDep``, ``StateDep``,
``SceneDep``, and the token checks ``WriteAuth`` / ``ReadAuth``."""

from __future__ import annotations

import asyncio
import contextvars
import hmac
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Any, TypeVar, cast

from fastapi import Depends, Path, Request, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel
from starlette.types import Scope

from topofield.scene import Scene
from topofield_client.models import SCENE_ID_PATTERN
from topofield_service.events import EventHub
from topofield_service.jobs import JobManager
from topofield_service.operations import Limits
from topofield_service.problems import ServiceError
from topofield_service.registry import SceneRegistry, ServiceStore
from topofield_service.settings import Settings
from topofield_service.tasks import MapUpdates

if TYPE_CHECKING:  # the transports import this module; only their types are needed here
    from topofield_service.live import LiveScenes
    from topofield_service.ros2 import Ros2Bridge
    from topofield_service.zenoh_bridge import ZenohBridge

__all__ = [
    "COMPUTE_SECONDS",
    "TOKEN_CHECKED",
    "bearer_token",
    "token_error",
    "ReadAuth",
    "SceneDep",
    "SceneIdPath",
    "ServiceState",
    "SettingsDep",
    "StateDep",
    "WriteAuth",
    "get_scene",
    "get_settings",
    "get_state",
]


T = TypeVar("T")

COMPUTE_SECONDS: contextvars.ContextVar[list[float] | None] = contextvars.ContextVar(
    "topofield_compute_seconds", default=None
)
"""Seconds the current request spent in query workers (the ``Server-Timing`` header)."""


def json_bytes_response(data: bytes) -> Response:
    """JSON already serialised (by orjson from arrays, say) as the response."""
    return Response(data, media_type="application/json")


def _as_json(fn: Callable[..., BaseModel], *args: object) -> Response:
    """``fn(*args)`` (a pydantic model) serialised where it was computed, as JSON."""
    return Response(fn(*args).model_dump_json(by_alias=True), media_type="application/json")


def _timed(fn: Callable[..., T], args: tuple[object, ...], sink: list[float] | None) -> T:
    t0 = time.perf_counter()
    try:
        return fn(*args)
    finally:
        if sink is not None:
            sink.append(time.perf_counter() - t0)


@dataclass
class ServiceState:
    """What the lifespan builds and the routes use."""

    settings: Settings
    store: ServiceStore
    registry: SceneRegistry
    jobs: JobManager
    updates: MapUpdates
    limits: Limits
    executor: ThreadPoolExecutor
    """Worker threads of the queries (HTTP and zenoh alike); loads and jobs run elsewhere."""
    bridge: ZenohBridge | None = None
    """The :class:`~topofield_service.zenoh_bridge.ZenohBridge` when zenoh is enabled."""
    ros2: Ros2Bridge | None = None
    """The :class:`~topofield_service.ros2.Ros2Bridge` when ``ros2_enabled``."""
    checks: dict[str, str] = field(default_factory=dict)
    """Readiness checks: name -> ``ok`` or what is wrong."""
    events: EventHub | None = None
    """The dashboards' event streams (``GET /v1/scenes/{id}/events``)."""
    live: LiveScenes | None = None
    """The live scenes (:mod:`topofield_service.live`), once the lifespan started."""

    busy: int = 0
    """Queries running on the worker threads now (read and written on the event loop only)."""
    busy_shared: Any = None
    """``busy`` mirrored into a shared integer (``multiprocessing.RawValue``) that the live
    scenes' trainer processes read (None: not mirrored)."""

    async def run(self, fn: Callable[..., T], *args: object) -> T:
        """``fn(*args)`` on a query worker thread, awaited (the event loop stays free); the
        time it takes goes into the response's ``Server-Timing: compute;dur=<ms>``."""
        sink = COMPUTE_SECONDS.get()
        # the request's context (its request id for the log lines) goes along: a plain
        # executor.submit would run fn without the caller's context variables
        ctx = contextvars.copy_context()
        self.busy += 1
        shared = self.busy_shared
        if shared is not None:
            shared.value = self.busy
        try:
            return await asyncio.wrap_future(self.executor.submit(ctx.run, _timed, fn, args, sink))
        finally:
            self.busy -= 1
            if shared is not None:
                shared.value = self.busy

    async def run_small(self, fn: Callable[..., T], *args: object) -> T:
        """As :meth:`run` for a small query (a robot's point, a thousand points: at most ~2 ms
        of work): run on the event loop itself when no other query is running, saving the hop
        to a worker thread and back (two thread wake-ups: ~0.2 ms on an idle machine, a
        scheduler time slice each on a busy one); else as :meth:`run`, so that queries never
        run beside the workers' beyond their number."""
        if self.busy:
            return await self.run(fn, *args)
        return _timed(fn, args, COMPUTE_SECONDS.get())

    async def run_json(self, fn: Callable[..., BaseModel], *args: object) -> Response:
        """As :meth:`run`, for an ``fn`` that returns the route's response model: it is
        serialised on the worker thread and returned as is (the route declares
        ``response_model`` for the schema; FastAPI does not validate the model it built a
        second time on the event loop)."""
        return await self.run(_as_json, fn, *args)


async def get_settings(request: Request) -> Settings:
    """The app's settings (``async``: FastAPI would run a plain function on a thread)."""
    return cast(Settings, request.app.state.settings)  # Starlette's State is untyped


SettingsDep = Annotated[Settings, Depends(get_settings)]


async def get_state(request: Request) -> ServiceState:
    """The running service's state (503 before the lifespan started it)."""
    state = getattr(request.app.state, "topofield", None)
    if state is None:
        raise ServiceError("the service is not started", status=503, slug="not-started")
    return cast(ServiceState, state)  # Starlette's State is untyped


StateDep = Annotated[ServiceState, Depends(get_state)]

SceneIdPath = Annotated[
    str, Path(pattern=SCENE_ID_PATTERN, description="Scene id", examples=["apartment"])
]


async def get_scene(scene_id: SceneIdPath, request: Request) -> Scene:
    """The scene of the path, loaded (off the event loop) if needed; 404 when unknown.
    (The state is read here directly: each dependency FastAPI solves costs every request.)"""
    state = await get_state(request)
    return await state.registry.aget(scene_id)


SceneDep = Annotated[Scene, Depends(get_scene)]

_bearer = HTTPBearer(auto_error=False, description="The service's API token (when it has one)")


TOKEN_CHECKED = "topofield.token_checked"
"""ASGI scope key: the bearer token :class:`~topofield_service.auth.AuthMiddleware` found valid
(the token checks below then take its word instead of comparing again)."""


def bearer_token(authorization: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header value (RFC 6750 §2.1; the
    scheme is case-insensitive), None for no header or another scheme."""
    if not authorization:
        return None
    scheme, _, token = authorization.partition(" ")
    if scheme.lower() != "bearer":
        return None
    return token.strip() or None


def token_error(settings: Settings, token: str | None) -> ServiceError | None:
    """Bearer token auth as RFC 6750 §3 has it (None: the request may pass): no credentials
    -> 401 with a bare ``WWW-Authenticate: Bearer`` challenge (§3.1: no error code when the
    request lacks authentication); a wrong token -> 401 with ``error="invalid_token"``."""
    if settings.api_token is None:
        return None
    if not token:
        return ServiceError(
            "this route needs the API token: send 'Authorization: Bearer <token>'",
            status=401,
            slug="unauthorized",
            headers={"WWW-Authenticate": "Bearer"},
        )
    expected = settings.api_token.get_secret_value().encode()
    if not hmac.compare_digest(token.encode(), expected):
        return ServiceError(
            "the API token is not valid",
            status=401,
            slug="invalid-token",
            headers={"WWW-Authenticate": 'Bearer error="invalid_token"'},
        )
    return None


def _check_token(settings: Settings, token: str | None, scope: Scope | None = None) -> None:
    """Raise :func:`token_error`'s 401, if any (none when the middleware found this very token
    valid in the request's ``scope``)."""
    if scope is not None and token is not None and scope.get(TOKEN_CHECKED) == token:
        return
    error = token_error(settings, token)
    if error is not None:
        raise error


async def require_write_token(
    request: Request,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Mutating routes: the token when one is set (documented as bearer auth through
    ``creds``; the header is read as :class:`~topofield_service.auth.AuthMiddleware` reads it,
    which already refused a request without it before its body was read)."""
    settings: Settings = request.app.state.settings
    _check_token(settings, bearer_token(request.headers.get("authorization")), request.scope)


async def require_read_token(request: Request) -> None:
    """Reads and queries: the token when one is set and ``protect_reads`` is on (read from the
    header directly, so the schema does not mark reads as needing auth: by default they
    do not)."""
    settings: Settings = request.app.state.settings
    if settings.protect_reads:
        _check_token(settings, bearer_token(request.headers.get("authorization")), request.scope)


WriteAuth = Depends(require_write_token)
ReadAuth = Depends(require_read_token)
