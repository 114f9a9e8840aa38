"""The FastAPI application: ``create_app(settings)``.

Nothing heavy happens at import or in ``create_app``: the lifespan opens the store, recovers
job records, starts the job workers and (when enabled) the zenoh bridge, and preloads the
scenes it is told to. Scenes otherwise load on first use.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse
from pydantic.json_schema import models_json_schema
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

import topofield
from topofield.scene import DEFAULT_POOL
from topofield_client.models import (
    Health,
    LocalizeRequest,
    Problem,
    Readiness,
    RobotPose,
    RobotRegion,
    TopoMapNodeLink,
    TopoMapPublic,
    WireError,
)
from topofield_service.deps import COMPUTE_SECONDS, ServiceState, StateDep
from topofield_service.jobs import JobManager
from topofield_service.operations import Limits
from topofield_service.problems import install_problem_handlers, problem, problem_response
from topofield_service.registry import SceneRegistry, ServiceStore
from topofield_service.routers import frames, jobs, plan, queries, scenes, topomap
from topofield_service.settings import Settings
from topofield_service.tasks import MapUpdates

__all__ = ["BodyLimitMiddleware", "ServerTimingMiddleware", "create_app"]

log = logging.getLogger(__name__)

JOBS_DIR = ".jobs"
"""Folder of the store holding the job records."""


class ServerTimingMiddleware:
    """``Server-Timing: compute;dur=<ms>``: the time a request spent in the query workers."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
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


class BodyLimitMiddleware:
    """Refuse request bodies over ``max_bytes`` with 413: at once when Content-Length says so
    (the body is never read), else as soon as the streamed body passes the limit."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = None
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    length = int(value)
                except ValueError:
                    length = None
        limit = self.max_bytes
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
    return state


def _preload(state: ServiceState) -> None:
    wanted = state.settings.preload_scenes
    ids = state.store.list() if wanted == ["*"] else list(wanted)
    for i, sid in enumerate(ids):
        state.checks["preload"] = f"loading {sid} ({i + 1}/{len(ids)})"
        try:
            state.registry.get(sid)
        except Exception as exc:
            state.checks["preload"] = f"cannot load {sid}: {exc}"
            log.error("preloading scene %s failed: %s", sid, exc)
            return
    state.checks["preload"] = "ok"


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Start the service's parts; stop them on shutdown."""
    settings: Settings = app.state.settings
    state = await run_in_threadpool(_start, settings)
    if settings.zenoh_enabled:
        from topofield_service.zenoh_bridge import ZenohBridge

        bridge = ZenohBridge(settings, state.store, state.registry, state.limits, state.executor)
        state.checks["zenoh"] = "starting"
        await run_in_threadpool(bridge.start)
        state.bridge = bridge
        state.checks["zenoh"] = "ok"
    if settings.preload_scenes:
        state.checks["preload"] = "pending"
        threading.Thread(
            target=_preload, args=(state,), name="topofield-preload", daemon=True
        ).start()
    app.state.topofield = state
    log.info("TopoField service ready: store %s", state.store.root)
    try:
        yield
    finally:
        app.state.topofield = None
        state.jobs.shutdown(wait=False)
        if state.bridge is not None:
            await run_in_threadpool(state.bridge.close)  # type: ignore[attr-defined]
        state.executor.shutdown(wait=False, cancel_futures=True)


def _extra_schemas() -> dict[str, Any]:
    """Schemas the routes reference without a body model of their own (problem documents, the
    JSON localize body, the map's two formats, the zenoh payloads)."""
    models = (Problem, WireError, LocalizeRequest, TopoMapPublic, TopoMapNodeLink)
    _, defs = models_json_schema(
        [(m, "validation") for m in (*models, RobotPose, RobotRegion)],
        ref_template="#/components/schemas/{model}",
    )
    return defs.get("$defs", {})


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service as an ASGI app (``uvicorn.run(create_app(settings))``)."""
    settings = settings or Settings()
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
    )
    app.state.settings = settings
    app.state.topofield = None
    install_problem_handlers(app)
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(ServerTimingMiddleware)
    for module in (scenes, jobs, queries, topomap, plan, frames):
        app.include_router(module.router)

    @app.get("/healthz", tags=["health"])
    async def read_health() -> Health:
        """Liveness: the process answers."""
        return Health(version=topofield.__version__)

    @app.get(
        "/readyz",
        tags=["health"],
        response_model=Readiness,
        responses={503: {"model": Readiness, "description": "Not ready (checks say why)"}},
    )
    async def read_readiness(state: StateDep) -> JSONResponse:
        """Readiness: store open, job workers up, zenoh open (when enabled), preloads done."""
        checks = dict(state.checks)
        if state.bridge is not None and not state.bridge.is_open:  # type: ignore[attr-defined]
            checks["zenoh"] = "session closed"
        if not os.access(state.store.root, os.W_OK):
            checks["store"] = f"{state.store.root} is not writable"
        ready = all(v == "ok" for v in checks.values())
        body = Readiness(ready=ready, checks=checks)
        return JSONResponse(body.model_dump(mode="json"), status_code=200 if ready else 503)

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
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
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app
