"""A live scene's trainer in its own process (``live_process``, the default): niced, its
finish writes a bundle that loads; killed, the scene is ``failed`` with why and a restart
resumes its frames; the in-process mode (a trainer thread) still works (issue 26)."""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.service.live import free_port, serving, wait_until
from tests.service.test_live_scenes import SETTINGS
from topofield.live import LIVE_DIR
from topofield.scan.formats import read_native
from topofield.scan.replay import frames_body
from topofield.scene import Scene
from topofield.store import SceneStore
from topofield_service.app import create_app
from topofield_service.live import LiveWorker
from topofield_service.live_process import LiveProcess
from topofield_service.settings import Settings

FRAMES = 8


def _app(tmp_path: Path, **settings: Any) -> Any:
    return create_app(
        Settings(
            store_path=tmp_path / "store",
            preload_scenes=[],
            port=free_port(),
            live_checkpoint_seconds=0.2,
            **settings,
        )
    )


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.timeout(240)
def test_a_trainer_process_is_niced_and_its_finish_writes_a_bundle(
    small_scan_dir: Path, tmp_path: Path
) -> None:
    scan = read_native(small_scan_dir)
    app = _app(tmp_path, live_process_nice=7)
    with serving(app) as base, httpx.Client(base_url=base, timeout=120) as http:
        assert http.post("/v1/scenes", json={"scene_id": "p", "live": SETTINGS}).status_code == 201
        worker = app.state.topofield.live.get("p")
        assert isinstance(worker, LiveProcess) and worker.pid is not None
        assert worker.pid != os.getpid() and _alive(worker.pid)
        r = http.post("/v1/scenes/p/frames", json=frames_body(scan, list(range(FRAMES))))
        assert r.status_code == 202 and r.json()["frames_received"] == FRAMES, r.text

        def trained() -> bool:
            live = http.get("/v1/scenes/p/live").json()
            return bool(live["frames_trained"] == FRAMES and live["snapshots"] >= 1)

        wait_until(trained, 120, 0.2)
        # the kernel, not the GIL, puts the trainer behind the queries
        ours = os.getpriority(os.PRIO_PROCESS, 0)
        assert os.getpriority(os.PRIO_PROCESS, worker.pid) == min(19, ours + 7)
        wait_until(lambda: http.get("/v1/scenes/p/topomap").status_code == 200, 60, 0.2)
        done = http.post("/v1/scenes/p/finish")
        assert done.status_code == 200, done.text
        assert done.json()["state"] == "finished" and done.json()["frames_trained"] == FRAMES
        wait_until(lambda: not _alive(worker.pid), 60, 0.1)  # the child exits
        assert http.get("/v1/scenes/p/live").status_code == 404
        assert http.get("/v1/scenes/p").json()["revision"] == done.json()["revision"]
    assert not (tmp_path / "store" / LIVE_DIR / "p").exists()
    scene = Scene.load(SceneStore(tmp_path / "store"), "p")
    assert scene.manifest.metrics["live"]["finished"] is True
    assert scene.manifest.scan.frames == FRAMES and scene.topomap is not None


@pytest.mark.timeout(300)
def test_a_killed_trainer_fails_its_scene_and_a_restart_resumes_it(
    small_scan_dir: Path, tmp_path: Path
) -> None:
    scan = read_native(small_scan_dir)
    app = _app(tmp_path)
    with serving(app) as base, httpx.Client(base_url=base, timeout=120) as http:
        assert http.post("/v1/scenes", json={"scene_id": "k", "live": SETTINGS}).status_code == 201
        r = http.post("/v1/scenes/k/frames", json=frames_body(scan, list(range(FRAMES))))
        assert r.status_code == 202, r.text
        wait_until(lambda: http.get("/v1/scenes/k/live").json()["steps"] > 0, 120, 0.2)
        worker = app.state.topofield.live.get("k")
        assert isinstance(worker, LiveProcess) and worker.pid is not None
        os.kill(worker.pid, signal.SIGKILL)

        def failed() -> dict[str, Any] | None:
            live: dict[str, Any] = http.get("/v1/scenes/k/live").json()
            return live if live["state"] == "failed" else None

        live = wait_until(failed, 60, 0.1)
        assert "SIGKILL" in live["error"] and "resumes" in live["error"], live
        assert live["frames_received"] == FRAMES
        refused = http.post("/v1/scenes/k/frames", json=frames_body(scan, [FRAMES]))
        assert refused.status_code == 409 and "SIGKILL" in refused.json()["detail"], refused.text
    # nothing lost on disk: the next start resumes the scene from its checkpoint folder
    assert (tmp_path / "store" / LIVE_DIR / "k" / "live.json").is_file()
    again = _app(tmp_path)
    with serving(again) as base, httpx.Client(base_url=base, timeout=120) as http:
        live = http.get("/v1/scenes/k/live").json()
        assert live["frames_received"] == FRAMES and live["error"] is None, live
        wait_until(lambda: http.get("/v1/scenes/k/live").json()["frames_trained"] == FRAMES, 120)
        done = http.post("/v1/scenes/k/finish")
        assert done.status_code == 200 and done.json()["frames_trained"] == FRAMES, done.text


@pytest.mark.timeout(240)
def test_the_in_process_mode_trains_on_a_thread(small_scan_dir: Path, tmp_path: Path) -> None:
    scan = read_native(small_scan_dir)
    app = _app(tmp_path, live_process=False)
    with serving(app) as base, httpx.Client(base_url=base, timeout=120) as http:
        assert http.post("/v1/scenes", json={"scene_id": "t", "live": SETTINGS}).status_code == 201
        assert isinstance(app.state.topofield.live.get("t"), LiveWorker)
        r = http.post("/v1/scenes/t/frames", json=frames_body(scan, list(range(FRAMES))))
        assert r.status_code == 202 and r.json()["frames_received"] == FRAMES, r.text
        wait_until(lambda: http.get("/v1/scenes/t/live").json()["frames_trained"] == FRAMES, 120)
        wait_until(lambda: http.get("/v1/scenes/t/topomap").status_code == 200, 60, 0.2)
        done = http.post("/v1/scenes/t/finish")
        assert done.status_code == 200 and done.json()["state"] == "finished", done.text
    scene = Scene.load(SceneStore(tmp_path / "store"), "t")
    assert scene.manifest.scan.frames == FRAMES
