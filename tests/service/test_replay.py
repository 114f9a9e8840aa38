"""``topofield scan replay``: a recorded scan's frames posted to a real service at its pace."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import httpx
import pytest

from tests.service.live import free_port, serving_store, wait_job
from topofield.cli import main


def test_replay_posts_the_frames_and_prints_each_answer(
    scene_store: Path, small_scan_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    shutil.copytree(scene_store, tmp_path / "store")
    with serving_store(tmp_path) as base:
        argv = ["scan", "replay", str(small_scan_dir), "--to", base, "--scene", "small"]
        assert main([*argv, "--frames", "0:5", "--batch", "2", "--rate", "50"]) == 0
        out = capsys.readouterr().out
        lines = [line for line in out.splitlines() if line.startswith("batch ")]
        assert [line.split(":")[0] for line in lines] == ["batch 1", "batch 2", "batch 3"], out
        assert "frames 4-4" in lines[-1] and "sent 5 frames in 3 batches" in out
        jobs = [m.group(1) for line in lines if (m := re.search(r"-> 202 job (\S+)", line))]
        assert len(jobs) == 3, out
        with httpx.Client(base_url=base, timeout=30) as http:
            for job in jobs:  # the service decoded and folded in every frame sent
                done = wait_job(http, job)
                assert done["state"] == "succeeded", done
            assert sum(wait_job(http, j)["result"]["frames"] for j in jobs) == 5


def test_replay_exit_statuses(
    scene_store: Path, small_scan_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["scan", "replay", str(small_scan_dir), "--frames", "0:1", "--rate", "50"]
    shutil.copytree(scene_store, tmp_path / "store")
    with serving_store(tmp_path) as base:  # an unknown scene is the caller's mistake: 2
        assert main([*argv, "--to", base, "--scene", "nowhere"]) == 2
        assert "answered 404" in capsys.readouterr().err
    # nothing listens there: the command ran and did not succeed (1)
    assert main([*argv, "--to", f"http://127.0.0.1:{free_port()}", "--scene", "small"]) == 1
    assert "cannot post frames" in capsys.readouterr().err
    assert main([*argv, "--to", "http://127.0.0.1:1", "--scene", "small", "--batch", "0"]) == 2
