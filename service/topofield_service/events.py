"""Server-sent events for dashboards: ``GET /v1/scenes/{id}/events``.

:class:`EventHub` collects what happens to scenes from the service's parts — map revisions
(the registry's ``created`` / ``changed`` / ``deleted``), jobs (state changes and progress, at
most :attr:`EventHub.progress_interval` apart per job) and robots (each pose the zenoh bridge
answers with a region) — and hands each event to the streams open on that scene.

Producers run on any thread (job workers, zenoh callbacks); events cross to the event loop with
``call_soon_threadsafe``. Every stream has its own bounded queue: a client that does not read
loses its oldest events (a ``dropped`` event says how many), never the service's memory.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any

from topofield.scene import Scene
from topofield_service.jobs import Job

__all__ = ["EventHub", "Subscriber", "format_event"]

log = logging.getLogger(__name__)


def format_event(event: str, data: Any, event_id: int | None = None) -> str:
    """One SSE message (``event:``, ``id:``, one ``data:`` line of compact JSON)."""
    head = f"event: {event}\n"
    if event_id is not None:
        head += f"id: {event_id}\n"
    return head + f"data: {json.dumps(data, separators=(',', ':'))}\n\n"


@dataclass(eq=False)
class Subscriber:
    """One open stream: its scene and its bounded queue of formatted messages."""

    scene_id: str
    queue: asyncio.Queue[str]
    dropped: int = 0
    """Events lost because the client read too slowly (reported, then reset)."""


@dataclass
class _SceneState:
    revision: int | None = None
    map_revision: int | None = None
    robots: dict[str, dict[str, Any]] = field(default_factory=dict)


class EventHub:
    """Fan-out of scene events to the streams of their scene."""

    def __init__(self, queue_size: int = 256, progress_interval: float = 0.2) -> None:
        self.queue_size = queue_size
        self.progress_interval = progress_interval
        """Seconds between two progress events of one job (state changes always go out)."""
        self.loop: asyncio.AbstractEventLoop | None = None
        self._subs: dict[str, set[Subscriber]] = {}
        self._scenes: dict[str, _SceneState] = {}
        self._last_progress: dict[str, float] = {}
        self._seq = 0
        self._lock = threading.Lock()
        self.published = 0
        """Events published so far (tests)."""

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """The event loop the streams run on (set by the lifespan)."""
        self.loop = loop

    # --- streams (event loop) ----------------------------------------------------------------
    def subscribe(self, scene_id: str) -> Subscriber:
        sub = Subscriber(scene_id, asyncio.Queue(self.queue_size))
        with self._lock:
            self._subs.setdefault(scene_id, set()).add(sub)
        return sub

    def unsubscribe(self, sub: Subscriber) -> None:
        with self._lock:
            subs = self._subs.get(sub.scene_id)
            if subs is not None:
                subs.discard(sub)
                if not subs:
                    del self._subs[sub.scene_id]

    def subscribers(self, scene_id: str | None = None) -> int:
        """Streams open (on ``scene_id``, or on all scenes)."""
        with self._lock:
            if scene_id is not None:
                return len(self._subs.get(scene_id, ()))
            return sum(len(s) for s in self._subs.values())

    def snapshot(self, scene_id: str) -> dict[str, Any]:
        """What a new stream gets first: the last revision and robot states the hub saw."""
        with self._lock:
            st = self._scenes.get(scene_id, _SceneState())
            return {
                "revision": st.revision,
                "map_revision": st.map_revision,
                "robots": list(st.robots.values()),
            }

    async def stream(
        self,
        scene_id: str,
        hello: Callable[[dict[str, Any]], dict[str, Any]],
        heartbeat: float,
        max_seconds: float,
    ) -> AsyncIterator[str]:
        """The messages of one stream: ``retry``, ``hello`` (``hello(snapshot)``), then the
        scene's events with a comment line every ``heartbeat`` seconds of quiet; ends after
        ``max_seconds`` (an ``EventSource`` reconnects by itself) or when the client goes."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + max_seconds
        sub = self.subscribe(scene_id)  # before the snapshot: nothing falls between the two
        try:
            yield "retry: 1000\n\n"
            yield format_event("hello", hello(self.snapshot(scene_id)))
            while True:
                remaining = deadline - loop.time()
                if remaining <= 0:
                    yield format_event("bye", {"reason": "stream time limit; reconnect"})
                    return
                try:
                    message = await asyncio.wait_for(
                        sub.queue.get(), timeout=min(heartbeat, remaining)
                    )
                except TimeoutError:
                    yield f": heartbeat {time.time():.0f}\n\n"
                    continue
                if sub.dropped:
                    n, sub.dropped = sub.dropped, 0
                    yield format_event("dropped", {"count": n})
                yield message
        finally:
            self.unsubscribe(sub)

    # --- producers (any thread) --------------------------------------------------------------
    def publish(self, scene_id: str, event: str, data: Any) -> None:
        """Send ``event`` to the streams of ``scene_id`` (from any thread)."""
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        with self._lock:
            if not self._subs.get(scene_id):
                return
            self._seq += 1
            message = format_event(event, data, self._seq)
        try:
            loop.call_soon_threadsafe(self._deliver, scene_id, message)
        except RuntimeError:  # the loop closed meanwhile
            return

    def _deliver(self, scene_id: str, message: str) -> None:
        with self._lock:
            subs = list(self._subs.get(scene_id, ()))
        for sub in subs:
            if sub.queue.full():
                sub.queue.get_nowait()
                sub.dropped += 1
            sub.queue.put_nowait(message)
        self.published += 1

    def on_scene(self, event: str, scene_id: str, scene: Scene | None) -> None:
        """Registry listener: a scene created, changed (a new map revision) or deleted."""
        data: dict[str, Any] = {"scene_id": scene_id, "change": event}
        with self._lock:
            if event == "deleted":
                self._scenes.pop(scene_id, None)
            elif scene is not None:
                st = self._scenes.setdefault(scene_id, _SceneState())
                st.revision = scene.revision
                st.map_revision = scene.topomap.meta.revision if scene.topomap else None
                data.update(revision=st.revision, map_revision=st.map_revision)
        self.publish(scene_id, "map", data)

    def on_job(self, job: Job) -> None:
        """Job listener: state changes always, progress at most every ``progress_interval``."""
        now = time.monotonic()
        with self._lock:
            last = self._last_progress.get(job.id)
            if job.state == "running" and last is not None and now - last < self.progress_interval:
                return
            self._last_progress[job.id] = now
            if job.state not in ("queued", "running"):
                self._last_progress.pop(job.id, None)
        self.publish(job.scene_id, "job", job.public().model_dump(mode="json"))

    def on_robot(self, scene_id: str, answer: dict[str, Any]) -> None:
        """Zenoh bridge listener: a robot's pose answered with its region (``RobotRegion``)."""
        with self._lock:
            st = self._scenes.setdefault(scene_id, _SceneState())
            st.robots[str(answer.get("robot"))] = answer
            if len(st.robots) > 1024:  # robots come and go: keep the newest
                st.robots.pop(next(iter(st.robots)))
        self.publish(scene_id, "robot", answer)
