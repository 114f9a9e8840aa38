"""Live scenes in the service: one trainer per scene (:class:`topofield.live.LiveScene`), in a
child process of its own (:mod:`topofield_service.live_process`, ``live_process``, the
default) or on a thread of the serving process, fed by ``POST /v1/scenes/{id}/frames``,
snapshotted into the registry while it learns.

- ``POST /v1/scenes`` with ``live`` creates one (no frames, no bundle yet); queries of the
  scene answer 404 until its first snapshot, then from the latest one: each snapshot is a new
  bundle revision, swapped in with :meth:`SceneRegistry.reload` (which tells the listeners:
  SSE, zenoh and ROS 2 publish the new map revision as after a rebuild).
- ``POST .../finish`` stops the thread, trains the last steps and writes the final bundle; so
  does the stream's end, for a scene with ``finish_idle_seconds`` (frames came, then none for
  that long: a watcher thread looks every ``WATCH_SECONDS``).
- Each scene's checkpoint folder (``<store>/.live/<id>/``) holds its frames (written as they
  arrive) and its field and optimizer (every ``live_checkpoint_seconds``); on start the
  service resumes every live scene it finds there.
- Trainers cap torch's intra-op threads (``live_threads``) and run at a lower priority
  (``live_process_nice`` for a process, ``live_nice`` for a thread and its snapshot
  threads); they train at most ``live_train_share`` of the time.
"""

from __future__ import annotations

import contextvars
import dataclasses
import logging
import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

from topofield.errors import InputError
from topofield.live import LIVE_DIR, LiveConfig, LiveScene, live_build_config
from topofield.scan.frame import Frame
from topofield.scan.regions import RegionLayout
from topofield.store import SceneBundle
from topofield_client.models import LiveScenePublic, LiveSettings
from topofield_service.live_process import LiveProcess, public_of, shared_count, stream_ended
from topofield_service.problems import BusyError, ServiceError
from topofield_service.registry import SceneRegistry, ServiceStore
from topofield_service.settings import Settings

__all__ = [
    "WATCH_SECONDS",
    "LiveScenes",
    "LiveWorker",
    "Worker",
    "check_intrinsics",
    "live_config",
]

log = logging.getLogger(__name__)

WATCH_SECONDS = 0.5
"""How often the watcher looks for live scenes whose stream ended (``finish_idle_seconds``)."""


def live_config(body: LiveSettings, settings: Settings) -> LiveConfig:
    """The core config of a request's live settings and the service's settings."""
    build = live_build_config(body.preset, body.batch_size)
    build = dataclasses.replace(
        build,
        device=settings.device,
        targets=dataclasses.replace(build.targets, pixel_probability=body.pixel_probability),
    )
    bounds = None
    if body.bounds is not None:
        lo, hi = body.bounds
        bounds = (
            (float(lo[0]), float(lo[1]), float(lo[2])),
            (float(hi[0]), float(hi[1]), float(hi[2])),
        )
    return LiveConfig(
        build=build,
        steps_per_round=body.steps_per_round,
        snapshot_seconds=float(body.snapshot_seconds),
        checkpoint_seconds=settings.live_checkpoint_seconds,
        new_share=float(body.new_share),
        recent_frames=body.recent_frames,
        margin=float(body.margin),
        bounds=bounds,
        threads=settings.live_threads,
        nice=settings.live_nice,
        train_share=settings.live_train_share,
        finish_steps=body.finish_steps,
        min_steps=body.min_steps,
        finish_idle_seconds=(
            None if body.finish_idle_seconds is None else float(body.finish_idle_seconds)
        ),
    )


def check_intrinsics(
    frames: list[Frame], intrinsics: tuple[float, float, float, float] | None
) -> None:
    """InputError (422) when a frame's camera is not ``intrinsics`` (None: any camera)."""
    if intrinsics is None:
        return
    for i, f in enumerate(frames):
        k = f.intrinsics
        if any(
            abs(a - b) > 1e-6 for a, b in zip((k.fx, k.fy, k.cx, k.cy), intrinsics, strict=True)
        ):
            raise InputError(
                f"frames[{i}]: intrinsics {k.fx:g}, {k.fy:g}, {k.cx:g}, {k.cy:g} are not "
                "the live scene's camera"
            )


class Worker(Protocol):
    """A live scene's trainer, in a thread (:class:`LiveWorker`) or a process
    (:class:`~topofield_service.live_process.LiveProcess`)."""

    scene: LiveScene
    error: str | None
    last_frame: float | None
    finish_lock: threading.Lock

    def start(self) -> None: ...

    def stream_ended(self, now: float) -> bool: ...

    def add(self, frames: list[Frame], labels: dict[int, str]) -> None: ...

    def public(self) -> LiveScenePublic: ...

    def finish_scene(self) -> None: ...

    def close(self, timeout: float = 60.0, checkpoint: bool = True) -> None: ...


class LiveWorker:
    """One live scene and its trainer thread (``live_process`` off)."""

    def __init__(
        self,
        scene: LiveScene,
        on_snapshot: Callable[[SceneBundle], None],
        intrinsics: tuple[float, float, float, float] | None = None,
    ) -> None:
        self.scene = scene
        self.intrinsics = intrinsics
        self._on_snapshot = on_snapshot
        self._stop = threading.Event()
        self.error: str | None = None
        self.last_frame: float | None = time.monotonic() if scene.frames_received else None
        """When frames last came (monotonic; a resumed scene: when it was resumed), for
        ``finish_idle_seconds``; None: none yet."""
        self.finish_lock = threading.Lock()
        """Held while the scene is finished (one finish at a time: HTTP or the stream's end)."""
        self._thread = threading.Thread(
            target=contextvars.copy_context().run,
            args=(self._run,),
            name=f"topofield-live-{scene.scene_id}",
            daemon=True,
        )

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        try:
            self.scene.run(self._stop, self._on_snapshot)
        except Exception as exc:  # the scene keeps its frames: a restart resumes it
            log.exception("live scene %s failed", self.scene.scene_id)
            self.error = f"{type(exc).__name__}: {exc}"

    def stop(self, timeout: float | None = None) -> None:
        """Stop the trainer thread after its current round (the checkpoint stays)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    def add(self, frames: list[Frame], labels: dict[int, str]) -> None:
        """Queue frames (422 when a frame's camera is not the one the settings name)."""
        if self.error is not None:
            raise ServiceError(
                f"live scene {self.scene.scene_id} failed: {self.error}",
                status=409,
                slug="live-failed",
            )
        check_intrinsics(frames, self.intrinsics)
        self.scene.add_frames(frames, labels)
        self.last_frame = time.monotonic()

    def stream_ended(self, now: float) -> bool:
        """Whether the scene's stream has ended (:func:`~topofield_service.live_process.stream_ended`)."""
        return stream_ended(self.scene.config, self.last_frame, self.error, now)

    def public(self) -> LiveScenePublic:
        st = self.scene.status()
        return public_of(st, st.scene_id, st.frames_received, self.error)

    def finish_scene(self) -> None:
        """Stop the thread, train the last steps and write the final bundle (blocking)."""
        self.stop()
        self.scene.finish()  # (waits for a snapshot in flight first)

    def close(self, timeout: float = 60.0, checkpoint: bool = True) -> None:
        """Stop the thread and its snapshot; checkpoint (unless ``checkpoint`` is False)."""
        self.stop(timeout=timeout)
        self.scene.wait_snapshot(timeout=timeout)
        if checkpoint:
            try:
                self.scene.checkpoint()
            except Exception:
                log.exception("cannot checkpoint live scene %s", self.scene.scene_id)


class LiveScenes:
    """The service's live scenes by id."""

    def __init__(
        self,
        settings: Settings,
        store: ServiceStore,
        registry: SceneRegistry,
        queries: Callable[[], int] | None = None,
    ) -> None:
        self.settings = settings
        self.store = store
        self.registry = registry
        self.queries = queries
        """Queries running now (the service's count): the trainers' steps wait for them."""
        self.queries_shared = shared_count()
        """The same count shared with the trainer processes (the service updates it:
        :attr:`topofield_service.deps.ServiceState.busy_shared`)."""
        self._workers: dict[str, Worker] = {}
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._watcher: threading.Thread | None = None

    def __contains__(self, scene_id: object) -> bool:
        with self._lock:
            return scene_id in self._workers

    def get(self, scene_id: str) -> Worker | None:
        with self._lock:
            return self._workers.get(scene_id)

    def ids(self) -> list[str]:
        """The ids of the live scenes (with or without a snapshot yet)."""
        with self._lock:
            return sorted(self._workers)

    def _snapshot(self, scene_id: str) -> Callable[[SceneBundle], None]:
        def on_snapshot(_: SceneBundle) -> None:
            # swapped in whole, its first queries' work done first; listeners hear "changed"
            self.registry.reload(scene_id, warm=True)

        return on_snapshot

    def _worker(
        self, scene: LiveScene, intrinsics: tuple[float, float, float, float] | None = None
    ) -> Worker:
        """The scene's trainer: a child process (``live_process``) or a thread."""
        if self.settings.live_process:
            scene_id = scene.scene_id
            self.store.written_elsewhere.add(scene_id)  # the child writes its bundles

            def swap_in(_revision: int) -> None:
                # swapped in whole, its first queries' work done first; listeners hear it
                self.registry.reload(scene_id, warm=True)

            return LiveProcess(
                scene,
                swap_in,
                intrinsics,
                queries=self.queries_shared,
                nice=self.settings.live_process_nice,
                threads=self.settings.live_threads,
            )
        self._follow_queries(scene)
        return LiveWorker(scene, self._snapshot(scene.scene_id), intrinsics)

    def _follow_queries(self, scene: LiveScene) -> None:
        queries = self.queries
        if queries is not None:
            scene.queries_running = lambda: queries() > 0

    def create(self, scene_id: str, body: LiveSettings, regions: RegionLayout | None) -> Worker:
        """A new live scene, its trainer started (409 when the scene exists or is live, or
        the service trains ``max_live_scenes`` already)."""
        with self._lock:
            if scene_id in self._workers:
                raise BusyError(f"scene {scene_id} is a live scene already", slug="exists")
            if self.store.exists(scene_id):
                raise BusyError(
                    f"scene {scene_id} exists; delete it first or pick another id", slug="exists"
                )
            if len(self._workers) >= self.settings.max_live_scenes:
                raise BusyError(
                    f"the service trains {len(self._workers)} live scene(s), its limit "
                    f"(max_live_scenes); finish one first",
                    slug="live-limit",
                )
            scene = LiveScene(
                scene_id,
                self.store,
                live_config(body, self.settings),
                regions=regions,
                pool=self.registry.pool,
            )
            k = body.intrinsics
            worker = self._worker(
                scene,
                (float(k.fx), float(k.fy), float(k.cx), float(k.cy)) if k is not None else None,
            )
            self._workers[scene_id] = worker
        worker.start()
        self._watch(worker)
        log.info("live scene %s created", scene_id)
        return worker

    def finish(self, scene_id: str) -> LiveScenePublic:
        """Stop training, write the final bundle, load it; the scene is an ordinary one after
        (blocking: call from a worker thread)."""
        worker = self.get(scene_id)
        if worker is None:
            raise ServiceError(f"scene {scene_id} is not a live scene", status=404, slug="not-live")
        with worker.finish_lock:  # a second finish (HTTP and the stream's end) waits, then
            if self.get(scene_id) is not worker:  # answers the first one's result
                return worker.public()
            worker.finish_scene()
            self.store.written_elsewhere.discard(scene_id)  # the trainer wrote its last
            self.registry.reload(scene_id, warm=True)
            with self._lock:
                self._workers.pop(scene_id, None)
        return worker.public()

    def finish_ended(self, now: float | None = None) -> list[str]:
        """Finish the live scenes whose stream has ended (:meth:`LiveWorker.stream_ended`:
        ``finish_idle_seconds`` without a frame); the ids finished. Run by the watcher
        thread every ``WATCH_SECONDS``."""
        now = time.monotonic() if now is None else now
        with self._lock:
            ended = [i for i, w in self._workers.items() if w.stream_ended(now)]
        done: list[str] = []
        for scene_id in ended:
            try:
                self.finish(scene_id)
            except ServiceError:
                continue  # finished or deleted meanwhile
            except Exception:
                log.exception("live scene %s: finishing at its stream's end failed", scene_id)
                continue
            log.info("live scene %s finished: its stream ended", scene_id)
            done.append(scene_id)
        return done

    def _watch(self, worker: Worker) -> None:
        """Start the watcher thread (once) when a scene finishes at its stream's end."""
        if worker.scene.config.finish_idle_seconds is None:
            return
        with self._lock:
            if self._watcher is not None or self._closed.is_set():
                return
            self._watcher = threading.Thread(
                target=self._watch_loop, name="topofield-live-watch", daemon=True
            )
        self._watcher.start()

    def _watch_loop(self) -> None:
        while not self._closed.wait(WATCH_SECONDS):
            try:
                self.finish_ended()
            except Exception:  # the watcher outlives one bad scene
                log.exception("live scene watcher")

    def discard(self, scene_id: str) -> bool:
        """Stop a live scene and remove its checkpoint (the scene is being deleted); whether
        it was live."""
        with self._lock:
            worker = self._workers.pop(scene_id, None)
        if worker is None:
            return False
        worker.close(timeout=60, checkpoint=False)
        self.store.written_elsewhere.discard(scene_id)
        shutil.rmtree(worker.scene.workdir, ignore_errors=True)
        self.registry.unload(scene_id)
        return True

    def resume_all(self) -> list[str]:
        """Start the live scenes whose checkpoints the store holds (after a restart)."""
        root: Path = self.store.root / LIVE_DIR
        done: list[str] = []
        if not root.is_dir():
            return done
        for folder in sorted(p for p in root.iterdir() if p.is_dir()):
            try:
                # a trainer process reads the frames itself: here they are counted only
                read = not self.settings.live_process
                scene = LiveScene.resume(folder, self.store, self.registry.pool, queue=read)
            except Exception:
                log.exception("cannot resume live scene in %s", folder)
                continue
            scene.config = dataclasses.replace(
                scene.config,
                checkpoint_seconds=self.settings.live_checkpoint_seconds,
                threads=self.settings.live_threads,
                nice=self.settings.live_nice,
                train_share=self.settings.live_train_share,
            )
            worker = self._worker(scene)
            with self._lock:
                self._workers[scene.scene_id] = worker
            worker.start()
            self._watch(worker)
            done.append(scene.scene_id)
            log.info("live scene %s resumed (%d frames)", scene.scene_id, scene.frames_received)
        return done

    def close(self) -> None:
        """Stop every trainer (their checkpoints are written first, for the next start)."""
        self._closed.set()
        with self._lock:
            workers = list(self._workers.values())
            self._workers.clear()
        for w in workers:
            w.close(timeout=60)
