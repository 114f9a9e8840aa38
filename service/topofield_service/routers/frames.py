"""``/v1/scenes/{id}/frames``: new posed RGB-D frames refine the map (a job), or feed a live
scene's training (:mod:`topofield_service.live`)."""

from __future__ import annotations

from functools import partial

from fastapi import APIRouter, Response, status

from topofield_client.models import FramesUpdate, JobPublic, LiveScenePublic
from topofield_service import operations as ops
from topofield_service.deps import SceneIdPath, StateDep, WriteAuth
from topofield_service.problems import PROBLEM_RESPONSES, BusyError

__all__ = ["router"]

router = APIRouter(prefix="/v1/scenes", tags=["frames"], responses=PROBLEM_RESPONSES)


@router.post(
    "/{scene_id}/frames",
    status_code=status.HTTP_202_ACCEPTED,
    dependencies=[WriteAuth],
    responses={
        202: {
            "description": "The update job, queued (a live scene: its state)",
            "model": JobPublic | LiveScenePublic,
        }
    },
)
async def add_frames(
    body: FramesUpdate, scene_id: SceneIdPath, state: StateDep, response: Response
) -> JobPublic | LiveScenePublic:
    """Queue posed frames (colour PNG/JPEG, uint16 depth PNG + scale, 4x4 camera-to-world pose,
    intrinsics, optional instance ids + labels) for a map update (paper: "Updating"). The
    updated map is saved into the bundle and published on zenoh. The frames are decoded now
    (422 when malformed); updates of one scene run one after another; 409 while it builds.
    A live scene takes them into its training instead (202 with its state; no job)."""
    worker = state.live.get(scene_id) if state.live is not None else None
    if worker is not None:
        frames, labels = await state.run(ops.decode_frames, body, state.limits, 0)
        await state.run(worker.add, frames, labels)
        return worker.public()
    scene = await state.registry.aget(scene_id)
    first = state.updates.reserve_frame_indices(scene, len(body.frames))
    frames, labels = await state.run(ops.decode_frames, body, state.limits, first)

    def check() -> None:
        build = state.jobs.active_for(scene.scene_id, "build")
        if build is not None:
            raise BusyError(
                f"scene {scene.scene_id} is being built (job {build.id}); send frames after",
                job=build.id,
            )

    job = state.jobs.submit(
        "update",
        scene.scene_id,
        partial(state.updates.run, scene_id=scene.scene_id, frames=frames, labels=labels),
        check=check,
    )
    response.headers["Location"] = f"/v1/jobs/{job.id}"
    return job.public()
