"""Uploaded scans through the clients, against the real server: AsyncTopoFieldClient.upload_scan
streams a bag, a bare ROS 2 ``.mcap`` and a scan directory in pieces with progress; a scan
uploaded by a client builds a scene as a job (``POST /v1/scenes {"scan_id"}``) that then
answers queries."""

from __future__ import annotations

import asyncio
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.service.live import Live
from topofield.scan.formats import read_native
from topofield.scan.synthetic.rosbag import write_scan_bag
from topofield_client import AsyncTopoFieldClient, NotFoundError, TopoFieldAPIError
from topofield_client.models import BuildOptions, SceneCreate
from topofield_service.uploads import SCANS_FOLDER

CHUNK = 64 * 1024


@pytest.fixture(scope="module")
def robot_files(tiny_scan_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The tiny apartment as a ROS 1 bag and as a bare ROS 2 .mcap file (no bag directory)."""
    root = tmp_path_factory.mktemp("robot-uploads")
    native = read_native(tiny_scan_dir)
    bag = write_scan_bag(native, root / "robot.bag", "ros1", "16UC1", "jpeg")
    ros2 = write_scan_bag(native, root / "ros2", "mcap", "32FC1", "rgb8")
    (inner,) = ros2.glob("*.mcap")
    bare = shutil.copyfile(inner, root / "robot.mcap")
    return {"rosbag1": bag, "rosbag2": Path(bare)}


def test_async_upload_streams_with_progress(
    live: Live, robot_files: dict[str, Path], tiny_scan_dir: Path, tmp_path: Path
) -> None:
    frames = len(read_native(tiny_scan_dir))

    async def run() -> None:
        async with AsyncTopoFieldClient(live.base_url, timeout=120) as client:
            before = {s.scan_id for s in await client.list_scans()}
            got = {}
            for fmt, path in robot_files.items():
                seen: list[tuple[int, int]] = []
                scan = await client.upload_scan(
                    path, progress=lambda s, t, seen=seen: seen.append((s, t)), chunk_size=CHUNK
                )
                size = path.stat().st_size
                # one callback per piece, in order, the last one at the full size: streamed
                assert len(seen) == math.ceil(size / CHUNK) > 1, (fmt, len(seen))
                assert [s for s, _ in seen] == sorted(s for s, _ in seen)
                assert seen[-1] == (size, size) and {t for _, t in seen} == {size}
                assert scan.source_format == fmt and scan.frames == frames
                assert scan.upload_bytes == size and scan.filename == path.name
                assert scan.report is not None and scan.report["ok"]
                got[fmt] = scan
            listed = {s.scan_id for s in await client.list_scans()} - before
            assert listed == {s.scan_id for s in got.values()}
            one = await client.get_scan(got["rosbag2"].scan_id)
            assert one.report is not None and one.frames == frames
            for s in got.values():
                await client.delete_scan(s.scan_id)
            with pytest.raises(NotFoundError, match="no uploaded scan"):
                await client.get_scan(got["rosbag1"].scan_id)
            assert {s.scan_id for s in await client.list_scans()} == before
            # a cut-off .mcap (its magic, not its summary): a 422 problem, nothing kept
            cut = tmp_path / "cut.mcap"
            cut.write_bytes(robot_files["rosbag2"].read_bytes()[:4096])
            with pytest.raises(
                TopoFieldAPIError, match=r"not a usable scan: .*cannot open the bag"
            ) as err:
                await client.upload_scan(cut)
            assert err.value.status == 422 and "bag" in str(err.value)
            assert {s.scan_id for s in await client.list_scans()} == before
            assert not list((live.store / SCANS_FOLDER).glob(".incoming-*"))

    asyncio.run(run())


def test_scene_built_from_an_uploaded_scan(live: Live, tiny_scan_dir: Path) -> None:
    """Upload (a scan directory, tarred by the client) -> build job -> a served scene."""
    native = read_native(tiny_scan_dir)
    pts, valid, _ = native[0].points(8, *native.depth_range)
    points = pts[valid][:: max(1, int(valid.sum()) // 20)][:20].astype(np.float64)

    async def run() -> None:
        async with AsyncTopoFieldClient(live.base_url, timeout=120) as client:
            sent: list[int] = []
            scan = await client.upload_scan(tiny_scan_dir, progress=lambda s, t: sent.append(s))
            assert scan.source_format == "native" and scan.frames == len(native) and sent
            job = await client.create_scene(
                SceneCreate(
                    scene_id="from-upload",
                    scan_id=scan.scan_id,
                    build=BuildOptions(preset="cpu", max_seconds=2, evaluate=False),
                )
            )
            assert job.kind == "build" and job.scene_id == "from-upload"
            final = await client.wait_for_job(job.id, timeout=120, poll=0.1)
            assert final.state == "succeeded", final.error
            assert final.result is not None and final.result["topomap"]["region"] > 0
            scene = await client.get_scene("from-upload")
            assert scene.loaded and scene.revision == 1
            assert sorted(scene.region_labels) == sorted(native.regions.labels)
            res = await client.regions("from-upload", points)
            assert res.region is not None and len(res.region) == len(points)
            assert set(res.region) <= set(native.regions.labels)
            tm = await client.topomap("from-upload")
            assert {v.node_type for v in tm.vertices} >= {"region"}
            # the scan stays uploaded (another scene can be built from it) until deleted
            await client.delete_scene("from-upload")
            await client.delete_scan(scan.scan_id)
            with pytest.raises(NotFoundError, match="no scene 'from-upload'"):
                await client.get_scene("from-upload")

    asyncio.run(run())
