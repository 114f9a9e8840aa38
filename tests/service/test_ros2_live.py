"""Live scenes fed over ROS 2 (issue 26): a real service with its ROS 2 node on loopback, robots
that publish their camera's frames as a ROS 2 robot does (``topofield_client.ros2.Ros2Camera``:
colour, depth, camera info on the rmw_zenoh keys, the pose on ``/tf``). A live scene created
over HTTP trains on them; with ``ros2_live_start`` a robot's first frames start one (at most
``max_live_scenes``); both finish into bundles that load. With an API token, a peer without
zenoh credentials can neither feed a live scene nor start one."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import zenoh

from tests.service.live import free_port, serving, wait_until
from tests.service.test_live_scenes import SETTINGS as LIVE_SETTINGS
from tests.zenoh_wait import REGION_PROBE, wait_for_queryable, wait_for_subscriber
from topofield.live import LIVE_DIR
from topofield.scan.formats import read_native
from topofield.scene import Scene
from topofield.store import SceneStore
from topofield_client.models import LiveSettings
from topofield_client.ros2 import Ros2Camera
from topofield_client.zenoh import make_config
from topofield_service.app import create_app
from topofield_service.settings import Settings

SETTINGS = LIVE_SETTINGS
"""The live settings of tests/service/test_live_scenes.py (a short training)."""
"""A small live scene (as tests/service/test_live_scenes.py has it)."""
FRAMES = 16
"""Frames of the small scan the first robot streams (its first rooms)."""
TOKEN = "ros2-live-token-5d1e0a77"
USER, PASSWORD = "robot1", "correct-horse-battery-9"


def _ros2(**extra: Any) -> dict[str, Any]:
    """The service settings of a ROS 2 node with live frames on a loopback endpoint."""
    return {
        "zenoh_listen": [f"tcp/127.0.0.1:{free_port()}"],
        "zenoh_multicast": False,
        "ros2_enabled": True,
        "ros2_frames": True,
        "ros2_frame_period_s": 1e-6,  # no rate limit: the robots send what the test needs
        "ros2_frames_per_update": 4,
        **extra,
    }


@contextmanager
def _serving(root: Path, token: str | None = None, **settings: Any) -> Iterator[tuple[str, Any]]:
    """A service over the store at ``root``/store (nothing preloaded) for the ``with`` block:
    its base URL and its state."""
    app = create_app(
        Settings(
            store_path=root / "store",
            api_token=token,
            preload_scenes=[],
            port=free_port(),
            **settings,
        )
    )
    with serving(app) as base:
        yield base, app.state.topofield


class _Robot:
    """A robot streaming frames of a scan on one zenoh session."""

    def __init__(self, session: zenoh.Session, ros2: Any, scene: str, robot: str) -> None:
        self.camera = Ros2Camera(session, scene, robot)
        self.ros2, self.slot = ros2, (scene, robot)
        for topic in ("depth", "tf"):
            wait_for_subscriber(session, self.camera.keys[topic])

    def send(self, scan: Any, indices: range, labels: bool = True, burst: bool = False) -> None:
        """Each frame published, then waited for until the node has taken it; ``burst``: all
        at once (the node queues the depth images it has not taken yet)."""
        if labels:
            self.camera.publish_labels({i.id: i.label for i in scan.instance_table if i.id > 0})
        for i in indices:
            f = scan[i]
            h, w = f.depth.shape
            depth = np.clip(np.round(np.nan_to_num(f.depth) * 1000), 0, 65535).astype("<u2")
            k = f.intrinsics
            before = self.ros2.frames_taken
            self.camera.publish_frame(
                np.ascontiguousarray(f.rgb, dtype=np.uint8).tobytes(),
                depth.tobytes(),
                w,
                h,
                (k.fx, k.fy, k.cx, k.cy),
                np.asarray(f.pose, dtype=np.float64).reshape(16).tolist(),
                stamp=100.0 + i,
                instances=None if f.instances is None else f.instances.astype("<u2").tobytes(),
            )
            if burst:
                continue
            try:
                wait_until(lambda b=before: self.taken(b), 30)
            except AssertionError:
                raise AssertionError(
                    f"frame {i} of {self.slot} not taken; refusals: {dict(self.ros2.refusals)}, "
                    f"camera: {sorted(self.ros2._camera.get(self.slot, {}))}"
                ) from None

    def taken(self, before: int) -> bool:
        cam = self.ros2._camera.get(self.slot, {})
        return bool(self.ros2.frames_taken > before and not cam.get("busy", True))


def _regions(tm: dict[str, Any]) -> list[dict[str, Any]]:
    return [v for v in tm["vertices"] if v["node_type"] == "region"]


@pytest.mark.timeout(420)
def test_ros2_frames_train_live_scenes(small_scan_dir: Path, tmp_path: Path) -> None:
    scan = read_native(small_scan_dir)
    settings = _ros2(ros2_live_start=True, ros2_live=LiveSettings(**SETTINGS), max_live_scenes=2)
    with (
        _serving(tmp_path, **settings) as (base, state),
        httpx.Client(base_url=base, timeout=120) as http,
    ):
        ros2 = state.ros2
        r = http.post("/v1/scenes", json={"scene_id": "grow", "live": SETTINGS})
        assert r.status_code == 201, r.text
        endpoint = state.settings.zenoh_listen[0]
        session = zenoh.open(make_config("peer", connect=[endpoint], multicast=False))
        try:
            # a live scene created over HTTP, its frames from a robot's camera
            _Robot(session, ros2, "grow", "r1").send(scan, range(FRAMES))
            live = wait_until(
                lambda: (
                    (s := http.get("/v1/scenes/grow/live").json())["frames_received"] == FRAMES
                    and s
                ),
                60,
            )
            assert live["state"] in ("loading", "waiting", "training"), live

            def region_vertices() -> list[dict[str, Any]]:
                r = http.get("/v1/scenes/grow/topomap")
                return _regions(r.json()) if r.status_code == 200 else []

            assert wait_until(region_vertices, 180, interval=0.2)
            # a robot's first frames start a live scene of an unknown id (ros2_live_start)
            assert http.get("/v1/scenes/roamer/live").status_code == 404
            # 7 frames at once: the node queues them, and a live scene takes each as it comes
            # (ros2_frames_per_update is 4)
            _Robot(session, ros2, "roamer", "r2").send(scan, range(7), burst=True)
            started = wait_until(
                lambda: (
                    (r := http.get("/v1/scenes/roamer/live")).status_code == 200
                    and r.json()["frames_received"] == 7
                    and r.json()
                ),
                60,
            )
            assert started["scene_id"] == "roamer"
            # two live scenes train: the limit (max_live_scenes) refuses a third
            crowd = Ros2Camera(session, "crowd", "r3")
            wait_for_subscriber(session, crowd.keys["depth"])
            f = scan[0]
            h, w = f.depth.shape
            depth = (np.nan_to_num(f.depth) * 1000).astype("<u2").tobytes()
            k = f.intrinsics
            pose = np.asarray(f.pose).reshape(16).tolist()
            crowd.publish_frame(f.rgb.tobytes(), depth, w, h, (k.fx, k.fy, k.cx, k.cy), pose, 5.0)

            def limit_refused() -> bool:
                return any(
                    c.startswith("crowd/r3") and "max_live_scenes" in c for c in ros2.refusals
                )

            try:
                wait_until(limit_refused, 30)
            except AssertionError:
                raise AssertionError(f"refusals: {dict(ros2.refusals)}") from None
            assert http.get("/v1/scenes/crowd/live").status_code == 404
        finally:
            session.close()
        wait_until(lambda: http.get("/v1/scenes/roamer/live").json()["steps"] > 0, 120, 0.2)
        for scene, frames in (("grow", FRAMES), ("roamer", 7)):
            done = http.post(f"/v1/scenes/{scene}/finish")
            assert done.status_code == 200, done.text
            assert done.json()["state"] == "finished" and done.json()["frames_trained"] == frames
    store = SceneStore(tmp_path / "store")
    for scene, frames in (("grow", FRAMES), ("roamer", 7)):
        loaded = Scene.load(store, scene)  # the final bundles load like any other
        assert loaded.manifest.metrics["live"]["finished"] is True
        assert loaded.manifest.scan.frames == frames
        assert not (tmp_path / "store" / LIVE_DIR / scene).exists()
    assert Scene.load(store, "grow").topomap.regions()


@pytest.fixture
def guarded(scene_store: Path, tmp_path: Path) -> Iterator[tuple[str, Any, zenoh.Session]]:
    """A service with an API token and zenoh users, live frames and ``ros2_live_start``; and a
    stranger: a peer without credentials that the service connects to itself (a listener with
    users refuses peers without credentials; an outgoing link is the one way in)."""
    shutil.copytree(scene_store, tmp_path / "store")
    users = tmp_path / "zenoh-users.txt"
    users.write_text(f"{USER}:{PASSWORD}\n")
    stranger_at = f"tcp/127.0.0.1:{free_port()}"
    stranger = zenoh.open(make_config("peer", listen=[stranger_at], multicast=False))
    settings = _ros2(
        zenoh_enabled=True,
        zenoh_connect=[stranger_at],
        zenoh_users_file=users,
        ros2_live_start=True,
        ros2_live=LiveSettings(**SETTINGS),
        ros2_frames_per_update=1,
    )
    try:
        with _serving(tmp_path, TOKEN, **settings) as (base, state):
            yield base, state, stranger
    finally:
        stranger.close()


def test_ros2_live_frames_need_credentials_where_the_token_is_set(
    guarded: tuple[str, Any, zenoh.Session], small_scan_dir: Path
) -> None:
    base, state, stranger = guarded
    scan = read_native(small_scan_dir)
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=base, timeout=120, headers=auth) as http:
        r = http.post("/v1/scenes", json={"scene_id": "guarded", "live": SETTINGS})
        assert r.status_code == 201, r.text
        # what HTTP refuses without the token ...
        frames = httpx.post(f"{base}/v1/scenes/guarded/frames", json={"frames": []})
        assert frames.status_code == 401, frames.text
        # ... ROS 2 refuses to a peer without credentials: neither the live scene nor an
        # unknown id (ros2_live_start) hears its frames
        wait_for_queryable(stranger, "topofield/small/regions", REGION_PROBE)
        taken, refused = state.ros2.frames_taken, dict(state.ros2.refusals)
        f = scan[0]
        h, w = f.depth.shape
        depth = (np.nan_to_num(f.depth) * 1000).astype("<u2").tobytes()
        k = f.intrinsics
        pose = np.asarray(f.pose).reshape(16).tolist()
        for scene in ("guarded", "intruder"):
            cam = Ros2Camera(stranger, scene, "evil")
            cam.publish_frame(f.rgb.tobytes(), depth, w, h, (k.fx, k.fy, k.cx, k.cy), pose, 1.0)
        # the puts went before this query on the same link: its answer comes after them
        wait_for_queryable(stranger, "topofield/small/regions", REGION_PROBE)
        assert state.ros2.frames_taken == taken and dict(state.ros2.refusals) == refused
        assert not any(slot[1] == "evil" for slot in state.ros2._camera)
        assert http.get("/v1/scenes/guarded/live").json()["frames_received"] == 0
        assert http.get("/v1/scenes/intruder/live").status_code == 404
        # a robot with credentials feeds the live scene
        endpoint = state.settings.zenoh_listen[0]
        robot = zenoh.open(
            make_config("peer", connect=[endpoint], multicast=False, user=USER, password=PASSWORD)
        )
        try:
            _Robot(robot, state.ros2, "guarded", "r1").send(scan, range(2))
        finally:
            robot.close()
        wait_until(lambda: http.get("/v1/scenes/guarded/live").json()["frames_received"] == 2, 60)
        assert http.delete("/v1/scenes/guarded").status_code == 204  # its trainer stopped


def test_ros2_live_settings_are_checked(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pydantic import ValidationError

    base: dict[str, Any] = {"store_path": tmp_path / "s"}
    node = {**base, "ros2_enabled": True, "ros2_frames": True, "ros2_live_start": True}
    with pytest.raises(ValidationError, match="ros2_live_start needs ros2_enabled"):
        Settings(**base, ros2_live_start=True)
    with pytest.raises(ValidationError, match="max_live_scenes >= 1"):
        Settings(**node, max_live_scenes=0)
    monkeypatch.setenv("TOPOFIELD_ROS2_LIVE", '{"snapshot_seconds": 2, "min_steps": 0}')
    live = Settings(**node).ros2_live
    assert (live.snapshot_seconds, live.min_steps, live.preset) == (2, 0, "cpu")
    monkeypatch.setenv("TOPOFIELD_ROS2_LIVE", '{"snapshot_seconds": -1}')
    with pytest.raises(ValidationError, match="snapshot_seconds"):
        Settings(**node)
