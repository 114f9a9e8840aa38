"""Long work as jobs: builds and map updates on worker threads, with progress and cancelling.

A job record is a small JSON file under ``<store>/.jobs/`` (written atomically at every state
change and at most twice a second while it reports progress). On start the manager reads them
back; a job that was queued or running when the service stopped is reported as failed
("interrupted by a service restart"), never running forever.
"""

from __future__ import annotations

import contextvars
import json
import logging
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from topofield.atomic_files import atomic_write_bytes
from topofield_client.models import JobPublic

__all__ = ["INTERRUPTED", "STOPPED", "Job", "JobCancelled", "JobContext", "JobManager"]

log = logging.getLogger(__name__)

INTERRUPTED = "interrupted by a service restart"
STOPPED = "interrupted by a service shutdown"
ACTIVE = ("queued", "running")
_PERSIST_EVERY = 0.5


class JobCancelled(Exception):
    """Raised inside a job function to stop (the job ends ``cancelled``)."""


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


@dataclass
class Job:
    """One job's record (what ``GET /v1/jobs/{id}`` reports)."""

    id: str
    kind: str
    scene_id: str
    state: str = "queued"
    stage: str | None = None
    progress: float = 0.0
    error: str | None = None
    result: dict[str, Any] | None = None
    created: str = field(default_factory=_now)
    started: str | None = None
    finished: str | None = None
    cancel_requested: bool = False

    @property
    def active(self) -> bool:
        return self.state in ACTIVE

    def public(self) -> JobPublic:
        return JobPublic.model_validate(asdict(self))


class JobContext:
    """What a job function gets: progress reporting and the cancel flag."""

    def __init__(self, manager: JobManager, job: Job) -> None:
        self._manager = manager
        self.job = job
        self.cancel_event = threading.Event()

    @property
    def cancelled(self) -> bool:
        return self.cancel_event.is_set()

    def progress(self, stage: str, fraction: float) -> bool:
        """Report progress; returns False once the job should stop (build_scene's protocol)."""
        self._manager._progress(self.job, stage, fraction)
        return not self.cancelled

    def check(self) -> None:
        """Raise :class:`JobCancelled` when cancelling was asked for."""
        if self.cancelled:
            raise JobCancelled(f"job {self.job.id} cancelled")


JobFn = Callable[[JobContext], dict[str, Any] | None]


class JobManager:
    """Runs jobs on a thread pool and keeps their records on disk."""

    def __init__(self, directory: Path, workers: int = 1, keep: int = 200) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.keep = keep
        self._jobs: dict[str, Job] = {}
        self._contexts: dict[str, JobContext] = {}
        self._futures: dict[str, Future[None]] = {}
        self._persisted: dict[str, float] = {}
        self._written: dict[str, int] = {}
        self._seq = 0
        self.lock = threading.RLock()
        self._io_lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="topofield-job")
        self._listeners: list[Callable[[Job], None]] = []
        self._progress_listeners: list[Callable[[Job], None]] = []
        self._stopping = False
        self._recover()

    # --- records -----------------------------------------------------------------------------
    def _path(self, job_id: str) -> Path:
        return self.directory / f"{job_id}.json"

    def _persist(self, job: Job) -> None:
        """Write the job's record: the snapshot is taken under the manager's lock, the (fsynced)
        write happens outside it, and an older snapshot never overwrites a newer one."""
        with self.lock:
            self._seq += 1
            seq, data = self._seq, json.dumps(asdict(job), indent=1).encode()
            self._persisted[job.id] = time.monotonic()
        with self._io_lock:
            if seq < self._written.get(job.id, 0):
                return
            try:
                atomic_write_bytes(self._path(job.id), data)
            except OSError:
                log.exception("cannot write the record of job %s", job.id)
            self._written[job.id] = seq

    def _recover(self) -> None:
        for p in sorted(self.directory.glob("*.json")):
            try:
                data = json.loads(p.read_text())
                job = Job(**{k: v for k, v in data.items() if k in Job.__dataclass_fields__})
            except (OSError, ValueError, TypeError):
                log.warning("ignoring unreadable job record %s", p)
                continue
            if job.active:
                job.state = "failed"
                job.error = INTERRUPTED
                job.finished = _now()
                self._persist(job)
            self._jobs[job.id] = job
        for job_id in self._prune():
            self._path(job_id).unlink(missing_ok=True)

    def _prune(self) -> list[str]:
        """Forget the oldest finished jobs beyond ``keep``; returns their ids (the caller
        removes their files)."""
        done = sorted((j for j in self._jobs.values() if not j.active), key=lambda j: j.created)
        gone = [j.id for j in done[: max(0, len(done) - self.keep)]]
        for job_id in gone:
            self._jobs.pop(job_id, None)
            self._persisted.pop(job_id, None)
        return gone

    # --- queries -----------------------------------------------------------------------------
    def get(self, job_id: str) -> Job | None:
        with self.lock:
            return self._jobs.get(job_id)

    def list(self, scene_id: str | None = None, state: str | None = None) -> list[Job]:
        """Jobs, newest first."""
        with self.lock:
            jobs = [
                j
                for j in self._jobs.values()
                if (scene_id is None or j.scene_id == scene_id)
                and (state is None or j.state == state)
            ]
        return sorted(jobs, key=lambda j: j.created, reverse=True)

    def active_for(self, scene_id: str, kind: str | None = None) -> Job | None:
        """A queued or running job on ``scene_id`` (of ``kind``), if any."""
        with self.lock:
            for j in self._jobs.values():
                if j.scene_id == scene_id and j.active and (kind is None or j.kind == kind):
                    return j
        return None

    def add_listener(self, fn: Callable[[Job], None]) -> None:
        """Call ``fn(job)`` whenever a job changes state (not on progress)."""
        self._listeners.append(fn)

    def add_progress_listener(self, fn: Callable[[Job], None]) -> None:
        """Call ``fn(job)`` on every progress report (on the job's thread: keep it quick)."""
        self._progress_listeners.append(fn)

    # --- running -----------------------------------------------------------------------------
    def submit(
        self,
        kind: str,
        scene_id: str,
        fn: JobFn,
        check: Callable[[], None] | None = None,
    ) -> Job:
        """Queue ``fn(context)``; ``check()`` runs under the manager's lock first (raise there to
        refuse, e.g. when the scene is busy) so that check-and-submit is atomic."""
        with self.lock:
            if check is not None:
                check()
            job = Job(id=uuid.uuid4().hex[:16], kind=kind, scene_id=scene_id)
            ctx = JobContext(self, job)
            self._jobs[job.id] = job
            self._contexts[job.id] = ctx
            # the submitting request's context (its request id for the job's log lines)
            run = contextvars.copy_context().run
            self._futures[job.id] = self._pool.submit(run, self._run, ctx, fn)
            pruned = self._prune()
        self._persist(job)
        for job_id in pruned:
            self._path(job_id).unlink(missing_ok=True)
        return job

    def _set(self, job: Job, **changes: object) -> None:
        with self.lock:
            for k, v in changes.items():
                setattr(job, k, v)
        self._persist(job)
        for fn in self._listeners:
            try:
                fn(job)
            except Exception:
                log.exception("job listener failed")

    def _progress(self, job: Job, stage: str, fraction: float) -> None:
        with self.lock:
            job.stage = stage
            job.progress = round(min(1.0, max(job.progress, float(fraction))), 4)
            due = time.monotonic() - self._persisted.get(job.id, 0.0) >= _PERSIST_EVERY
        if due:
            self._persist(job)
        for fn in self._progress_listeners:
            try:
                fn(job)
            except Exception:
                log.exception("job progress listener failed")

    def _run(self, ctx: JobContext, fn: JobFn) -> None:
        job = ctx.job
        if ctx.cancelled:
            self._set(job, state="cancelled", finished=_now())
            return
        self._set(job, state="running", started=_now())
        try:
            result = fn(ctx)
        except JobCancelled:
            if self._stopping:
                self._set(job, state="failed", error=STOPPED, finished=_now())
            else:
                self._set(job, state="cancelled", finished=_now())
        except Exception as exc:
            log.warning("job %s (%s %s) failed: %s", job.id, job.kind, job.scene_id, exc)
            self._set(job, state="failed", error=str(exc) or type(exc).__name__, finished=_now())
        else:
            self._set(job, state="succeeded", progress=1.0, result=result, finished=_now())
        finally:
            with self.lock:
                self._contexts.pop(job.id, None)
                self._futures.pop(job.id, None)

    def cancel(self, job_id: str) -> Job | None:
        """Ask a job to stop: a queued one ends at once, a running one at its next progress
        report. Returns the job (None when unknown)."""
        with self.lock:
            job = self._jobs.get(job_id)
            if job is None or not job.active:
                return job
            ctx = self._contexts.get(job_id)
            if ctx is not None:
                ctx.cancel_event.set()
            job.cancel_requested = True
            fut = self._futures.get(job_id)
            dropped = job.state == "queued" and fut is not None and fut.cancel()
            if dropped:
                self._contexts.pop(job_id, None)
                self._futures.pop(job_id, None)
        if dropped:
            self._set(job, state="cancelled", finished=_now())
        else:
            self._persist(job)
        return job

    def shutdown(self, wait: bool = False) -> None:
        """Stop: running jobs are asked to cancel; their records read failed after a restart
        if they do not finish first."""
        with self.lock:
            self._stopping = True
            for ctx in self._contexts.values():
                ctx.cancel_event.set()
            dropped = [
                self._jobs[job_id]
                for job_id, fut in list(self._futures.items())
                if self._jobs[job_id].state == "queued" and fut.cancel()
            ]
        for job in dropped:
            self._set(job, state="failed", error=STOPPED, finished=_now())
        self._pool.shutdown(wait=wait, cancel_futures=True)
