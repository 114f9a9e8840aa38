"""The scenes the service holds in memory: loaded lazily, evicted least-recently-used.

- A scene loads on first use (``Scene.load``, in the caller's worker thread; the async
  :meth:`SceneRegistry.aget` hops to a thread only when it must load). One load per scene at a
  time: concurrent first requests wait for the same load.
- Eviction keeps at most ``max_loaded_scenes`` scenes and their ``memory_bytes`` within the
  memory budget (the most recently used scene always stays).
- A rebuild keeps serving the loaded (old) scene while it trains; writing the new bundle and
  loading from disk exclude each other per scene (a load never mixes files of two revisions),
  and :meth:`SceneRegistry.reload` swaps the new scene in once it is written.
- Listeners hear of scenes created, changed (rebuilt, map updated) and deleted (the zenoh
  bridge declares queryables and publishes maps from these).
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from filelock import FileLock
from starlette.concurrency import run_in_threadpool

from topofield.errors import SceneNotFoundError
from topofield.live import LIVE_DIR
from topofield.scene import EncoderPool, Scene
from topofield.store import SceneBundle, SceneStore, validate_scene_id
from topofield.store.bundle import FileSource

__all__ = ["SceneEvent", "SceneRegistry", "ServiceStore"]

log = logging.getLogger(__name__)

SceneEvent = str
"""``created``, ``changed``, ``loaded`` (into memory, the bundle unchanged) or ``deleted``."""
Listener = Callable[[SceneEvent, str, Scene | None], None]


BUNDLE_LOCK = "bundle.lock"
"""The file in a live scene's checkpoint folder that its trainer process locks while it writes
the scene's bundle, and the service while it loads it (:func:`bundle_lock`)."""


@contextlib.contextmanager
def bundle_lock(path: Path) -> Iterator[None]:
    """An exclusive lock between processes (``filelock`` on ``path``, created); none when
    ``path``'s folder is gone (the live scene finished or was deleted: nobody writes)."""
    if not path.parent.is_dir():
        yield
        return
    with FileLock(path):
        yield


class ServiceStore(SceneStore):
    """A :class:`SceneStore` whose writes and deletes hold the scene's guard lock, which loads
    hold too: a load sees one complete revision."""

    def __init__(self, root: str | Path) -> None:
        super().__init__(root)
        self._guards: dict[str, threading.RLock] = {}
        self._guards_lock = threading.Lock()
        self.written_elsewhere: set[str] = set()
        """Scenes whose bundles another process writes (live scenes' trainer processes):
        never recovered here (a missing bundle is one being written: not found), loaded
        under :func:`bundle_lock`."""

    def open(self, scene_id: str, verify: bool = False) -> SceneBundle:
        if scene_id in self.written_elsewhere and not self.exists(scene_id):
            raise SceneNotFoundError(f"no scene {scene_id!r} in store {self.root} yet")
        return super().open(scene_id, verify)

    def reading(self, scene_id: str) -> contextlib.AbstractContextManager[None]:
        """Held while a scene is loaded: the lock of the process that writes it, if any."""
        if scene_id in self.written_elsewhere:
            return bundle_lock(self.root / LIVE_DIR / scene_id / BUNDLE_LOCK)
        return contextlib.nullcontext()

    def guard(self, scene_id: str) -> threading.RLock:
        """The per-scene lock between loading and writing."""
        with self._guards_lock:
            return self._guards.setdefault(scene_id, threading.RLock())

    def write(
        self,
        scene_id: str,
        files: Mapping[str, FileSource],
        manifest: Mapping[str, Any],
        hook: Callable[[str], None] | None = None,
    ) -> SceneBundle:
        with self.guard(scene_id):
            return super().write(scene_id, files, manifest, hook)

    def delete(self, scene_id: str) -> None:
        with self.guard(scene_id):
            super().delete(scene_id)


def _on_fresh_thread(fn: Callable[[], Scene]) -> Scene:
    """Run ``fn`` on a new thread and return its result (or raise its exception).

    On the 2-core build machines a thread that loaded a field was measured slow at small field
    evaluations afterwards (torch's OpenMP ``embedding_bag``: ~8 ms instead of ~1 ms for one
    point), while fresh threads were not; so loads never run on a query worker.
    """
    box: dict[str, Scene | BaseException] = {}
    ctx = contextvars.copy_context()  # the caller's request id, for the load's log lines

    def run() -> None:
        try:
            box["value"] = ctx.run(fn)
        except BaseException as exc:
            box["error"] = exc

    t = threading.Thread(target=run, name="topofield-load")
    t.start()
    t.join()
    error = box.get("error")
    if isinstance(error, BaseException):
        raise error
    return cast(Scene, box["value"])


@dataclass
class _Entry:
    scene: Scene
    memory_bytes: int
    loaded_at: float


class SceneRegistry:
    """Loaded scenes by id, LRU-evicted within a count and a memory budget."""

    def __init__(
        self,
        store: ServiceStore,
        pool: EncoderPool,
        device: str = "cpu",
        max_loaded: int = 4,
        memory_budget_bytes: int = 4 << 30,
    ) -> None:
        self.store = store
        self.pool = pool
        self.device = device
        self.max_loaded = max_loaded
        self.memory_budget_bytes = memory_budget_bytes
        self._entries: OrderedDict[str, _Entry] = OrderedDict()
        self._lock = threading.Lock()
        self._listeners: list[Listener] = []
        self.loads = 0
        """Scene loads so far (tests and metrics)."""

    # --- listeners ---------------------------------------------------------------------------
    def add_listener(self, fn: Listener) -> None:
        """Call ``fn(event, scene_id, scene)`` on ``created`` / ``changed`` / ``deleted``."""
        self._listeners.append(fn)

    def notify(self, event: SceneEvent, scene_id: str, scene: Scene | None = None) -> None:
        """Tell the listeners (errors are logged, never raised)."""
        for fn in self._listeners:
            try:
                fn(event, scene_id, scene)
            except Exception:
                log.exception("scene listener failed on %s %s", event, scene_id)

    # --- access ------------------------------------------------------------------------------
    def peek(self, scene_id: str) -> Scene | None:
        """The loaded scene (marked as used), or None; never loads."""
        with self._lock:
            entry = self._entries.get(scene_id)
            if entry is None:
                return None
            self._entries.move_to_end(scene_id)
            return entry.scene

    def get(self, scene_id: str) -> Scene:
        """The scene, loading it if needed (blocking: call from a worker thread)."""
        scene = self.peek(scene_id)
        if scene is not None:
            return scene
        validate_scene_id(scene_id)
        with self.store.guard(scene_id):
            scene = self.peek(scene_id)  # another thread loaded it while we waited
            if scene is not None:
                return scene
            scene = self._load(scene_id)
            self._insert(scene_id, scene)
        self.notify("loaded", scene_id, scene)
        return scene

    async def aget(self, scene_id: str) -> Scene:
        """The scene; loads in a worker thread when it is not in memory."""
        scene = self.peek(scene_id)
        if scene is not None:
            return scene
        return await run_in_threadpool(self.get, scene_id)

    def _load(self, scene_id: str) -> Scene:
        t0 = time.perf_counter()
        with self.store.reading(scene_id):
            scene = _on_fresh_thread(
                lambda: Scene.load(self.store, scene_id, device=self.device, pool=self.pool)
            )
        self.loads += 1
        log.info(
            "loaded scene %s (revision %d, %.1f MB) in %.2f s",
            scene_id,
            scene.revision,
            scene.memory_bytes / 1e6,
            time.perf_counter() - t0,
        )
        return scene

    def _insert(self, scene_id: str, scene: Scene) -> None:
        with self._lock:
            self._entries[scene_id] = _Entry(scene, scene.memory_bytes, time.time())
            self._entries.move_to_end(scene_id)
            self._evict()

    def _evict(self) -> None:
        def over() -> bool:
            total = sum(e.memory_bytes for e in self._entries.values())
            return len(self._entries) > self.max_loaded or total > self.memory_budget_bytes

        while len(self._entries) > 1 and over():
            old, _ = self._entries.popitem(last=False)
            log.info("unloaded scene %s (least recently used)", old)

    # --- changes -----------------------------------------------------------------------------
    def reload(self, scene_id: str, warm: bool = False) -> Scene:
        """Load the scene's current bundle and swap it in for the loaded one (after a rebuild).
        Requests that hold the old scene finish on it. ``warm``: build what its first queries
        would (:meth:`Scene.warm`) before it is swapped in (a live scene's snapshots, swapped
        in while queries come)."""
        with self.store.guard(scene_id):
            scene = self._load(scene_id)
            if warm:
                scene.warm()
            self._insert(scene_id, scene)
        self.notify("changed", scene_id, scene)
        return scene

    def unload(self, scene_id: str) -> bool:
        """Drop a scene from memory; it loads again on next use. Returns whether it was loaded."""
        with self._lock:
            return self._entries.pop(scene_id, None) is not None

    def loaded(self) -> dict[str, int]:
        """Loaded scene ids (least recently used first) -> memory bytes."""
        with self._lock:
            return {k: e.memory_bytes for k, e in self._entries.items()}

    def clear(self) -> None:
        """Unload everything."""
        with self._lock:
            self._entries.clear()
