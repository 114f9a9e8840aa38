"""Drifting poses over the service (issue 29), on a real uvicorn server: an upload whose poses
drift is kept and its ``scan check`` report says so (with what to do), and a build request with
``refine_poses`` refines them (real small_gicp + GTSAM) before it builds."""

from __future__ import annotations

import io
import tarfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.service.live import free_port, start_server, wait_ready
from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
from topofield_client import TopoFieldClient
from topofield_client.models import BuildOptions, SceneCreate
from topofield_service.app import create_app
from topofield_service.settings import Settings

pytest.importorskip("small_gicp")
pytest.importorskip("gtsam")

TOKEN = "drift-token-1234"
# the default tour revisits places (every room, back through the hallway); small frames
TOUR = {"seed": 21, "frames": 150, "width": 128, "height": 96}


@pytest.fixture(scope="module")
def drifting_tar(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """The tour recorded with 1 % odometry drift and depth noise x1, as a .tar.gz upload."""
    root = tmp_path_factory.mktemp("drift-upload")
    scan = write_synthetic_scan(
        root / "tour", SyntheticConfig(**TOUR, depth_noise=1.0, pose_drift=0.01)
    )
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        tf.add(scan, arcname="tour")
    return buf.getvalue()


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TopoFieldClient]:
    root = tmp_path_factory.mktemp("drift-service")
    port = free_port()
    settings = Settings(store_path=root / "store", port=port, api_token=TOKEN, preload_scenes=[])
    server, thread = start_server(create_app(settings), port)
    url = f"http://127.0.0.1:{port}"
    wait_ready(url)
    with TopoFieldClient(url, token=TOKEN, timeout=300) as c:
        yield c
    server.should_exit = True
    thread.join(30)


def test_a_drifting_upload_is_kept_and_its_report_warns_and_refine_poses_fixes_it(
    client: TopoFieldClient, drifting_tar: bytes, tmp_path: Path
) -> None:
    path = tmp_path / "tour.tar.gz"
    path.write_bytes(drifting_tar)
    scan = client.upload_scan(path)
    # kept (drift does not make a scan unusable), and the report says what to do
    assert scan.report is not None and scan.report["ok"]
    assert scan.report["consistency"]["drifting"]
    assert scan.report["consistency"]["worst_m"] > scan.report["consistency"]["threshold_m"]
    assert any("--refine-poses" in w for w in scan.report["warnings"])
    stored = client.get_scan(scan.scan_id).report
    assert stored is not None and stored["warnings"] == scan.report["warnings"]

    # the build request's refine_poses option reaches the build: it refines before the targets
    started = client.create_scene(
        SceneCreate(
            scene_id="refined",
            scan_id=scan.scan_id,
            build=BuildOptions(refine_poses=True, max_seconds=2, evaluate=False),
        )
    )
    job = client.wait_for_job(started.id, timeout=900)
    assert job.state == "succeeded", job.error
    assert job.result is not None
    poses = job.result["poses"]
    assert poses["frames"] == 150 and poses["loop_closures"] >= 1
    assert poses["correction_max_m"] > 0.1  # the drift was corrected, not left as recorded
