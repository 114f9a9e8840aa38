"""``/v1/scenes``: list, read, create (a build job) and delete scenes."""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Request, Response, status
from starlette.concurrency import run_in_threadpool

from topofield.errors import SceneNotFoundError
from topofield.scan.formats import FORMATS
from topofield.store import SceneBundle, read_manifest
from topofield_client.models import (
    JobPublic,
    LiveScenePublic,
    SceneCreate,
    ScenePublic,
    ScenesPublic,
)
from topofield_service.deps import ReadAuth, SceneIdPath, ServiceState, StateDep, WriteAuth
from topofield_service.etags import NOT_MODIFIED, cached_response
from topofield_service.problems import PROBLEM_RESPONSES, BusyError, ServiceError
from topofield_service.tasks import SCANS_DIR, build_task

__all__ = ["router", "scene_public"]

router = APIRouter(prefix="/v1/scenes", tags=["scenes"], responses=PROBLEM_RESPONSES)


def scene_public(
    state: ServiceState, bundle: SceneBundle, with_metrics: bool = True
) -> ScenePublic:
    """The manifest summary of a bundle, with whether it is loaded and busy."""
    m = read_manifest(bundle)
    loaded = state.registry.loaded()
    active = state.jobs.active_for(bundle.scene_id)
    metrics: dict[str, Any] = dict(m.metrics) if with_metrics else {}
    if isinstance(metrics.get("evaluation"), dict):
        metrics["evaluation"] = {
            k: v for k, v in metrics["evaluation"].items() if k != "text_results"
        }
    return ScenePublic(
        scene_id=bundle.scene_id,
        mode=m.mode,
        preset=m.preset,
        revision=m.revision,
        created=m.created,
        updated=m.updated,
        size_bytes=bundle.size_bytes,
        encoders=m.encoders,
        metrics=metrics,
        region_labels=m.region_labels,
        object_labels=m.object_labels,
        build_seconds=m.build_seconds,
        loaded=bundle.scene_id in loaded,
        memory_bytes=loaded.get(bundle.scene_id),
        active_job=active.id if active else None,
    )


def _list(state: ServiceState) -> ScenesPublic:
    scenes = []
    for sid in state.store.list():
        try:
            scenes.append(scene_public(state, state.store.open(sid), with_metrics=False))
        except SceneNotFoundError:  # deleted meanwhile
            continue
    return ScenesPublic(scenes=scenes, count=len(scenes))


@router.get("", dependencies=[ReadAuth], response_model=ScenesPublic, responses=NOT_MODIFIED)
async def list_scenes(state: StateDep, request: Request) -> Response:
    """Every scene in the store (without metrics; read one scene for those). Carries an
    ``ETag`` (``If-None-Match`` -> 304)."""
    body = await run_in_threadpool(_list, state)
    return cached_response(request, body.model_dump_json().encode(), "application/json")


@router.get(
    "/{scene_id}", dependencies=[ReadAuth], response_model=ScenePublic, responses=NOT_MODIFIED
)
async def read_scene(scene_id: SceneIdPath, state: StateDep, request: Request) -> Response:
    """One scene: mode, encoders, metrics, revision, timestamps, size, whether it is loaded.
    Carries an ``ETag`` (``If-None-Match`` -> 304; it changes with any of these)."""
    scene = state.registry.peek(scene_id)
    bundle = (
        scene.bundle if scene is not None else await run_in_threadpool(state.store.open, scene_id)
    )
    body = scene_public(state, bundle).model_dump_json().encode()
    return cached_response(request, body, "application/json")


def _scan_path(state: ServiceState, raw: str) -> Path:
    root = state.settings.effective_scan_root
    try:
        path = Path(raw)
        if not path.is_absolute():
            path = root / path
        path = path.resolve()  # follows symlinks: one pointing outside the root is outside
        inside = path.is_relative_to(root)
        is_dir = inside and path.is_dir()
    except ValueError:  # NUL bytes (the schema's pattern says so; no server paths echoed)
        raise ServiceError(
            f"scan path {raw!r} is not a usable path", status=422, slug="invalid-input"
        ) from None
    except OSError:  # a name too long, ...: no scan can be there (as below, 404)
        raise ServiceError(
            f"no scan directory at scan path {raw[:200]!r}", status=404, slug="scan-not-found"
        ) from None
    if not inside:
        raise ServiceError(
            f"scan path {raw!r} is outside the allowed scan root {root}",
            status=403,
            slug="scan-path-forbidden",
        )
    if not is_dir:  # well formed, but there is no such scan: 404, like an unknown scan_id
        raise ServiceError(
            f"no scan directory at scan path {raw[:200]!r}", status=404, slug="scan-not-found"
        )
    return path


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    dependencies=[WriteAuth],
    responses={
        202: {"description": "The build job, queued"},
        201: {"description": "The live scene, created", "model": LiveScenePublic},
    },
)
async def create_scene(
    body: SceneCreate, state: StateDep, response: Response
) -> JobPublic | LiveScenePublic:
    """Build a scene from a scan on the server (inside the allowed scan root) or a synthetic
    spec, as a job (202). 409 when the scene exists (without ``replace``) or a job runs on it.
    With ``live``: a live scene with no frames, trained from the frames sent to it (201; see
    ``POST .../frames`` and ``POST .../finish``)."""
    if body.scene_id == SCANS_DIR:
        raise ServiceError(f"scene id {SCANS_DIR!r} is reserved", status=422, slug="invalid-input")
    if body.live is not None:
        return await _create_live(body, state, response)
    scan_path = _scan_path(state, body.scan_path) if body.scan_path is not None else None
    if body.scan_id is not None:  # an uploaded scan (POST /v1/scans)
        from topofield_service.routers.scans import uploads_of

        uploads = uploads_of(state.store.root, state.settings)
        await run_in_threadpool(uploads.record, body.scan_id)  # 404 when unknown
        scan_path = uploads.path(body.scan_id)
    if body.build.scan_format != "auto" and body.build.scan_format not in FORMATS:
        raise ServiceError(
            f"unknown scan format {body.build.scan_format!r}; known: auto, {', '.join(sorted(FORMATS))}",
            status=422,
            slug="invalid-input",
        )
    store = state.store

    def check() -> None:
        active = state.jobs.active_for(body.scene_id)
        if active is not None:
            raise BusyError(
                f"scene {body.scene_id} is busy: job {active.id} ({active.kind}) is {active.state}",
                job=active.id,
            )
        if not body.replace and store.exists(body.scene_id):
            raise BusyError(
                f"scene {body.scene_id} exists; send replace: true to rebuild it",
                slug="exists",
            )

    job = state.jobs.submit(
        "build",
        body.scene_id,
        partial(
            build_task,
            scene_id=body.scene_id,
            scan_path=scan_path,
            synthetic=body.synthetic,
            options=body.build,
            settings=state.settings,
            store=store,
            registry=state.registry,
        ),
        check=check,
    )
    response.headers["Location"] = f"/v1/jobs/{job.id}"
    return job.public()


async def _create_live(body: SceneCreate, state: StateDep, response: Response) -> LiveScenePublic:
    from topofield_service.routers.live import live_scenes
    from topofield_service.routers.regions import layout_of

    assert body.live is not None
    scenes = live_scenes(state)
    regions = layout_of(body.live.regions) if body.live.regions is not None else None
    active = state.jobs.active_for(body.scene_id)
    if active is not None:
        raise BusyError(
            f"scene {body.scene_id} is busy: job {active.id} ({active.kind}) is {active.state}",
            job=active.id,
        )
    worker = await run_in_threadpool(scenes.create, body.scene_id, body.live, regions)
    response.status_code = status.HTTP_201_CREATED
    response.headers["Location"] = f"/v1/scenes/{body.scene_id}/live"
    return worker.public()


@router.delete(
    "/{scene_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    dependencies=[WriteAuth],
    response_class=Response,
)
async def delete_scene(scene_id: SceneIdPath, state: StateDep) -> Response:
    """Delete a scene's bundle (409 while a job builds or updates it)."""

    def delete() -> None:
        with state.jobs.lock:  # no job can start on the scene meanwhile
            active = state.jobs.active_for(scene_id)
            if active is not None:
                raise BusyError(
                    f"scene {scene_id} is busy: job {active.id} ({active.kind}) is {active.state}",
                    job=active.id,
                )
            # a live scene stops training first (it may have no bundle yet)
            was_live = state.live is not None and state.live.discard(scene_id)
            if was_live and not state.store.exists(scene_id):
                return
            state.store.delete(scene_id)

    await run_in_threadpool(delete)
    state.registry.unload(scene_id)
    state.updates.forget(scene_id)
    state.registry.notify("deleted", scene_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
