"""``/v1/scenes/{id}/regions.json``: a scene's region layout — read it, save an edited one and
rebuild the scene with it (a build job)."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from functools import partial
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Query, Request, Response, status
from starlette.concurrency import run_in_threadpool

from topofield.scan.regions import Region, RegionLayout, polygon_problems
from topofield.store import read_manifest, read_regions, write_regions
from topofield_client.models import RegionLayoutPublic, RegionLayoutUpdate, RegionsSaved
from topofield_service.deps import ReadAuth, SceneIdPath, StateDep, WriteAuth
from topofield_service.etags import NOT_MODIFIED, cached_response
from topofield_service.problems import (
    PROBLEM_RESPONSES,
    BusyError,
    NotFoundError,
    ServiceError,
)
from topofield_service.tasks import rebuild_task

__all__ = ["layout_of", "router"]

router = APIRouter(prefix="/v1/scenes", tags=["scenes"], responses=PROBLEM_RESPONSES)


def layout_of(body: RegionLayoutUpdate) -> RegionLayout:
    """The core layout of a request body; 422 (a problem with one error per bad polygon) when
    a polygon intersects itself, repeats a vertex, has no area, or a z range is empty."""
    errors: list[dict[str, Any]] = []
    for i, r in enumerate(body.regions):
        for msg in polygon_problems(np.asarray(r.polygon, dtype=np.float64)):
            errors.append({"loc": ["body", "regions", i, "polygon"], "msg": msg, "type": "polygon"})
        if r.z_min is not None and r.z_max is not None and r.z_min >= r.z_max:
            msg = f"z_min {r.z_min} is not below z_max {r.z_max}"
            errors.append({"loc": ["body", "regions", i, "z_min"], "msg": msg, "type": "z_range"})
    if errors:
        first = errors[0]
        more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
        raise ServiceError(
            f"regions.{first['loc'][2]} ({body.regions[first['loc'][2]].label}): "
            f"{first['msg']}{more}",
            status=422,
            slug="invalid-layout",
            errors=errors[:20],
        )
    meta = {**body.meta, "edited": datetime.now(UTC).isoformat(timespec="seconds")}
    return RegionLayout(
        (
            Region(
                id=r.id,
                label=r.label.strip(),
                polygon=np.asarray(r.polygon, dtype=np.float64),
                z_min=r.z_min,
                z_max=r.z_max,
                name_method=r.name_method,
                name_confidence=r.name_confidence,
                name=None if r.name is None else r.name.strip(),
            )
            for r in body.regions
        ),
        meta,
    )


@router.get(
    "/{scene_id}/regions.json",
    dependencies=[ReadAuth],
    response_model=RegionLayoutPublic,
    responses=NOT_MODIFIED,
)
async def read_region_layout(scene_id: SceneIdPath, state: StateDep, request: Request) -> Response:
    """The scene's region layout in the scan's ``regions.json`` form: the layout it was built
    with (the scan's, or proposed from its geometry), or one saved since with ``PUT`` (its
    ``meta.edited`` says when; the scene's next rebuild uses it). 404 for a scene built
    before bundles kept their layout. Carries an ``ETag`` (``If-None-Match`` -> 304)."""

    def read() -> bytes:
        layout = read_regions(state.store.open(scene_id))
        if layout is None:
            raise NotFoundError(
                f"scene {scene_id} keeps no region layout (built before bundles stored one, "
                "or without regions): rebuild it, or PUT one",
                slug="no-region-layout",
            )
        return json.dumps(layout.to_dict()).encode()

    body = await run_in_threadpool(read)
    return cached_response(request, body, "application/json")


@router.put(
    "/{scene_id}/regions.json",
    status_code=status.HTTP_202_ACCEPTED,
    dependencies=[WriteAuth],
    responses={
        200: {"model": RegionsSaved, "description": "Saved (no rebuild asked for)"},
        202: {"description": "Saved; the rebuild job that uses it is queued"},
    },
)
async def save_region_layout(
    scene_id: SceneIdPath,
    body: RegionLayoutUpdate,
    state: StateDep,
    response: Response,
    rebuild: Annotated[bool, Query(description="Rebuild the scene with the layout")] = True,
    max_seconds: Annotated[
        float | None,
        Query(gt=0, le=7 * 24 * 3600, description="The rebuild's training budget, seconds"),
    ] = None,
) -> RegionsSaved:
    """Save an edited region layout as the scene's ``regions.json`` (a new bundle revision,
    atomically) and rebuild the scene with it as a job (``rebuild=false``: save only, 200).
    The rebuild reads the scene's scan again (where the manifest says it was) with the same
    configs (``max_seconds`` replaces the training budget); until it finishes the scene serves
    its old field and map. 422 for a bad layout, 409 while a job runs on the scene or when its
    scan is no longer on the server, 404 for an unknown scene."""
    layout = layout_of(body)

    def save_and_submit() -> RegionsSaved:
        bundle = state.store.open(scene_id)  # 404 when unknown
        manifest = read_manifest(bundle)
        scan_path = Path(manifest.scan.source) if manifest.scan.source else None
        if rebuild and (scan_path is None or not scan_path.is_dir()):
            raise BusyError(
                f"scene {scene_id} cannot be rebuilt: its scan {manifest.scan.name!r} is no "
                "longer on the server (save with rebuild=false)",
                slug="scan-missing",
            )
        saved: dict[str, Any] = {}

        def check_and_save() -> None:  # under the job manager's lock: no job starts meanwhile
            active = state.jobs.active_for(scene_id)
            if active is not None:
                raise BusyError(
                    f"scene {scene_id} is busy: job {active.id} ({active.kind}) is {active.state}",
                    job=active.id,
                )
            new = write_regions(state.store, scene_id, layout)
            saved["bundle"] = new
            loaded = state.registry.peek(scene_id)
            if loaded is not None:  # same field and map, the bundle revision holding them
                loaded.replace_map(loaded.topomap, new)  # type: ignore[arg-type]

        if not rebuild:
            with state.jobs.lock:
                check_and_save()
            job = None
        else:
            assert scan_path is not None
            job = state.jobs.submit(
                "build",
                scene_id,
                partial(
                    rebuild_task,
                    scene_id=scene_id,
                    scan_path=scan_path,
                    scan_format=manifest.scan.format,
                    max_seconds=max_seconds,
                    settings=state.settings,
                    store=state.store,
                    registry=state.registry,
                ),
                check=check_and_save,
            )
        revision = int(saved["bundle"].manifest["revision"])
        state.registry.notify("changed", scene_id, state.registry.peek(scene_id))
        return RegionsSaved(
            scene_id=scene_id,
            revision=revision,
            regions=len(layout),
            job=job.public() if job is not None else None,
        )

    result = await run_in_threadpool(save_and_submit)
    if result.job is None:
        response.status_code = status.HTTP_200_OK
    else:
        response.headers["Location"] = f"/v1/jobs/{result.job.id}"
    return result
