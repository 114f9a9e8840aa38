"""A live scene's trainer in a child process of its own (``live_process``, the default).

The trainer's Python and numpy work (new frames' targets, the snapshots' index and map) held
the serving process's GIL while it ran on a thread there, and the queries waited for it; in
its own process, niced (``live_process_nice``), the kernel gives the queries the cores first.

The serving process keeps what must be there (:class:`LiveProcess`):

- frames in: checked, written to the checkpoint folder as one batch each (atomically),
  counted at once; the child is told a batch is there and reads it
  (:meth:`topofield.live.LiveScene.read_batches`);
- the status: the child sends its :class:`~topofield.live.LiveStatus` after each turn of its
  loop and with each snapshot; the parent serves the latest;
- the snapshots: the child writes bundle revision r and says so; the parent swaps it in
  (``on_snapshot``: the registry's warm reload) and answers, and the child writes no other
  revision until then (a load never reads a bundle being replaced);
- finish: the child trains its last steps, writes the final bundle, answers and exits;
  stop (close, delete): the child checkpoints (unless the scene is being deleted) and exits;
- the queries-running signal: a shared integer the service's count of running queries
  updates (:attr:`topofield_service.deps.ServiceState.busy_shared`), read by the child's
  :attr:`~topofield.live.LiveScene.queries_running`.

A child that dies (killed, out of memory) leaves the scene ``failed`` with why; its frames and
its last checkpoint are on disk, and the next start of the service resumes it.

The child is spawned (never forked: the serving process runs zenoh's and uvicorn's threads)
and starts from the checkpoint folder (``live.json``, the batches, the field), as a resumed
scene does.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import logging
import multiprocessing
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, Literal, Protocol

from topofield.errors import InputError
from topofield.live import LiveConfig, LiveScene, LiveStatus
from topofield.scan.frame import Frame
from topofield.store import SceneBundle, SceneStore
from topofield_client.models import LiveScenePublic
from topofield_service.problems import ServiceError
from topofield_service.registry import BUNDLE_LOCK, bundle_lock

__all__ = ["LiveProcess", "SharedCount", "public_of", "shared_count"]

log = logging.getLogger(__name__)

_CTX = multiprocessing.get_context("spawn")
ACK_SECONDS = 300.0
"""The child waits at most this long for the parent to swap a snapshot in."""


class SharedCount(Protocol):
    """A shared integer (``multiprocessing.RawValue("i")``)."""

    value: int


def shared_count() -> SharedCount:
    """A shared integer for the running queries, 0 (a spawned child can be given it)."""
    value: SharedCount = _CTX.RawValue("i", 0)
    return value


def stream_ended(
    config: LiveConfig, last_frame: float | None, error: str | None, now: float
) -> bool:
    """Whether a live scene's stream has ended at ``now`` (monotonic): frames came (the last at
    ``last_frame``), then none for its ``finish_idle_seconds``; never when that is None or the
    scene failed (its checkpoint waits for a restart)."""
    idle = config.finish_idle_seconds
    return (
        idle is not None and last_frame is not None and error is None and now - last_frame >= idle
    )


def public_of(
    st: LiveStatus | None, scene_id: str, frames_received: int, error: str | None
) -> LiveScenePublic:
    """The API's form of a live scene's status (None: the trainer has not reported yet)."""
    state: Literal["loading", "waiting", "training", "finished", "failed"]
    if error is not None:
        state = "failed"
    elif st is not None and st.finished:
        state = "finished"
    elif st is None or not st.ready:
        state = "loading"
    elif st.steps == 0:
        state = "waiting"
    else:
        state = "training"
    if st is None:  # nothing trained yet
        st = LiveStatus(scene_id, frames_received, 0, 0, 0, 0, None, 0, 0.0, False)
    return LiveScenePublic(
        scene_id=st.scene_id,
        state=state,
        frames_received=frames_received,
        frames_trained=st.frames_trained,
        rounds=st.rounds,
        steps=st.steps,
        snapshots=st.snapshots,
        revision=st.revision,
        rooms=st.rooms,
        training_seconds=st.training_seconds,
        stage_seconds=st.stage_seconds,
        error=error,
    )


def _exit_reason(code: int | None) -> str:
    if code is None:
        return "the live scene's trainer process stopped answering"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        why = f"was killed by {name}"
        if -code == signal.SIGKILL:
            why += " (out of memory, or killed)"
    else:
        why = f"exited with status {code}"
    return (
        f"the live scene's trainer process {why}; its frames and last checkpoint are kept: "
        "the service resumes it when it starts again"
    )


class LiveProcess:
    """One live scene whose trainer runs in a child process (see the module).

    Args:
        scene: the serving process's side of the scene: it writes and counts the frame
            batches (``add_frames(queue=False)``), never trains; its checkpoint folder holds
            ``live.json`` (written here before the child starts).
        on_snapshot: called with each revision the child wrote (the registry's warm reload),
            on this object's listener thread.
        intrinsics: the camera every frame must have (None: any).
        queries: the shared count of running queries (the child's steps wait while > 0).
        nice: niceness of the child (0: none).
        threads: torch threads of the child (None: torch's default).
    """

    def __init__(
        self,
        scene: LiveScene,
        on_snapshot: Callable[[int], None],
        intrinsics: tuple[float, float, float, float] | None = None,
        *,
        queries: SharedCount | None = None,
        nice: int = 10,
        threads: int | None = 1,
    ) -> None:
        self.scene = scene
        self.scene_id = scene.scene_id
        self.intrinsics = intrinsics
        self.error: str | None = None
        self.last_frame: float | None = time.monotonic() if scene.frames_received else None
        """When frames last came (monotonic; a resumed scene: when it was resumed), for
        ``finish_idle_seconds``; None: none yet."""
        self.finish_lock = threading.Lock()
        """Held while the scene is finished (one finish at a time: HTTP or the stream's end)."""
        self._on_snapshot = on_snapshot
        self._status: LiveStatus | None = None
        self._closing = False
        self._replies: queue.Queue[tuple[Any, ...]] = queue.Queue()
        self._send_lock = threading.Lock()
        self._conn, child_conn = _CTX.Pipe()
        self._child_conn: Connection | None = child_conn
        self._process = _CTX.Process(
            target=child_main,
            args=(
                child_conn,
                str(scene.workdir),
                str(scene.store.root),
                queries,
                nice,
                threads,
                logging.getLogger().getEffectiveLevel(),
            ),
            name=f"topofield-live-{scene.scene_id}",
            daemon=True,
        )
        self._listener = threading.Thread(
            target=contextvars.copy_context().run,
            args=(self._listen,),
            name=f"topofield-live-listen-{scene.scene_id}",
            daemon=True,
        )

    @property
    def pid(self) -> int | None:
        """The child's process id (None before :meth:`start`)."""
        return self._process.pid

    def start(self) -> None:
        """Start the child (it reads the checkpoint folder) and the listener."""
        self.scene.checkpoint()  # live.json: the child's settings
        self._process.start()
        if self._child_conn is not None:
            self._child_conn.close()  # the child's end: its death closes the pipe
            self._child_conn = None
        self._listener.start()

    def _send(self, msg: tuple[Any, ...]) -> bool:
        with self._send_lock:
            try:
                self._conn.send(msg)
            except (OSError, ValueError):  # the child is gone: the listener says why
                return False
        return True

    def _listen(self) -> None:
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                break
            kind = msg[0]
            if kind == "status":
                self._status = msg[1]
            elif kind == "snapshot":
                revision, self._status = msg[1], msg[2]
                try:
                    self._on_snapshot(int(revision))
                except Exception:
                    log.exception(
                        "live scene %s: cannot swap revision %s in", self.scene_id, revision
                    )
                self._send(("loaded", revision))
            elif kind == "error":
                self.error = str(msg[1])
            else:  # finished, finish-failed, stopped
                if kind == "finished":
                    self._status = msg[1]
                self._replies.put(msg)
        self._process.join(timeout=30)
        finished = self._status is not None and self._status.finished
        if self.error is None and not self._closing and not finished:
            self.error = _exit_reason(self._process.exitcode)
            log.error("live scene %s: %s", self.scene_id, self.error)
        self._replies.put(("exited", self.error))

    # --- the worker's interface (as :class:`topofield_service.live.LiveWorker`'s) ------------
    def add(self, frames: list[Frame], labels: dict[int, str]) -> None:
        """Write the frames' batch and tell the child (422 when a frame's camera is not the
        one the settings name; 409 when the trainer failed)."""
        from topofield_service.live import check_intrinsics

        if self.error is not None:
            raise ServiceError(
                f"live scene {self.scene_id} failed: {self.error}", status=409, slug="live-failed"
            )
        check_intrinsics(frames, self.intrinsics)
        self.scene.add_frames(frames, labels, queue=False)
        self.last_frame = time.monotonic()
        self._send(("batch",))

    def stream_ended(self, now: float) -> bool:
        """Whether the scene's stream has ended (:func:`stream_ended`)."""
        return stream_ended(self.scene.config, self.last_frame, self.error, now)

    def public(self) -> LiveScenePublic:
        return public_of(self._status, self.scene_id, self.scene.frames_received, self.error)

    def finish_scene(self) -> None:
        """The child trains its last steps, writes the final bundle and exits (blocking);
        InputError when it has nothing to finish (it goes on training)."""
        if self.error is not None or not self._send(("finish",)):
            raise ServiceError(
                f"live scene {self.scene_id} failed: {self.error}", status=409, slug="live-failed"
            )
        reply = self._replies.get()
        if reply[0] == "finished":
            self._process.join(timeout=60)
            return
        if reply[0] == "finish-failed":
            raise InputError(str(reply[1]))
        raise ServiceError(
            f"live scene {self.scene_id} failed: {self.error}", status=409, slug="live-failed"
        )

    def close(self, timeout: float = 60.0, checkpoint: bool = True) -> None:
        """Stop the child (it checkpoints first, unless ``checkpoint`` is False); killed when
        it has not exited within ``timeout``."""
        self._closing = True
        if self._process.pid is None:
            return
        self._send(("stop", checkpoint))
        self._process.join(timeout)
        if self._process.is_alive():
            log.warning("live scene %s: the trainer did not stop; killed", self.scene_id)
            self._process.kill()
            self._process.join(10)
        self._listener.join(10)
        self._conn.close()


# --- the child ------------------------------------------------------------------------------
class _ChildStore(SceneStore):
    """The store as the trainer process writes to it: no recovery of the service's folders
    at start (the service writes to the store now), each bundle written under the scene's
    :func:`~topofield_service.registry.bundle_lock` (the service loads it under that lock)."""

    def __init__(self, root: str | Path) -> None:
        super().__init__(root, recover=False)

    def write(self, scene_id: str, *args: Any, **kwargs: Any) -> SceneBundle:
        from topofield.live import LIVE_DIR

        with bundle_lock(self.root / LIVE_DIR / scene_id / BUNDLE_LOCK):
            return super().write(scene_id, *args, **kwargs)


def _renice(nice: int) -> None:
    """Add ``nice`` to every thread of this process (Linux sets it per thread; the threads
    started later inherit the main thread's)."""
    if nice <= 0:
        return
    tids = [int(t) for t in os.listdir("/proc/self/task")] if sys.platform == "linux" else [0]
    for tid in tids:
        try:
            os.setpriority(
                os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + nice)
            )
        except OSError as exc:
            log.warning("cannot lower the live trainer's priority: %s", exc)


def child_main(
    conn: Connection,
    workdir: str,
    store_root: str,
    queries: SharedCount | None,
    nice: int,
    threads: int | None,
    log_level: int,
) -> None:
    """The child's life: resume the scene from its checkpoint folder, train until told to
    finish or stop (see the module)."""
    logging.basicConfig(
        level=log_level,
        format="%(asctime)s %(levelname)s [live trainer %(process)d] %(name)s: %(message)s",
    )
    _renice(nice)
    send_lock = threading.Lock()

    def send(msg: tuple[Any, ...]) -> None:
        # the parent gone: the receiver stops the scene
        with send_lock, contextlib.suppress(OSError, ValueError):
            conn.send(msg)

    try:
        from topofield.threads import set_torch_threads

        if threads is not None:
            set_torch_threads(threads)
        scene = LiveScene.resume(Path(workdir), _ChildStore(store_root))
        scene.config = dataclasses.replace(scene.config, nice=0)  # the process is niced
        if queries is not None:
            scene.queries_running = lambda: queries.value > 0
    except Exception as exc:
        log.exception("cannot start the live scene in %s", workdir)
        send(("error", f"{type(exc).__name__}: {exc}"))
        sys.exit(1)

    stop = threading.Event()
    commands: queue.Queue[tuple[Any, ...]] = queue.Queue()
    acked = threading.Condition()
    state = {"loaded": -1, "gone": False}

    def receive() -> None:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):  # the parent is gone: checkpoint and exit
                with acked:
                    state["gone"] = True
                    acked.notify_all()
                commands.put(("stop", True))
                stop.set()
                return
            if msg[0] == "batch":
                scene.read_batches()
            elif msg[0] == "loaded":
                with acked:
                    state["loaded"] = int(msg[1])
                    acked.notify_all()
            else:  # finish, stop
                commands.put(msg)
                stop.set()

    def on_snapshot(bundle: SceneBundle) -> None:
        revision = int(bundle.manifest["revision"])
        send(("snapshot", revision, scene.status()))
        with acked:  # no next revision before the parent has this one in
            acked.wait_for(lambda: state["loaded"] >= revision or bool(state["gone"]), ACK_SECONDS)

    threading.Thread(target=receive, name="topofield-live-receive", daemon=True).start()
    try:
        while True:
            scene.run(stop, on_snapshot, on_round=lambda: send(("status", scene.status())))
            command = commands.get()
            if command[0] == "finish":
                try:
                    scene.finish()
                except InputError as exc:  # nothing to finish yet: train on
                    send(("finish-failed", str(exc)))
                    stop.clear()
                    if not commands.empty():
                        stop.set()
                    continue
                send(("finished", scene.status()))
                return
            scene.wait_snapshot(60)
            if command[1]:
                scene.checkpoint()
            send(("stopped",))
            return
    except Exception as exc:  # the frames stay: a restart resumes the scene
        log.exception("live scene %s failed", scene.scene_id)
        send(("error", f"{type(exc).__name__}: {exc}"))
        sys.exit(1)
