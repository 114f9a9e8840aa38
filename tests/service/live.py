"""A real service for the tests: uvicorn in a thread on a loopback port, zenoh on a loopback
endpoint (multicast scouting off), over a copy of the session's scene store. Started once per
test run and shared by tests/service and tests/clients."""

from __future__ import annotations

import base64
import json
import shutil
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import uvicorn

from topofield_service.app import create_app
from topofield_service.settings import Settings

__all__ = [
    "Live",
    "copy_scene",
    "find_plannable",
    "free_port",
    "frames_payload",
    "get_live",
    "serve_refused",
    "serving",
    "serving_store",
    "stop_live",
    "wait_job",
    "wait_process_ready",
    "wait_ready",
    "wait_until",
]

MAX_POINTS = 5000
MAX_IMAGE_BYTES = 2_000_000
MAX_BODY_BYTES = 16_000_000


def free_port() -> int:
    """A free TCP port on the loopback interface."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(predicate: Any, timeout: float, interval: float = 0.05) -> Any:
    """Poll ``predicate()`` until truthy (returned) or raise AssertionError after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not met within {timeout} s")
        time.sleep(interval)


def wait_job(http: Any, job_id: str, timeout: float = 120) -> dict[str, Any]:
    """Poll ``GET /v1/jobs/{job_id}`` with ``http`` (an ``httpx.Client`` on a service's base URL,
    with whatever auth it needs) until the job has left ``queued`` and ``running``; the job."""

    def done() -> dict[str, Any] | None:
        job: dict[str, Any] = http.get(f"/v1/jobs/{job_id}").json()
        return job if job["state"] not in ("queued", "running") else None

    return wait_until(done, timeout, interval=0.1)


@dataclass
class Live:
    """The running service."""

    root: Path
    settings: Settings
    app: Any
    server: uvicorn.Server
    thread: threading.Thread

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.settings.port}"

    @property
    def zenoh_endpoint(self) -> str:
        return self.settings.zenoh_listen[0]

    @property
    def store(self) -> Path:
        return Path(self.settings.store_path)

    @property
    def state(self) -> Any:
        return self.app.state.topofield


_LIVE: Live | None = None
_LOCK = threading.Lock()


def wait_ready(base_url: str, timeout: float = 120) -> None:
    """Wait until ``/readyz`` answers 200 (the scenes of the store preloaded)."""
    import httpx

    def ready() -> bool:
        try:
            return httpx.get(f"{base_url}/readyz", timeout=5).status_code == 200
        except httpx.TransportError:
            return False

    wait_until(ready, timeout, interval=0.05)


def start_server(app: Any, port: int) -> tuple[uvicorn.Server, threading.Thread]:
    """uvicorn serving ``app`` on 127.0.0.1:``port`` in a thread, started."""
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on")
    )
    thread = threading.Thread(target=server.run, name=f"uvicorn-{port}", daemon=True)
    thread.start()
    wait_until(lambda: server.started or not thread.is_alive(), 120)
    assert server.started, "uvicorn did not start"
    return server, thread


@contextmanager
def serving(app: Any, *, ready: bool = True) -> Iterator[str]:
    """``app`` (made by ``create_app``, or the ``Settings`` to make it from) served by uvicorn
    on its settings' loopback port for the ``with`` block; yields the base URL, once
    ``/readyz`` answers 200 when ``ready``. The server is stopped when the block ends."""
    if isinstance(app, Settings):
        app = create_app(app)
    port = app.state.settings.port
    server, thread = start_server(app, port)
    base = f"http://127.0.0.1:{port}"
    try:
        if ready:
            wait_ready(base)
        yield base
    finally:
        server.should_exit = True
        thread.join(60)


@contextmanager
def serving_store(root: Path, token: str | None = None, **settings: Any) -> Iterator[str]:
    """:func:`serving` a service over the store at ``root``/store (empty unless the caller
    filled it; nothing preloaded), with API token ``token`` and any other ``settings`` on a
    free port; yields the base URL."""
    kw: dict[str, Any] = {"store_path": root / "store", "api_token": token, "preload_scenes": []}
    with serving(Settings(**{**kw, "port": free_port(), **settings})) as base:
        yield base


def wait_process_ready(base_url: str, alive: Callable[[], None], timeout: float = 120) -> None:
    """Wait until a service in another process answers ``/readyz`` with 200; ``alive()`` is
    called before each try and raises (with the process's output) once it has exited."""
    import httpx

    def ready() -> bool:
        alive()
        try:
            return httpx.get(f"{base_url}/readyz", timeout=2).status_code == 200
        except httpx.TransportError:
            return False

    wait_until(ready, timeout, interval=0.2)


def serve_refused(*args: str, env: dict[str, str]) -> str:
    """``topofield serve ARGS`` with the environment ``env``: asserts it refuses to start with
    exit code 2 (a settings error, before it serves); its stderr."""
    import subprocess
    import sys

    p = subprocess.run(
        [sys.executable, "-m", "topofield.cli", "serve", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    return p.stderr


def get_live(scene_store: Path, root: Path) -> tuple[Live, bool]:
    """The shared service (started on first call); the bool says whether this call started it."""
    global _LIVE
    with _LOCK:
        if _LIVE is not None:
            return _LIVE, False
        store = root / "store"
        shutil.copytree(scene_store, store)
        port = free_port()
        settings = Settings(
            store_path=store,
            host="127.0.0.1",
            port=port,
            scan_root=root,
            zenoh_enabled=True,
            zenoh_listen=[f"tcp/127.0.0.1:{free_port()}"],
            zenoh_multicast=False,
            ros2_enabled=True,
            ros2_frames=True,
            ros2_frame_period_s=0.05,
            ros2_frames_per_update=2,
            max_points_per_request=MAX_POINTS,
            max_image_bytes=MAX_IMAGE_BYTES,
            max_body_bytes=MAX_BODY_BYTES,
            job_workers=1,
            mcp_http_enabled=True,
        )
        app = create_app(settings)
        server, thread = start_server(app, port)
        wait_ready(f"http://127.0.0.1:{port}")
        _LIVE = Live(root, settings, app, server, thread)
        return _LIVE, True


def stop_live() -> None:
    """Shut the shared service down."""
    global _LIVE
    with _LOCK:
        if _LIVE is None:
            return
        _LIVE.server.should_exit = True
        _LIVE.thread.join(60)
        _LIVE = None


def frames_payload(
    scan_dir: Path, indices: list[int]
) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """Frames of a native scan as the frames endpoint takes them, and the instance labels."""
    meta = json.loads((scan_dir / "scan.json").read_text())
    poses = [
        [float(x) for x in line.split()]
        for line in (scan_dir / "poses.txt").read_text().splitlines()
    ]
    labels = {
        k: v["label"] for k, v in json.loads((scan_dir / "instances.json").read_text()).items()
    }

    def b64(p: Path) -> str:
        return base64.b64encode(p.read_bytes()).decode()

    frames = []
    for i in indices:
        name = meta["frames"][i]
        frames.append(
            {
                "name": name,
                "rgb_base64": b64(scan_dir / "rgb" / f"{name}.png"),
                "depth_base64": b64(scan_dir / "depth" / f"{name}.png"),
                "depth_scale": meta["depth_scale"],
                "pose": poses[i],
                "intrinsics": {k: meta["intrinsics"][k] for k in ("fx", "fy", "cx", "cy")},
                "instances_base64": b64(scan_dir / "instances" / f"{name}.png"),
            }
        )
    return frames, labels


def find_plannable(scene: Any) -> tuple[list[float], int, str]:
    """(start, goal object id, goal text) that the library plans in-process on ``scene``."""
    from topofield.errors import PlanningError

    tm, planner = scene.topomap, scene.planner()
    for o in tm.objects():
        r = tm.region_of_object(o.id)
        if r is None:
            continue
        start = [float(x) for x in r.bbox_center]
        try:
            planner.plan(start, o.id)
        except PlanningError:
            continue
        return start, o.id, f"{o.class_name} in the {r.class_name}"
    raise AssertionError("the test scene's map has no object the planner can reach")


def copy_scene(store_root: Path, src: str, dst: str) -> None:
    """Scene ``src`` of the store at ``store_root`` copied as a new scene ``dst`` (its own
    bundle, written atomically), for tests that change a scene without touching ``src``."""
    from topofield.store import SceneStore

    store = SceneStore(store_root)
    bundle = store.open(src)

    def copier(path: Path) -> Any:
        return lambda out: shutil.copyfile(path, out)

    files = {name: copier(bundle.path / name) for name in bundle.manifest["files"]}
    own = {"schema_version", "scene_id", "created", "updated", "revision", "files"}
    store.write(dst, files, {k: v for k, v in bundle.manifest.items() if k not in own})
