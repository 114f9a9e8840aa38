"""``/v1/scenes/{id}/live`` and ``/v1/scenes/{id}/finish``: a live scene's state, and the end
of its training (the final bundle). Live scenes are created by ``POST /v1/scenes`` with
``live`` and fed by ``POST /v1/scenes/{id}/frames`` (:mod:`topofield_service.live`)."""

from __future__ import annotations

from fastapi import APIRouter
from starlette.concurrency import run_in_threadpool

from topofield_client.models import LiveScenePublic
from topofield_service.deps import ReadAuth, SceneIdPath, ServiceState, StateDep, WriteAuth
from topofield_service.live import LiveScenes, Worker
from topofield_service.problems import PROBLEM_RESPONSES, ServiceError

__all__ = ["live_scenes", "router"]

router = APIRouter(prefix="/v1/scenes", tags=["live"], responses=PROBLEM_RESPONSES)


def live_scenes(state: ServiceState) -> LiveScenes:
    """The service's live scenes (503 before the lifespan made them)."""
    if state.live is None:
        raise ServiceError("the service is not started", status=503, slug="not-started")
    return state.live


def _worker(state: ServiceState, scene_id: str) -> Worker:
    worker = live_scenes(state).get(scene_id)
    if worker is None:
        raise ServiceError(f"scene {scene_id} is not a live scene", status=404, slug="not-live")
    return worker


@router.get("/{scene_id}/live", dependencies=[ReadAuth])
async def read_live_scene(scene_id: SceneIdPath, state: StateDep) -> LiveScenePublic:
    """Where a live scene stands: frames received and trained, steps, snapshots, the revision
    queries answer from (404 when the scene is not live: never was, or finished)."""
    return _worker(state, scene_id).public()


@router.post("/{scene_id}/finish", dependencies=[WriteAuth])
async def finish_live_scene(scene_id: SceneIdPath, state: StateDep) -> LiveScenePublic:
    """Stop a live scene's training: the frames queued are taken in, the last steps trained
    on all frames, and the final bundle written and loaded (it loads like any built scene).
    Answers when the bundle is written."""
    scenes = live_scenes(state)
    _worker(state, scene_id)
    return await run_in_threadpool(scenes.finish, scene_id)
