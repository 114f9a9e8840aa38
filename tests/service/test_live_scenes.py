"""Live scenes on a real server: created empty, fed a recorded scan by ``scan replay``'s
function, trained online, queried while they learn, finished into a bundle, resumed after the
service stops without finishing (issue 26)."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.service.live import serving_store, wait_until
from topofield.live import LIVE_DIR
from topofield.scan.formats import read_native
from topofield.scan.replay import replay_scan
from topofield.scene import Scene
from topofield.store import SceneStore

FRAMES = 16
"""Frames of the session's small scan replayed (its first rooms)."""
SETTINGS: dict[str, Any] = {
    "steps_per_round": 8,
    "batch_size": 512,
    "snapshot_seconds": 0.5,
    "finish_steps": 16,
    "min_steps": 0,
    "pixel_probability": 0.1,
}
"""A small live scene: few steps a round, snapshots as often as they can be made."""


def _regions(tm: dict[str, Any]) -> list[dict[str, Any]]:
    return [v for v in tm["vertices"] if v["node_type"] == "region"]


def test_a_live_scene_learns_while_it_is_served(small_scan_dir: Path, tmp_path: Path) -> None:
    scan = read_native(small_scan_dir)
    with serving_store(tmp_path) as base, httpx.Client(base_url=base, timeout=120) as http:
        r = http.post("/v1/scenes", json={"scene_id": "grow", "live": SETTINGS})
        assert r.status_code == 201, r.text
        assert r.json()["state"] in ("loading", "waiting") and r.json()["frames_received"] == 0
        assert http.get("/v1/scenes/grow/topomap").status_code == 404  # no snapshot yet
        again = http.post("/v1/scenes", json={"scene_id": "grow", "live": SETTINGS})
        assert again.status_code == 409, again.text

        answers: list[Any] = []
        sender = threading.Thread(
            target=replay_scan,
            args=(scan, base, "grow"),
            kwargs={"rate": 8.0, "batch": 4, "frames": range(FRAMES), "on_batch": answers.append},
        )
        sender.start()

        def region_vertices() -> list[dict[str, Any]]:
            r = http.get("/v1/scenes/grow/topomap")
            return _regions(r.json()) if r.status_code == 200 else []

        first = wait_until(region_vertices, 90, interval=0.2)
        # a query answers from a snapshot while the field trains on
        q = http.post("/v1/scenes/grow/regions", json={"points": [first[0]["bbox_center"]]})
        assert q.status_code == 200, q.text
        answer = q.json()
        assert answer["labels"] and -1 <= answer["index"][0] < len(answer["labels"]), answer
        assert answer["revision"] >= 1
        # each snapshot is a map revision on the scene's event stream, as after a rebuild
        seen = http.get("/v1/scenes/grow").json()["revision"]
        assert _next_map_event(http, "grow", after=seen)["revision"] > seen
        sender.join(60)
        assert [a.status for a in answers] == [202] * (FRAMES // 4)
        assert answers[-1].body["frames_received"] == FRAMES

        def trained_all() -> bool:
            live = http.get("/v1/scenes/grow/live").json()
            return bool(live["frames_trained"] == FRAMES and live["snapshots"] >= 2)

        wait_until(trained_all, 90, interval=0.2)
        before = http.get("/v1/scenes/grow").json()["revision"]
        done = http.post("/v1/scenes/grow/finish")
        assert done.status_code == 200, done.text
        assert done.json()["state"] == "finished" and done.json()["revision"] > before
        assert http.get("/v1/scenes/grow/live").status_code == 404  # an ordinary scene now
        # finished: frames update its map as for any built scene (a job)
        late = http.post("/v1/scenes/grow/frames", json=_body(scan, [FRAMES]))
        assert late.status_code == 202 and "id" in late.json(), late.text
        # the update job writes a revision: wait for it, or the server stops mid-write (under
        # load it was still swapping the bundle in when the scene below was read)
        job = f"/v1/jobs/{late.json()['id']}"
        wait_until(lambda: http.get(job).json()["state"] in ("succeeded", "failed"), 120, 0.2)
        store = Path(tmp_path / "store")
        assert not (store / LIVE_DIR / "grow").exists()
    scene = Scene.load(SceneStore(store), "grow")  # the final bundle loads like any other
    assert scene.manifest.metrics["live"]["finished"] is True
    assert scene.manifest.scan.frames == FRAMES
    assert scene.topomap is not None and scene.topomap.regions()


def _next_map_event(http: httpx.Client, scene: str, after: int = 0) -> dict[str, Any]:
    """The data of the next ``map`` event past revision ``after`` on the scene's server-sent
    event stream (the revision the store holds may be announced just after the stream opens:
    a snapshot is written, then loaded and warmed, then swapped in and announced)."""
    event = None
    with http.stream("GET", f"/v1/scenes/{scene}/events", timeout=60) as stream:
        for line in stream.iter_lines():
            if line.startswith("event: "):
                event = line[len("event: ") :]
            elif line.startswith("data: ") and event == "map":
                data: dict[str, Any] = json.loads(line[len("data: ") :])
                if int(data.get("revision", 0)) > after:
                    return data
    raise AssertionError("the event stream ended without a map event")


def _body(scan: Any, frames: list[int]) -> dict[str, Any]:
    from topofield.scan.replay import frames_body

    return frames_body(scan, frames)


def test_bad_live_requests_are_refused(small_scan_dir: Path, tmp_path: Path) -> None:
    scan = read_native(small_scan_dir)
    k = scan.intrinsics[0]
    live = {**SETTINGS, "intrinsics": {"fx": k.fx + 10, "fy": k.fy, "cx": k.cx, "cy": k.cy}}
    with serving_store(tmp_path) as base, httpx.Client(base_url=base, timeout=120) as http:
        two = {"scene_id": "x", "live": SETTINGS, "synthetic": {"seed": 1}}
        assert http.post("/v1/scenes", json=two).status_code == 422
        bounds = {**SETTINGS, "bounds": [[0, 0, 0], [0, 1, 1]]}
        assert http.post("/v1/scenes", json={"scene_id": "x", "live": bounds}).status_code == 422
        assert http.post("/v1/scenes", json={"scene_id": "cam", "live": live}).status_code == 201
        wrong = http.post("/v1/scenes/cam/frames", json=_body(scan, [0]))
        assert wrong.status_code == 422 and "camera" in wrong.json()["detail"], wrong.text
        assert http.get("/v1/scenes/cam/live").json()["frames_received"] == 0
        assert http.post("/v1/scenes/nothing/finish").status_code == 404
        # nothing trained: nothing to finish (the scene stays live)
        assert http.post("/v1/scenes/cam/finish").status_code == 422
        assert http.delete("/v1/scenes/cam").status_code == 204
        assert http.get("/v1/scenes/cam/live").status_code == 404
        assert not (tmp_path / "store" / LIVE_DIR / "cam").exists()


@pytest.mark.timeout(180)
def test_a_live_scene_resumes_after_the_service_stops(small_scan_dir: Path, tmp_path: Path) -> None:
    scan = read_native(small_scan_dir)
    settings = {"live_checkpoint_seconds": 0.2}
    with (
        serving_store(tmp_path, **settings) as base,
        httpx.Client(base_url=base, timeout=120) as http,
    ):
        assert http.post("/v1/scenes", json={"scene_id": "r", "live": SETTINGS}).status_code == 201
        http.post("/v1/scenes/r/frames", json=_body(scan, list(range(8)))).raise_for_status()
        wait_until(lambda: http.get("/v1/scenes/r/live").json()["steps"] > 0, 60, 0.2)
        steps = http.get("/v1/scenes/r/live").json()["steps"]
    checkpoint = tmp_path / "store" / LIVE_DIR / "r"
    assert (checkpoint / "trainer.safetensors").is_file()
    with (
        serving_store(tmp_path, **settings) as base,
        httpx.Client(base_url=base, timeout=120) as http,
    ):
        live = http.get("/v1/scenes/r/live")
        assert live.status_code == 200 and live.json()["frames_received"] == 8, live.text
        # training goes on from the checkpoint's step, not from zero
        wait_until(lambda: http.get("/v1/scenes/r/live").json()["steps"] > steps, 60, 0.2)
        done = http.post("/v1/scenes/r/finish")
        assert done.status_code == 200 and done.json()["frames_trained"] == 8, done.text


def test_the_live_budget_settings_reach_the_trainer(tmp_path: Path) -> None:
    from pydantic import ValidationError

    from topofield.live import LiveScene
    from topofield_client.models import LiveSettings
    from topofield_service.live import LiveScenes, live_config
    from topofield_service.settings import Settings

    for bad in ({"live_train_share": 0}, {"live_train_share": 1.2}, {"live_nice": 20}):
        with pytest.raises(ValidationError):
            Settings(store_path=tmp_path / "store", **bad)
    settings = Settings(store_path=tmp_path / "store", live_train_share=0.5, live_nice=4)
    cfg = live_config(LiveSettings(), settings)
    assert (cfg.train_share, cfg.nice) == (0.5, 4)
    # the service's count of running queries: the trainer's steps wait while it is above 0
    running = [0]
    scenes = LiveScenes(settings, None, None, queries=lambda: running[0])  # type: ignore[arg-type]
    scene = LiveScene("q", SceneStore(tmp_path / "store"), cfg)
    scenes._follow_queries(scene)
    assert scene.queries_running is not None and not scene.queries_running()
    running[0] = 2
    assert scene.queries_running()


def test_a_stream_ends_after_finish_idle_seconds_without_a_frame(tmp_path: Path) -> None:
    """``finish_idle_seconds``: the setting reaches the scene (and its checkpoint); the stream
    has ended once frames came and then none for that long; never without the setting, before
    the first frame or for a failed scene. ROS 2-started scenes have it by default."""
    from pydantic import ValidationError

    from topofield.live import LiveConfig, LiveScene
    from topofield_client.models import LiveSettings
    from topofield_service.live import LiveWorker, live_config
    from topofield_service.settings import ROS2_LIVE_FINISH_IDLE_S, Settings

    for bad in (0, -1, 86_401):
        with pytest.raises(ValidationError):
            LiveSettings(finish_idle_seconds=bad)
    settings = Settings(store_path=tmp_path / "store")
    assert settings.ros2_live.finish_idle_seconds == ROS2_LIVE_FINISH_IDLE_S
    cfg = live_config(LiveSettings(finish_idle_seconds=2.5), settings)
    assert cfg.finish_idle_seconds == 2.5
    assert LiveConfig.from_dict(cfg.to_dict()).finish_idle_seconds == 2.5  # kept on resume
    assert live_config(LiveSettings(), settings).finish_idle_seconds is None
    worker = LiveWorker(LiveScene("idle", SceneStore(tmp_path / "store"), cfg), lambda _: None)
    assert worker.last_frame is None and not worker.stream_ended(1e9)  # no frame yet
    worker.last_frame = 100.0
    assert not worker.stream_ended(102.4) and worker.stream_ended(102.5)
    worker.error = "RuntimeError: boom"
    assert not worker.stream_ended(1e9)  # a failed scene keeps its checkpoint for a restart
    never = LiveWorker(
        LiveScene("never", SceneStore(tmp_path / "store"), live_config(LiveSettings(), settings)),
        lambda _: None,
    )
    never.last_frame = 0.0
    assert not never.stream_ended(1e9)
