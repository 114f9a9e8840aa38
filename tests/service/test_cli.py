"""``topofield serve`` / ``topofield demo`` through the core CLI's plugin hook."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from tests.service.live import Live
from topofield.cli import PLUGIN_GROUP, build_parser, main


def test_the_service_registers_its_commands() -> None:
    from importlib.metadata import entry_points

    assert "service" in {ep.name for ep in entry_points(group=PLUGIN_GROUP)}
    sub = next(a for a in build_parser()._actions if a.dest == "cmd")
    assert {"serve", "demo", "build", "query"} <= set(sub.choices)


def test_demo_prints_curl_commands_that_work(
    live: Live, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["demo", "--no-serve", "--store", str(live.store), "--port", str(live.settings.port)]
    assert main([*argv, "--scene-id", "small"]) == 0
    out = capsys.readouterr().out
    assert "scene small is in" in out
    commands = [line.strip() for line in out.splitlines() if line.strip().startswith("curl ")]
    paths = " ".join(commands)
    for what in ("/regions", "/localize", "/topomap", "/plan"):
        assert what in paths, out
    for cmd in commands:
        p = subprocess.run(
            ["bash", "-c", cmd + " -w '\\n%{http_code}'"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        body, _, code = p.stdout.rpartition("\n")
        assert code == "200", (cmd, p.stdout)
        json.loads(body)


def test_demo_builds_the_scene_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    store = tmp_path / "store"
    argv = ["demo", "--no-serve", "--store", str(store), "--rooms", "4", "--frames", "12"]
    argv += ["--width", "64", "--height", "48", "--max-seconds", "2"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "generating the synthetic apartment (seed 3, 4 rooms, 12 frames at 64x48)" in out
    assert "demo: build 100% (done)" in out and "built scene apartment" in out
    assert (store / "apartment" / "manifest.json").is_file()
    assert (store / "scans" / "apartment" / "scan.json").is_file()
    assert main(argv) == 0
    again = capsys.readouterr().out
    assert "scene apartment is in" in again and "built scene" not in again
