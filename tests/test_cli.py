"""The ``topofield`` command line, run in-process on real scans and a real scene store."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from topofield.cli import main
from topofield.evaluation.topomap import MAP_METRICS


def test_scan_synth_and_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "apt"
    assert (
        main(
            [
                "scan",
                "synth",
                str(out),
                "--seed",
                "3",
                "--rooms",
                "4",
                "--frames",
                "12",
                "--width",
                "80",
                "--height",
                "60",
            ]
        )
        == 0
    )
    assert "wrote" in capsys.readouterr().out
    assert (out / "scan.json").is_file() and (out / "entrances.json").is_file()
    assert main(["scan", "check", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["frames"] == 12 and report["region_count"] == 4
    assert report["reprojection_consistent_share"] > 0.7
    png = Path(report["png"])
    assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 20_000
    assert png == tmp_path / "apt.check.png"  # beside the scan: the check changes nothing in it
    assert not list(out.glob("*.check.png")) and not (out / "check_topdown.png").exists()


def test_scan_synth_preset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "hard"
    args = ["scan", "synth", str(out), "--preset", "hard-robot", "--frames", "4"]
    assert main([*args, "--seed", "4", "--width", "48", "--height", "36"]) == 0
    assert "4 frames at 48x36" in capsys.readouterr().out
    meta = json.loads((out / "synthetic.json").read_text())
    assert meta["config"]["camera_height"] == 0.3 and meta["config"]["trajectory"] == "glance"
    assert main(["scan", "synth", str(tmp_path / "x"), "--preset", "nope"]) == 2
    assert "unknown synthetic preset" in capsys.readouterr().err


def test_scan_check_catches_world_to_camera_poses(
    tiny_scan_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = Path(shutil.copytree(tiny_scan_dir, tmp_path / "bad"))
    poses = np.loadtxt(bad / "poses.txt").reshape(-1, 4, 4)
    inverted = np.linalg.inv(poses)  # a common mistake: world-to-camera given as camera-to-world
    np.savetxt(bad / "poses.txt", inverted.reshape(-1, 16))
    assert main(["scan", "check", str(bad), "--no-png"]) == 1
    out = capsys.readouterr().out
    assert "PROBLEMS" in out and "world-to-camera" in out


def test_scan_check_reports_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["scan", "check", str(tmp_path / "nope")]) == 2
    assert "scan directory not found" in capsys.readouterr().err


def test_query_and_eval_on_a_built_scene(
    scene_store: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    store = ["--store", str(scene_store)]
    assert (
        main(
            ["query", "small", "region", "1.0", "1.0", "1.0", "2.5", "2.0", "0.5", "--json", *store]
        )
        == 0
    )
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 2 and all(abs(sum(r["scores"].values()) - 1.0) < 1e-3 for r in rows)
    png = tmp_path / "heat.png"
    assert (
        main(["query", "small", "text", "sink in the kitchen", "--json", "--png", str(png), *store])
        == 0
    )
    loc = json.loads(capsys.readouterr().out)
    assert loc["clusters"] and png.read_bytes()[:4] == b"\x89PNG"
    assert main(["eval", "small", "--json", *store]) == 0
    ev = json.loads(capsys.readouterr().out)
    for key in (
        "scene_id",
        "mode",
        "region_accuracy",
        "build_seconds",
        "text_accuracy",
        "text_distance_m",
        "image_distance_m",
        "per_region",
        "topomap",
    ):
        assert key in ev, key
    for key in MAP_METRICS:
        assert key in ev["topomap"], key
    # a floor the scene must reach: twice the 1 in 4 of guessing among the small scan's four
    # rooms (measured 0.91 for this fixture's 12 s build on a loaded 2-core Xeon)
    assert ev["region_accuracy"] >= 0.5, ev["region_accuracy"]
    assert main(["query", "nope", "region", "0", "0", "0", *store]) == 2
    assert "no scene 'nope'" in capsys.readouterr().err


def test_build_refuses_a_bad_vocabulary_or_detector_model(
    tiny_scan_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--vocabulary`` must be text naming classes and ``--detector-model`` must say its
    family: both fail before anything is built, with one line naming the problem."""
    from topofield.cli import main

    args = ["build", str(tiny_scan_dir), "--scene-id", "v", "--store", str(tmp_path / "s")]
    empty = tmp_path / "empty.txt"
    empty.write_text("# nothing here\n\n")
    assert main([*args, "--vocabulary", str(empty)]) == 2
    assert "names no class" in capsys.readouterr().err
    binary = tmp_path / "vocab.png"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00")
    assert main([*args, "--vocabulary", str(binary)]) == 2
    assert "is not text" in capsys.readouterr().err
    assert main([*args, "--detector-model", str(tmp_path)]) == 2
    assert "owlv2=DIR" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
