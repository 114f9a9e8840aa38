"""A build runs ``scan check``'s fatal checks first (issue 24, item 10): a scan whose depth
frames are all zero stops with the check's message — the library before any stage, the CLI
with one line and exit 2, an HTTP build job as failed with that message — instead of
``ValueError: zero-size array to reduction operation minimum`` from deep inside a stage."""

from __future__ import annotations

import shutil
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.service.live import serving_store, wait_job
from topofield.cli import main
from topofield.errors import InputError
from topofield.image_files import write_depth_png
from topofield.pipeline import build_scene
from topofield.scan.check import check_scan
from topofield.scan.formats import read_native
from topofield.store import SceneStore

CHECK_MESSAGE = "valid depth"
"""What ``scan check`` says about a scan without depth ("only 0% of pixels have valid depth")."""


@pytest.fixture(scope="module")
def zero_depth_scan(tiny_scan_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny scan with every depth frame zero (no reading anywhere)."""
    out = tmp_path_factory.mktemp("zero-depth") / "scans" / "zero"
    shutil.copytree(tiny_scan_dir, out)
    k = read_native(tiny_scan_dir).intrinsics[0]
    for png in sorted((out / "depth").glob("*.png")):
        write_depth_png(png, np.zeros((k.height, k.width)), 1000.0)
    return out


def test_scan_check_names_the_problem(zero_depth_scan: Path) -> None:
    report = check_scan(read_native(zero_depth_scan))
    assert not report.ok and any(CHECK_MESSAGE in p for p in report.problems)


def test_library_build_stops_before_any_stage(zero_depth_scan: Path, tmp_path: Path) -> None:
    stages: list[str] = []
    with pytest.raises(InputError, match=CHECK_MESSAGE) as err:
        build_scene(
            read_native(zero_depth_scan),
            "zero",
            SceneStore(tmp_path / "store"),
            progress=lambda stage, _f: stages.append(stage) or True,
        )
    assert "scan check" in str(err.value)
    assert stages == []  # stopped before the first stage reported
    assert not (tmp_path / "store" / "zero").exists()


def test_cli_build_is_one_line_and_exit_2(
    zero_depth_scan: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = tmp_path / "store"
    argv = ["build", str(zero_depth_scan), "--scene-id", "zero", "--store", str(store), "--quiet"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("topofield: error: ")
    assert CHECK_MESSAGE in err[0] and "zero-size array" not in err[0]
    assert not (store / "zero").exists()


def test_http_build_job_fails_with_the_check_message(zero_depth_scan: Path) -> None:
    token = "build-check-token-1234"
    root = zero_depth_scan.parent  # the scan root: scan_path is relative to it
    auth = {"Authorization": f"Bearer {token}"}
    with serving_store(root.parent, token, scan_root=root) as url:
        r = httpx.post(
            f"{url}/v1/scenes",
            json={"scene_id": "zero", "scan_path": str(zero_depth_scan)},
            headers=auth,
            timeout=30,
        )
        assert r.status_code == 202, r.text
        with httpx.Client(base_url=url, headers=auth) as http:
            job = wait_job(http, r.json()["id"])
        assert job["state"] == "failed", job
        assert CHECK_MESSAGE in job["error"] and "zero-size array" not in job["error"]
