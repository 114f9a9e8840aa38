"""``topofield live start|status|finish`` against a real service (issue 26): a live scene
started from the command line, fed by ``topofield scan replay``, asked, finished into a bundle
that loads; the exit statuses (0 done, 2 refused by the service, 1 unreachable)."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import pytest

from tests.service.live import free_port, serving_store, wait_until
from topofield.cli import main
from topofield.scene import Scene
from topofield.store import SceneStore

SMALL = ["--snapshot-seconds", "0.5", "--steps-per-round", "8", "--batch-size", "512"]
SMALL += ["--finish-steps", "16", "--min-steps", "0"]
"""A small live scene (as tests/service/test_live_scenes.py has it)."""
TOKEN = "cli-live-token-93b2e6f1"


def _status(base: str, scene: str, capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    assert main(["live", "status", "--to", base, "--scene", scene, "--json"]) == 0
    state: dict[str, object] = json.loads(capsys.readouterr().out)
    return state


@pytest.mark.timeout(300)
def test_live_commands_start_feed_and_finish_a_scene(
    small_scan_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with serving_store(tmp_path) as base:
        to = ["--to", base, "--scene", "cli"]
        assert main(["live", "start", *to, *SMALL]) == 0
        out = capsys.readouterr().out
        assert out.startswith("started scene cli: ") and "0 frames received" in out, out
        assert "topofield scan replay SCAN" in out
        # the scene exists now: the service refuses a second start (409), one line, exit 2
        assert main(["live", "start", *to]) == 2
        err = capsys.readouterr().err
        assert "answered 409" in err and "cli" in err and len(err.strip().splitlines()) == 1
        replay = ["scan", "replay", str(small_scan_dir), *to, "--frames", "0:8", "--rate", "50"]
        assert main(replay) == 0
        assert "live: 8 frames received" in capsys.readouterr().out
        assert _status(base, "cli", capsys)["frames_received"] == 8
        wait_until(lambda: _status(base, "cli", capsys)["steps"], 120, interval=0.2)
        assert main(["live", "status", *to]) == 0
        line = capsys.readouterr().out.strip()
        assert line.startswith("scene cli: ") and "8 frames received" in line, line
        assert main(["live", "finish", *to]) == 0
        out = capsys.readouterr().out
        assert "finished scene cli: finished" in out and "8 trained" in out, out
        # an ordinary scene now: not live (404: exit 2)
        assert main(["live", "status", *to]) == 2
        assert "answered 404" in capsys.readouterr().err
        # a drawn layout given up front goes into the request; a missing file is a mistake
        drawn = ["live", "start", "--to", base, "--scene", "drawn", "--drawn"]
        assert main([*drawn, str(small_scan_dir / "regions.json"), *SMALL]) == 0
        capsys.readouterr()
        assert main([*drawn, str(tmp_path / "nothing.json")]) == 2
        assert "nothing.json" in capsys.readouterr().err
        assert httpx.delete(f"{base}/v1/scenes/drawn", timeout=60).status_code == 204
    scene = Scene.load(SceneStore(tmp_path / "store"), "cli")
    assert scene.manifest.metrics["live"]["finished"] is True
    assert scene.manifest.scan.frames == 8


@pytest.mark.timeout(300)
def test_a_live_scene_finishes_at_its_streams_end(
    small_scan_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The stream's end finishes a live scene: ``scan replay --finish`` after its last frame,
    or the service itself once no frame came for ``--finish-idle`` seconds."""
    with serving_store(tmp_path) as base, httpx.Client(base_url=base, timeout=60) as http:
        frames = ["--frames", "0:6", "--rate", "50"]
        fin = ["--to", base, "--scene", "fin"]
        assert main(["live", "start", *fin, *SMALL]) == 0
        assert main(["scan", "replay", str(small_scan_dir), *fin, *frames, "--finish"]) == 0
        out = capsys.readouterr().out
        assert "finished scene fin: finished" in out and "6 trained" in out, out
        assert http.get("/v1/scenes/fin/live").status_code == 404  # an ordinary scene now
        idle = ["--to", base, "--scene", "idle"]
        assert main(["live", "start", *idle, *SMALL, "--finish-idle", "1"]) == 0
        assert main(["scan", "replay", str(small_scan_dir), *idle, *frames]) == 0
        capsys.readouterr()
        # no `live finish`: the service finishes it a second after its last frame
        wait_until(lambda: http.get("/v1/scenes/idle/live").status_code == 404, 240, 0.2)
        assert http.get("/v1/scenes/idle").status_code == 200
    for scene in ("fin", "idle"):
        loaded = Scene.load(SceneStore(tmp_path / "store"), scene)
        assert loaded.manifest.metrics["live"]["finished"] is True
        assert loaded.manifest.scan.frames == 6


def test_live_commands_exit_statuses(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with serving_store(tmp_path, TOKEN) as base:
        to = ["--to", base, "--scene", "locked"]
        # without the token the service refuses (401): the caller's mistake, exit 2
        assert main(["live", "start", *to]) == 2
        assert "answered 401" in capsys.readouterr().err
        assert main(["live", "finish", *to, "--token", TOKEN]) == 2  # not a live scene
        assert "answered 404" in capsys.readouterr().err
        assert main(["live", "start", *to, "--token", TOKEN, *SMALL]) == 0
        capsys.readouterr()
        auth = {"Authorization": f"Bearer {TOKEN}"}
        assert httpx.delete(f"{base}/v1/scenes/locked", headers=auth, timeout=60).status_code == 204
    # nothing listens there: the command ran and did not succeed (1)
    nowhere = ["--to", f"http://127.0.0.1:{free_port()}", "--scene", "x"]
    for command in ("start", "status", "finish"):
        assert main(["live", command, *nowhere]) == 1
        assert "cannot reach" in capsys.readouterr().err
