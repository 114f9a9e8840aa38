"""What the zenoh bridge and the ROS 2 node share: scenes served on one zenoh session.

:class:`SceneEndpoints` owns the per-scene life of a transport's zenoh entities (queryables,
subscribers, publishers, liveliness tokens), the transport itself says what they are:

- :meth:`~SceneEndpoints.start` opens the session (or takes one), declares every scene of the
  store and follows the registry: a created or loaded scene is declared, a deleted one
  undeclared; :meth:`~SceneEndpoints.close` undeclares everything and closes the session it
  opened.
- Robots: a robot's puts reach a callback only when zenoh's access control lets them through
  (:func:`topofield_service.zenoh_auth.session_config`: with an API token or zenoh
  authentication, a peer without credentials may not ``put``); then a scene follows at most
  ``max_robots`` robots (None: any number), and the poses of one robot are coalesced (the newest
  wins; zenoh's callback threads only store the bytes, the service's query workers answer).

zenoh calls the callbacks on its own threads: nothing here blocks them or lets an exception out.
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Generic, Protocol, TypeVar

import zenoh

from topofield.scene import Scene
from topofield_service.registry import SceneEvent, SceneRegistry, ServiceStore
from topofield_service.settings import Settings
from topofield_service.zenoh_auth import session_config

__all__ = ["SceneEndpoints", "Undeclarable", "undeclare_quietly"]

log = logging.getLogger(__name__)


class Undeclarable(Protocol):
    """A zenoh entity (queryable, subscriber, publisher, liveliness token)."""

    def undeclare(self) -> None: ...


def undeclare_quietly(entity: Undeclarable) -> None:
    """Undeclare ``entity``; one already gone with its session is no error."""
    try:
        entity.undeclare()
    except Exception:
        log.debug("undeclare failed", exc_info=True)


E = TypeVar("E")
"""What a transport declares for one scene."""
P = TypeVar("P")
"""What a transport keeps of a robot's newest pose until a worker answers it."""


class SceneEndpoints(Generic[E, P]):
    """The scenes of one service process on one zenoh session.

    Subclasses declare a scene's entities (:meth:`_declare_scene`), drop them
    (:meth:`_undeclare_scene`), react to a changed scene (:meth:`_scene_event`) and answer a
    robot's newest pose (:meth:`_answer_pose`).

    Args:
        settings: the service's settings (the session's config comes from its ``zenoh_*``).
        store: the scenes to declare at start.
        registry: the scene registry to follow (and to get scenes from).
        executor: the service's query workers (shared with HTTP).
        session: an open session to use (not closed by :meth:`close`); None: open one.
        max_robots: robots a scene follows at most (their poses beyond are refused); None: any.
    """

    def __init__(
        self,
        settings: Settings,
        store: ServiceStore,
        registry: SceneRegistry,
        executor: ThreadPoolExecutor,
        session: zenoh.Session | None = None,
        max_robots: int | None = None,
    ) -> None:
        self.settings = settings
        self.store = store
        self.registry = registry
        self._pool = executor
        self.session = session
        self._own_session = session is None
        self.max_robots = max_robots
        self._scenes: dict[str, E] = {}
        self._lock = threading.RLock()
        self._robots_seen: dict[str, set[str]] = {}
        """scene -> the robots it follows (only with ``max_robots``)."""
        self._poses: dict[tuple[str, str], P] = {}
        self._pose_busy: set[tuple[str, str]] = set()

    # --- what a transport declares -------------------------------------------------------------
    def _declare_scene(self, scene_id: str) -> E:
        """Declare a scene's entities (called with the lock held, once per scene)."""
        raise NotImplementedError

    def _undeclare_scene(self, entities: E) -> None:
        """Undeclare what :meth:`_declare_scene` declared."""
        raise NotImplementedError

    def _opened(self, session: zenoh.Session) -> None:
        """The session is open, no scene declared yet (node tokens, global subscribers)."""

    def _start_scene(self, scene_id: str) -> None:
        """A scene of the store was declared at start."""

    def _started(self) -> None:
        """Every scene of the store is declared and the registry followed (the log line)."""

    def _closing(self) -> None:
        """The scenes are undeclared; the session is still open (global entities)."""

    def _scene_event(self, event: SceneEvent, scene: Scene | None) -> None:
        """A scene was created, loaded or changed (after it was declared)."""

    def _answer_pose(self, scene_id: str, robot: str, pose: P) -> None:
        """Answer a robot's newest pose (on a query worker)."""
        raise NotImplementedError

    # --- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Open (or take) the session, declare every scene of the store, follow scene changes."""
        if self.session is None:
            self.session = zenoh.open(session_config(self.settings))
        self._opened(self.session)
        for scene_id in self.store.list():
            self.declare(scene_id)
            self._start_scene(scene_id)
        self.registry.add_listener(self._on_scene)
        self._started()

    @property
    def is_open(self) -> bool:
        """Whether the session is open."""
        return self.session is not None and not self.session.is_closed()

    def close(self) -> None:
        """Undeclare everything and close the session (when this opened it)."""
        with self._lock:
            scenes, self._scenes = self._scenes, {}
        for entities in scenes.values():
            self._undeclare_scene(entities)
        self._closing()
        if self._own_session and self.is_open:
            assert self.session is not None
            self.session.close()

    # --- scenes ------------------------------------------------------------------------------
    def scenes(self) -> list[str]:
        """Scene ids with declared entities."""
        with self._lock:
            return sorted(self._scenes)

    def declare(self, scene_id: str) -> None:
        """Declare a scene's entities (once)."""
        assert self.session is not None
        with self._lock:
            if scene_id not in self._scenes:
                self._scenes[scene_id] = self._declare_scene(scene_id)

    def undeclare(self, scene_id: str) -> None:
        """Stop serving a scene (it was deleted)."""
        with self._lock:
            entities = self._scenes.pop(scene_id, None)
            self._robots_seen.pop(scene_id, None)
        if entities is not None:
            self._undeclare_scene(entities)

    def _on_scene(self, event: SceneEvent, scene_id: str, scene: Scene | None) -> None:
        """The registry's listener."""
        if not self.is_open:
            return
        if event == "deleted":
            self.undeclare(scene_id)
            return
        self.declare(scene_id)
        self._scene_event(event, scene)

    # --- robots ------------------------------------------------------------------------------
    def refuse(self, cause: str) -> None:
        """An input refused for ``cause`` (logged)."""
        log.warning("input refused: %s", cause)

    def _admit(self, scene_id: str, robot: str) -> bool:
        """Whether the scene follows ``robot`` (call with the lock held): the first
        ``max_robots`` robots of a scene are followed, the poses of others refused."""
        if self.max_robots is None:
            return True
        seen = self._robots_seen.setdefault(scene_id, set())
        if robot not in seen:
            if len(seen) >= self.max_robots:
                self.refuse(f"{scene_id}: more than {self.max_robots} robots")
                return False
            seen.add(robot)
        return True

    def _keep_pose(self, scene_id: str, robot: str, pose: P) -> None:
        """zenoh thread: keep a robot's newest pose; a worker answers it (one at a time per
        robot: a burst never queues, the newest wins)."""
        slot = (scene_id, robot)
        with self._lock:
            if not self._admit(scene_id, robot):
                return
            self._poses[slot] = pose
            if slot in self._pose_busy:
                return
            self._pose_busy.add(slot)
        self._pool.submit(self._answer_poses, slot)

    def _answer_poses(self, slot: tuple[str, str]) -> None:
        """Worker: answer the robot's newest pose until no newer one came meanwhile."""
        scene_id, robot = slot
        while True:
            with self._lock:
                if slot not in self._poses:
                    self._pose_busy.discard(slot)
                    return
                pose = self._poses.pop(slot)
            try:
                self._answer_pose(scene_id, robot, pose)
            except Exception:
                log.exception("answering a pose of robot %s in %s failed", robot, scene_id)
