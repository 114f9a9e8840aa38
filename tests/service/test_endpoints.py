"""The scene-endpoint base both transports specialise (zenoh bridge, ROS 2 node), on a real
zenoh session on loopback (multicast off) and a real registry over an empty store: scenes
declared and undeclared as the registry says, robots admitted up to the limit, poses of one
robot coalesced (the newest wins), the session closed only when the endpoints opened it."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import zenoh

from tests.service.live import free_port, wait_until
from topofield.scene import DEFAULT_POOL, Scene
from topofield_client.zenoh import make_config
from topofield_service.endpoints import SceneEndpoints
from topofield_service.registry import SceneEvent, SceneRegistry, ServiceStore
from topofield_service.settings import Settings


class Recorder(SceneEndpoints[list[str], str]):
    """Endpoints that declare one queryable per scene and record what happens to them."""

    def __init__(
        self,
        settings: Settings,
        store: ServiceStore,
        registry: SceneRegistry,
        pool: ThreadPoolExecutor,
        session: zenoh.Session,
    ) -> None:
        super().__init__(settings, store, registry, pool, session, max_robots=2)
        self.events: list[tuple[str, str]] = []
        self.refused: list[str] = []
        self.answered: list[tuple[str, str, str]] = []
        self.entered = threading.Event()
        self.release = threading.Event()
        self.release.set()
        self.entities: dict[str, zenoh.Queryable[None]] = {}

    def _declare_scene(self, scene_id: str) -> list[str]:
        assert self.session is not None
        self.entities[scene_id] = self.session.declare_queryable(f"t/{scene_id}", lambda q: None)
        self.events.append(("declared", scene_id))
        return [scene_id]

    def _undeclare_scene(self, entities: list[str]) -> None:
        for scene_id in entities:
            self.entities.pop(scene_id).undeclare()
            self.events.append(("undeclared", scene_id))

    def _scene_event(self, event: SceneEvent, scene: Scene | None) -> None:
        self.events.append((event, ""))

    def refuse(self, cause: str) -> None:
        self.refused.append(cause)

    def _answer_pose(self, scene_id: str, robot: str, pose: str) -> None:
        self.entered.set()
        assert self.release.wait(30)
        self.answered.append((scene_id, robot, pose))


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    s = zenoh.open(make_config("peer", listen=[f"tcp/127.0.0.1:{free_port()}"], gossip=False))
    yield s
    if not s.is_closed():
        s.close()


@pytest.fixture
def endpoints(tmp_path: Path, session: zenoh.Session) -> Iterator[Recorder]:
    settings = Settings(store_path=tmp_path / "store")
    store = ServiceStore(settings.store_path)
    registry = SceneRegistry(store, DEFAULT_POOL)
    with ThreadPoolExecutor(2) as pool:
        e = Recorder(settings, store, registry, pool, session)
        e.start()
        yield e
        e.release.set()
        e.close()


def test_scenes_follow_the_registry(endpoints: Recorder) -> None:
    registry = endpoints.registry
    registry.notify("created", "a")
    registry.notify("changed", "a")  # declared once
    assert endpoints.scenes() == ["a"]
    assert endpoints.events == [("declared", "a"), ("created", ""), ("changed", "")]
    registry.notify("deleted", "a")
    assert endpoints.scenes() == [] and endpoints.entities == {}
    assert endpoints.events[-1] == ("undeclared", "a")


def test_close_undeclares_but_keeps_a_session_it_was_given(
    endpoints: Recorder, session: zenoh.Session
) -> None:
    endpoints.registry.notify("created", "b")
    endpoints.close()
    assert endpoints.scenes() == [] and endpoints.events[-1] == ("undeclared", "b")
    assert not session.is_closed()  # not the endpoints' to close


def test_robots_beyond_the_limit_are_refused(endpoints: Recorder) -> None:
    endpoints.registry.notify("created", "a")
    for robot in ("r1", "r2", "r3"):
        endpoints._keep_pose("a", robot, f"{robot} pose")
    wait_until(lambda: {r for _, r, _ in endpoints.answered} == {"r1", "r2"}, 30)
    assert endpoints.refused == ["a: more than 2 robots"]
    endpoints._keep_pose("a", "r1", "r1 again")  # a robot it follows still is
    wait_until(lambda: ("a", "r1", "r1 again") in endpoints.answered, 30)
    assert all(r != "r3" for _, r, _ in endpoints.answered)
    endpoints.registry.notify("deleted", "a")  # a deleted scene forgets its robots
    endpoints._keep_pose("a", "r3", "r3 again")
    wait_until(lambda: ("a", "r3", "r3 again") in endpoints.answered, 30)
    assert endpoints.refused == ["a: more than 2 robots"]


def test_poses_of_one_robot_coalesce(endpoints: Recorder) -> None:
    endpoints.release.clear()
    endpoints._keep_pose("a", "r1", "first")
    assert endpoints.entered.wait(30)  # a worker is answering the first pose
    for pose in ("second", "third", "newest"):
        endpoints._keep_pose("a", "r1", pose)
    endpoints.release.set()
    wait_until(lambda: len(endpoints.answered) == 2, 30)
    assert endpoints.answered == [("a", "r1", "first"), ("a", "r1", "newest")]
