"""``/v1/scenes/{id}/events``: a server-sent events stream for dashboards."""

from __future__ import annotations

from typing import Any

from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from topofield.errors import SceneNotFoundError
from topofield_service.deps import SceneIdPath, StateDep
from topofield_service.routers import read_router

__all__ = ["router"]

router = read_router("events")

EVENTS_DOC = """Server-sent events (``text/event-stream``), one JSON ``data:`` line each:

- ``hello``: first, the scene's revision, map revision, active jobs and the robots seen last;
- ``map``: the scene was built, its map updated or the scene deleted (``change``:
  ``created`` / ``changed`` / ``deleted``; ``revision``, ``map_revision``);
- ``job``: a job on the scene changed state or reported progress (a ``JobPublic``);
- ``robot``: a robot's pose put on zenoh was answered with its region (a ``RobotRegion``);
- ``dropped``: this client read too slowly and lost ``count`` events;
- ``bye``: the stream's time limit (``events_max_seconds``); an ``EventSource`` reconnects.

Comment lines (``: heartbeat``) keep a quiet stream open."""


@router.get(
    "/{scene_id}/events",
    response_class=StreamingResponse,
    responses={
        200: {
            "description": EVENTS_DOC,
            "content": {
                "text/event-stream": {
                    "schema": {
                        "type": "object",
                        "description": "One server-sent event (its data: one JSON document)",
                        "properties": {
                            "event": {"type": "string"},
                            "data": {"type": "string"},
                            "id": {"type": "string"},
                            "retry": {"type": "integer"},
                        },
                    }
                }
            },
        }
    },
)
async def stream_events(scene_id: SceneIdPath, state: StateDep) -> StreamingResponse:
    """Events of one scene as they happen: map revisions, jobs, robots (server-sent events)."""
    live = state.live is not None and scene_id in state.live  # (maybe no snapshot yet)
    if not live and not await run_in_threadpool(state.store.exists, scene_id):
        raise SceneNotFoundError(f"no scene {scene_id!r}")
    hub = state.events
    assert hub is not None

    def hello(snapshot: dict[str, Any]) -> dict[str, Any]:
        out = {"scene_id": scene_id, **snapshot}
        scene = state.registry.peek(scene_id)
        if scene is not None:
            out["revision"] = scene.revision
            out["map_revision"] = scene.topomap.meta.revision if scene.topomap else None
        out["jobs"] = [
            j.public().model_dump(mode="json") for j in state.jobs.list(scene_id) if j.active
        ]
        return out

    s = state.settings
    return StreamingResponse(
        hub.stream(scene_id, hello, s.events_heartbeat_s, s.events_max_seconds),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
