"""``/v1/jobs``: builds and map updates — their state, stage and progress; cancelling."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query

from topofield_client.models import JobPublic, JobsPublic, JobState
from topofield_service.deps import ReadAuth, StateDep, WriteAuth
from topofield_service.problems import PROBLEM_RESPONSES, BusyError, NotFoundError

__all__ = ["router"]

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], responses=PROBLEM_RESPONSES)

JobIdPath = Annotated[str, Path(pattern=r"^[0-9a-f]{1,64}$", description="Job id")]


@router.get("", dependencies=[ReadAuth])
async def list_jobs(
    state: StateDep,
    scene_id: Annotated[str | None, Query(max_length=64)] = None,
    job_state: Annotated[JobState | None, Query(alias="state")] = None,
) -> JobsPublic:
    """Jobs, newest first (optionally of one scene, in one state)."""
    jobs = [j.public() for j in state.jobs.list(scene_id, job_state)]
    return JobsPublic(jobs=jobs, count=len(jobs))


@router.get("/{job_id}", dependencies=[ReadAuth])
async def read_job(job_id: JobIdPath, state: StateDep) -> JobPublic:
    """A job: state (queued, running, succeeded, failed, cancelled), stage, progress 0-1,
    error, result."""
    job = state.jobs.get(job_id)
    if job is None:
        raise NotFoundError(f"no job {job_id}", slug="job-not-found")
    return job.public()


@router.delete(
    "/{job_id}",
    status_code=202,
    dependencies=[WriteAuth],
    responses={
        409: {
            "description": "The job has finished already (succeeded, failed or cancelled): "
            "nothing to cancel; the problem's ``state`` is its final state",
            "content": PROBLEM_RESPONSES[409]["content"],
        }
    },
)
async def cancel_job(job_id: JobIdPath, state: StateDep) -> JobPublic:
    """Cancel a job: a queued one at once, a running one at its next progress report (the job
    then reads ``cancelled``). 409 when it has finished already, also when a cancel asked
    before ended it (a repeated DELETE says so rather than 202 again)."""
    found = state.jobs.get(job_id)
    if found is None:
        raise NotFoundError(f"no job {job_id}", slug="job-not-found")
    if not found.active:
        raise BusyError(
            f"job {job_id} has finished ({found.state})", slug="job-finished", state=found.state
        )
    job = state.jobs.cancel(job_id)
    assert job is not None  # jobs are pruned only when finished
    return job.public()
