"""The FastAPI application: ``create_app(settings)``.

Nothing heavy happens at import or in ``create_app``: the lifespan opens the store, recovers
job records, starts the job workers and (when enabled) the zenoh bridge, and starts preloading
scenes on a background thread (by default the store's most recently updated ones, within the
count and memory limits; ``/readyz`` answers 503 until they are in). Other scenes load on first
use.

Every request passes :class:`RequestMiddleware` first: request id (``X-Request-ID``), the
access log line and the ``/metrics`` counters.
"""

from __future__ import annotations

import asyncio
import logging
import os
import threading
import time
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from functools import partial
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse, Response
from fastapi.routing import APIRoute
from pydantic.json_schema import models_json_schema
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

import topofield
from topofield.scan import Frame
from topofield.scene import DEFAULT_POOL
from topofield.store.scene_bundle import memory_estimate_bytes
from topofield_client.models import (
    Health,
    LocalizeRequest,
    Problem,
    Readiness,
    RegionQuery,
    RobotPose,
    RobotRegion,
    TopoMapNodeLink,
    TopoMapPublic,
    WireError,
)
from topofield_service.auth import AuthMiddleware
from topofield_service.dashboard import install_dashboard
from topofield_service.deps import COMPUTE_SECONDS, ReadAuth, ServiceState, StateDep
from topofield_service.events import EventHub
from topofield_service.jobs import JobManager
from topofield_service.live import LiveScenes
from topofield_service.logs import ACCESS_LOGGER, REQUEST_ID, request_id_from
from topofield_service.methods import MethodsMiddleware
from topofield_service.metrics import CONTENT_TYPE_LATEST, UNMATCHED, ServiceMetrics
from topofield_service.operations import Limits
from topofield_service.problems import (
    PROBLEM_RESPONSES,
    SERVER_PROBLEM_RESPONSES,
    hide_paths,
    install_problem_handlers,
    problem,
    problem_for,
    problem_response,
)
from topofield_service.registry import SceneRegistry, ServiceStore
from topofield_service.routers import (
    events,
    frames,
    graph,
    jobs,
    live,
    plan,
    queries,
    regions,
    scans,
    scenes,
    topomap,
)
from topofield_service.settings import Settings
from topofield_service.tasks import MapUpdates

__all__ = [
    "BodyLimitMiddleware",
    "RequestMiddleware",
    "ServerTimingMiddleware",
    "create_app",
    "operation_id",
]

log = logging.getLogger(__name__)
access_log = logging.getLogger(ACCESS_LOGGER)

_METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"})

JOBS_DIR = ".jobs"
"""Folder of the store holding the job records."""


class HTTPMiddleware:
    """Base of the service's pure-ASGI middlewares: other scopes (lifespan) pass through to the
    app; HTTP requests go to :meth:`handle`."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        await self.handle(scope, receive, send)

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        raise NotImplementedError


class ServerTimingMiddleware(HTTPMiddleware):
    """``Server-Timing: compute;dur=<ms>``: the time a request spent in the query workers."""

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        spent: list[float] = []
        COMPUTE_SECONDS.set(spent)

        async def timed_send(message: Message) -> None:
            if message["type"] == "http.response.start" and spent:
                value = f"compute;dur={sum(spent) * 1e3:.2f}".encode()
                message = {
                    **message,
                    "headers": [*message.get("headers", []), (b"server-timing", value)],
                }
            await send(message)

        await self.app(scope, receive, timed_send)


def _route_template(app: ASGIApp, scope: Scope) -> str:
    """The path template of the route that matched (``/v1/scenes/{scene_id}``): Starlette puts
    the route in the scope; else (older Starlette) match the app's routes again."""
    route = scope.get("route")
    if route is not None:
        return str(getattr(route, "path", UNMATCHED))
    for r in getattr(app, "routes", ()):
        match, _ = r.matches(scope)
        if match != Match.NONE:
            return str(getattr(r, "path", UNMATCHED))
    return UNMATCHED


class RequestMiddleware(HTTPMiddleware):
    """The outermost layer of every HTTP request:

    - the request id: the client's ``X-Request-ID`` when sane (1-128 visible ASCII characters),
      else a new one; set for the log lines of the request, echoed in the response;
    - one access log line (``topofield_service.access``, INFO) with method, path, status and
      duration;
    - the ``/metrics`` request counter and latency histogram, by route template;
    - an exception nothing handled becomes a 500 problem document here (with the request id),
      not a bare text error from the server.
    """

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics, routes: ASGIApp) -> None:
        super().__init__(app)
        self.metrics = metrics
        self.routes = routes

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        t0 = time.perf_counter()
        rid_in = None
        for name, value in scope.get("headers", ()):
            if name == b"x-request-id":
                rid_in = value
                break
        rid = request_id_from(rid_in)
        token = REQUEST_ID.set(rid)
        status = 500
        started = False

        async def send_with_id(message: Message) -> None:
            nonlocal status, started
            if message["type"] == "http.response.start":
                status = message["status"]
                started = True
                message = {
                    **message,
                    "headers": [*message.get("headers", []), (b"x-request-id", rid.encode())],
                }
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        except Exception as exc:
            if started:
                raise
            path = scope.get("path")
            await problem_response(problem_for(exc, path))(scope, receive, send_with_id)
        finally:
            seconds = time.perf_counter() - t0
            method = scope.get("method", "GET")
            method = method if method in _METHODS else "other"
            self.metrics.observe(method, _route_template(self.routes, scope), status, seconds)
            if access_log.isEnabledFor(logging.INFO):
                access_log.info(
                    '%s "%s %s" %d %.1f ms',
                    (scope.get("client") or ("-",))[0],
                    method,
                    scope.get("path"),
                    status,
                    seconds * 1e3,
                    extra={
                        "method": method,
                        "path": scope.get("path"),
                        "status": status,
                        "duration_ms": round(seconds * 1e3, 3),
                    },
                )
            REQUEST_ID.reset(token)


class BodyLimitMiddleware(HTTPMiddleware):
    """Refuse request bodies over ``max_bytes`` with 413: at once when Content-Length says so
    (the body is never read), else as soon as the streamed body passes the limit."""

    def __init__(
        self, app: ASGIApp, max_bytes: int, overrides: dict[str, int] | None = None
    ) -> None:
        super().__init__(app)
        self.max_bytes = max_bytes
        self.overrides = overrides or {}
        """Path -> its own limit (the scan upload route streams larger bodies to disk)."""

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        limit = self.overrides.get(scope.get("path", ""), self.max_bytes)
        length = None
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    length = int(value)
                except ValueError:
                    length = None
        if length is not None and length > limit:
            p = problem(
                413,
                f"request body is {length} bytes, more than {limit}",
                "too-large",
                scope.get("path"),
            )
            await problem_response(p, {"Connection": "close"})(scope, receive, send)
            return
        seen = 0

        async def limited() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise StarletteHTTPException(413, f"request body is more than {limit} bytes")
            return message

        await self.app(scope, limited, send)


def _start(settings: Settings) -> ServiceState:
    """Open the store, recover jobs, set up the registry (blocking)."""
    store = ServiceStore(settings.store_path)
    for leftover in store.recover():  # what a killed build, upload or write left
        log.warning("removed %s (left by an interrupted write)", leftover)
    registry = SceneRegistry(
        store,
        DEFAULT_POOL,
        device=settings.device,
        max_loaded=settings.max_loaded_scenes,
        memory_budget_bytes=int(settings.memory_budget_mb * 1024 * 1024),
    )
    jobs_ = JobManager(store.root / JOBS_DIR, settings.job_workers, settings.max_jobs_kept)
    updates = MapUpdates(settings, store, registry)
    limits = Limits(settings.max_points_per_request, settings.max_image_bytes)
    executor = ThreadPoolExecutor(settings.query_workers, thread_name_prefix="topofield-query")
    state = ServiceState(settings, store, registry, jobs_, updates, limits, executor)
    state.checks = {"store": "ok", "jobs": "ok"}
    hub = EventHub(settings.events_queue_size)
    registry.add_listener(hub.on_scene)
    jobs_.add_listener(hub.on_job)
    jobs_.add_progress_listener(hub.on_job)
    state.events = hub
    return state


def _recency(store: ServiceStore, scene_id: str) -> str:
    """When a scene was last written: its manifest's ``updated`` timestamp (ISO 8601, UTC),
    else its directory's mtime in the same form."""
    try:
        updated = store.open(scene_id).manifest.get("updated")
        if isinstance(updated, str):
            return updated
    except Exception:
        pass
    try:
        mtime = store.path(scene_id).stat().st_mtime
    except OSError:
        return ""
    return time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime(mtime))


def _estimate_bytes(store: ServiceStore, scene_id: str) -> int:
    """A scene's memory before loading it: the bytes of its field and index files."""
    try:
        return memory_estimate_bytes(store.open(scene_id).manifest)
    except Exception:
        return 0


def preload_order(state: ServiceState) -> list[str]:
    """The scenes to preload: ``preload_scenes`` (``*``: the store's, most recently updated
    first; ties by id) cut where the next one would pass ``max_loaded_scenes`` or the memory
    budget (judged by its file sizes)."""
    wanted = state.settings.preload_scenes
    if wanted == ["*"]:
        ids = sorted(state.store.list())
        ids.sort(key=lambda sid: _recency(state.store, sid), reverse=True)
    else:
        ids = list(dict.fromkeys(wanted))
    registry = state.registry
    out: list[str] = []
    total = 0
    for sid in ids[: registry.max_loaded]:
        size = _estimate_bytes(state.store, sid)
        if out and total + size > registry.memory_budget_bytes:
            break
        out.append(sid)
        total += size
    return out


def _preload(state: ServiceState, ids: list[str]) -> None:
    """Load the scenes ``ids`` (with their encoders), one at a time; the ``preload`` readiness
    check says which is loading."""
    t0 = time.perf_counter()
    for i, sid in enumerate(ids):
        state.checks["preload"] = f"loading scene {sid} ({i + 1}/{len(ids)})"
        try:
            state.registry.get(sid)
        except Exception as exc:
            state.checks["preload"] = f"cannot load {sid}: {exc}"
            log.error("preloading scene %s failed: %s", sid, exc)
            return
    state.checks["preload"] = "ok"
    log.info("preloaded %d scene(s) in %.1f s", len(ids), time.perf_counter() - t0)


def _submit_live_frames(
    state: ServiceState, scene_id: str, frames: list[Frame], labels: dict[int, str]
) -> None:
    """Frames the ROS 2 node took from a robot's camera, handled as ``POST .../frames``
    handles them: a live scene takes them into its training; any other scene queues them as a
    map update job (refused while the scene builds)."""
    import dataclasses

    from topofield_service.problems import BusyError

    worker = state.live.get(scene_id) if state.live is not None else None
    if worker is not None:
        worker.add(frames, labels)
        return
    scene = state.registry.get(scene_id)
    first = state.updates.reserve_frame_indices(scene, len(frames))
    frames = [
        dataclasses.replace(f, index=first + i, name=f"{first + i:06d}")
        for i, f in enumerate(frames)
    ]

    def check() -> None:
        build = state.jobs.active_for(scene_id, "build")
        if build is not None:
            raise BusyError(f"scene {scene_id} is being built (job {build.id})", job=build.id)

    state.jobs.submit(
        "update",
        scene_id,
        partial(state.updates.run, scene_id=scene_id, frames=frames, labels=labels),
        check=check,
    )


def _start_live_scene(state: ServiceState, scene_id: str) -> None:
    """A live scene that a robot's first ROS 2 frames start (``ros2_live_start``): created as
    ``POST /v1/scenes`` with ``live`` creates it, with the settings' ``ros2_live`` (409 when
    a job runs on the id, the scene exists, or ``max_live_scenes`` train already)."""
    from topofield_service.problems import BusyError, ServiceError
    from topofield_service.routers.regions import layout_of
    from topofield_service.tasks import SCANS_DIR

    assert state.live is not None
    if scene_id == SCANS_DIR:
        raise ServiceError(f"scene id {SCANS_DIR!r} is reserved", status=422, slug="invalid-input")
    body = state.settings.ros2_live
    active = state.jobs.active_for(scene_id)
    if active is not None:
        raise BusyError(
            f"scene {scene_id} is busy: job {active.id} ({active.kind}) is {active.state}",
            job=active.id,
        )
    regions = layout_of(body.regions) if body.regions is not None else None
    state.live.create(scene_id, body, regions)
    log.info("live scene %s started by ROS 2 frames", scene_id)


def _live_scene_ids(state: ServiceState) -> list[str]:
    """The ids of the live scenes (those without a bundle yet too)."""
    return state.live.ids() if state.live is not None else []


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Start the service's parts; stop them on shutdown."""
    settings: Settings = app.state.settings
    if settings.freeze_heap:  # before anything loads, builds or trains (heap.py says why)
        from topofield_service.heap import freeze_libraries

        await run_in_threadpool(freeze_libraries)
    state = await run_in_threadpool(_start, settings)
    assert state.events is not None
    state.events.bind(asyncio.get_running_loop())
    # made before the transports (ROS 2 frames reach live scenes), resumed after them
    state.live = LiveScenes(settings, state.store, state.registry, lambda: state.busy)
    state.busy_shared = state.live.queries_shared  # the trainer processes read it
    if settings.zenoh_enabled:
        from topofield_service.zenoh_bridge import ZenohBridge

        bridge = ZenohBridge(settings, state.store, state.registry, state.limits, state.executor)
        state.checks["zenoh"] = "starting"
        await run_in_threadpool(bridge.start)
        bridge.robot_listeners.append(state.events.on_robot)
        state.bridge = bridge
        state.checks["zenoh"] = "ok"
    if settings.ros2_enabled:
        from topofield_service.ros2 import Ros2Bridge

        ros2 = Ros2Bridge(
            settings,
            state.store,
            state.registry,
            state.executor,
            session=state.bridge.session if state.bridge is not None else None,
            submit_frames=partial(_submit_live_frames, state),
            live_ids=partial(_live_scene_ids, state),
            start_live=partial(_start_live_scene, state) if settings.ros2_live_start else None,
        )
        state.checks["ros2"] = "starting"
        await run_in_threadpool(ros2.start)
        state.ros2 = ros2
        state.checks["ros2"] = "ok"
    if not settings.loopback and settings.api_token is None:
        log.warning(
            "serving on %s without an API token (allow_open_mutations): anyone who reaches "
            "the port can build, update and delete scenes",
            settings.host,
        )
    if settings.preload_scenes:
        ids = await run_in_threadpool(preload_order, state)
        if settings.preload_scenes == ["*"] and len(ids) < len(state.store.list()):
            log.info(
                "preloading %d of the store's scenes (max_loaded_scenes / memory budget); "
                "the others load on first use",
                len(ids),
            )
        state.checks["preload"] = f"{len(ids)} scene(s) to load" if ids else "ok"
        if ids:
            threading.Thread(
                target=_preload, args=(state, ids), name="topofield-preload", daemon=True
            ).start()
    await run_in_threadpool(state.live.resume_all)
    app.state.topofield = state
    log.info("TopoField service ready: store %s", state.store.root)
    try:
        if app.state.mcp is not None:  # the MCP endpoint's session manager (mcp_http_enabled)
            from topofield_service.mcp_http import mcp_lifespan

            async with mcp_lifespan(app.state.mcp):
                yield
        else:
            yield
    finally:
        app.state.topofield = None
        if state.live is not None:
            await run_in_threadpool(state.live.close)
        state.jobs.shutdown(wait=False)
        if state.ros2 is not None:
            await run_in_threadpool(state.ros2.close)
        if state.bridge is not None:
            await run_in_threadpool(state.bridge.close)
        state.executor.shutdown(wait=False, cancel_futures=True)


def _extra_schemas() -> dict[str, Any]:
    """Schemas the routes reference without a body model of their own (problem documents, the
    JSON localize body, the map's two formats, the zenoh payloads)."""
    models = (Problem, WireError, LocalizeRequest, RegionQuery, TopoMapPublic, TopoMapNodeLink)
    _, defs = models_json_schema(
        [(m, "validation") for m in (*models, RobotPose, RobotRegion)],
        ref_template="#/components/schemas/{model}",
    )
    out: dict[str, Any] = defs.get("$defs", {})
    return out


def operation_id(route: APIRoute) -> str:
    """The route's OpenAPI ``operationId``: its handler's name in lower camel case
    (``plan_route`` -> ``planRoute``), stable and readable for generated clients. Handler
    names are unique across the app (``create_app`` checks)."""
    head, *rest = route.name.split("_")
    return head + "".join(w[:1].upper() + w[1:] for w in rest)


def _check_operation_ids(app: FastAPI) -> None:
    seen: dict[str, str] = {}
    for route in app.routes:
        if isinstance(route, APIRoute) and route.include_in_schema:
            oid = operation_id(route)
            if oid in seen and seen[oid] != route.path:
                raise RuntimeError(f"operationId {oid} of {route.path} is {seen[oid]}'s too")
            seen[oid] = route.path


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service as an ASGI app (``uvicorn.run(create_app(settings))``)."""
    settings = settings or Settings()
    hide_paths(store=settings.store_path)  # problem details name no server folder
    app = FastAPI(
        title="TopoField",
        version=topofield.__version__,
        summary="Topo-Field neural fields and topometric maps, as a service",
        description=(
            "Position inference, text/image localization, the topometric map, path planning "
            "and map updates for scenes built from posed RGB-D scans. The same queries are "
            "served on zenoh under `topofield/<scene>/...`. Errors are "
            "`application/problem+json`. World frame: metres, z up, x east, y north."
        ),
        lifespan=lifespan,
        docs_url=None,  # /docs and /redoc are served with local assets (dashboard.py)
        redoc_url=None,
        generate_unique_id_function=operation_id,
    )
    app.state.settings = settings
    app.state.topofield = None
    metrics = ServiceMetrics(lambda: app.state.topofield)
    app.state.metrics = metrics
    install_problem_handlers(app)
    _add_middlewares(app, settings, metrics)
    _include_routers(app, settings)
    _add_health_routes(app, metrics)
    app.openapi = partial(_openapi, app)  # type: ignore[method-assign]
    _check_operation_ids(app)
    return app


def _add_middlewares(app: FastAPI, settings: Settings, metrics: ServiceMetrics) -> None:
    """The middleware stack, innermost first: body limit, Server-Timing, methods (405 with
    every ``Allow``; HEAD), the token (before the body is read, before a 413), CORS (when
    configured), request id + access log + metrics (outermost)."""
    app.add_middleware(
        BodyLimitMiddleware,
        max_bytes=settings.max_body_bytes,
        overrides={"/v1/scans": settings.max_upload_bytes},
    )
    app.add_middleware(ServerTimingMiddleware)
    app.add_middleware(MethodsMiddleware, routes=app.router)  # 405 with every Allow; HEAD
    # outermost: the token before the body is read (and before a 413)
    app.add_middleware(AuthMiddleware, settings=settings, routes=app.router)
    if settings.cors_allow_origins:  # off unless configured
        from starlette.middleware.cors import CORSMiddleware

        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_allow_origins,
            allow_methods=["GET", "HEAD", "POST", "PUT", "DELETE", "OPTIONS"],
            allow_headers=[
                "Authorization",
                "Content-Type",
                "If-None-Match",
                "Last-Event-ID",
                "X-Request-ID",
            ],
            expose_headers=["ETag", "Location", "Server-Timing", "X-Request-ID"],
            max_age=600,
        )
    app.add_middleware(RequestMiddleware, metrics=metrics, routes=app.router)  # outermost


def _include_routers(app: FastAPI, settings: Settings) -> None:
    """The API's routers, the dashboard and (``mcp_http_enabled``) the MCP endpoint."""
    for module in (scenes, jobs, queries, graph, topomap, plan, frames, live):
        app.include_router(module.router)
    app.include_router(scans.router)
    app.include_router(events.router)
    app.include_router(regions.router)
    queries.install_region_fast_routes(app)  # before the documented region routes
    install_dashboard(app)
    app.state.mcp = None
    if settings.mcp_http_enabled:
        from starlette.routing import Route

        from topofield_service.mcp_http import MCP_PATH, McpEndpoint, build_service_mcp

        app.state.mcp = build_service_mcp(lambda: app.state.topofield, settings)
        app.router.routes.append(
            Route(MCP_PATH, McpEndpoint(app.state.mcp, settings), include_in_schema=False)
        )


def _add_health_routes(app: FastAPI, metrics: ServiceMetrics) -> None:
    """``/healthz``, ``/readyz`` and ``/metrics``."""

    @app.get("/healthz", tags=["health"], responses=SERVER_PROBLEM_RESPONSES)
    async def read_health() -> Health:
        """Liveness: the process answers."""
        return Health(version=topofield.__version__)

    @app.get(
        "/readyz",
        tags=["health"],
        response_model=Readiness,
        responses={
            **SERVER_PROBLEM_RESPONSES,
            503: {
                "description": "Not ready (checks say why; a problem document before the "
                "service started)",
                "content": {
                    "application/json": {"schema": {"$ref": "#/components/schemas/Readiness"}},
                    "application/problem+json": {
                        "schema": {"$ref": "#/components/schemas/Problem"}
                    },
                },
            },
        },
    )
    async def read_readiness(state: StateDep) -> JSONResponse:
        """Readiness: store open, job workers up, zenoh and the ROS 2 node open (when enabled),
        preloads done."""
        checks = dict(state.checks)
        if state.bridge is not None and not state.bridge.is_open:
            checks["zenoh"] = "session closed"
        if state.ros2 is not None and not state.ros2.is_open:
            checks["ros2"] = "session closed"
        if not os.access(state.store.root, os.W_OK):
            checks["store"] = f"{state.store.root} is not writable"
        ready = all(v == "ok" for v in checks.values())
        body = Readiness(ready=ready, checks=checks)
        return JSONResponse(body.model_dump(mode="json"), status_code=200 if ready else 503)

    @app.get(
        "/metrics",
        tags=["health"],
        dependencies=[ReadAuth],
        response_class=Response,
        responses={
            **SERVER_PROBLEM_RESPONSES,
            200: {
                "description": "The Prometheus text exposition format",
                "content": {CONTENT_TYPE_LATEST.split(";")[0]: {"schema": {"type": "string"}}},
            },
            401: PROBLEM_RESPONSES[401],
        },
    )
    async def read_metrics() -> Response:
        """Metrics for Prometheus: requests by route template and status, their latency,
        loaded scenes and their memory, process memory, job states, zenoh queries."""
        return Response(metrics.render(), media_type=CONTENT_TYPE_LATEST)


def _openapi(app: FastAPI) -> dict[str, Any]:
    """The OpenAPI document (made once): the routes' plus the schemas they reference without a
    body model of their own (:func:`_extra_schemas`)."""
    schema: dict[str, Any] | None = app.openapi_schema
    if schema is None:
        schema = get_openapi(
            title=app.title,
            version=app.version,
            summary=app.summary,
            description=app.description,
            routes=app.routes,
        )
        comps = schema.setdefault("components", {}).setdefault("schemas", {})
        for name, s in _extra_schemas().items():
            comps.setdefault(name, s)
        app.openapi_schema = schema
    return schema
