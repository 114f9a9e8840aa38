"""Upload a robot's recording (a ROS 1 bag, a ROS 2 bag folder or .mcap, a Record3D .r3d, a
scan folder) and build a scene from it: the upload streams in pieces with progress, the build
runs as a job on the service, and the new scene answers at once.

    TOPOFIELD_API_TOKEN=... python examples/upload_bag_and_build.py --url http://127.0.0.1:8000 \\
        --scan robot.bag --scene-id from-robot --max-seconds 60
"""

from __future__ import annotations

import argparse
import asyncio
import os
from pathlib import Path

from topofield_client import AsyncTopoFieldClient
from topofield_client.models import BuildOptions, SceneCreate


async def run(url: str, scan_path: Path, scene_id: str, max_seconds: float | None) -> None:
    # uploads and builds change the service: they need its API token when it has one
    async with AsyncTopoFieldClient(url, token=os.environ.get("TOPOFIELD_API_TOKEN")) as tf:

        def progress(sent: int, total: int) -> None:
            print(f"uploaded {sent} of {total} bytes", flush=True)

        scan = await tf.upload_scan(scan_path, progress=progress)
        print(f"scan {scan.scan_id}: {scan.source_format}, {scan.frames} frames", flush=True)
        build = BuildOptions(max_seconds=max_seconds, evaluate=False)
        job = await tf.create_scene(
            SceneCreate(scene_id=scene_id, scan_id=scan.scan_id, build=build)
        )
        print(f"build job {job.id} started", flush=True)
        final = await tf.wait_for_job(job.id, timeout=3600)
        if final.state != "succeeded":
            raise SystemExit(f"the build {final.state}: {final.error}")
        scene = await tf.get_scene(scene_id)
        print(f"scene {scene_id}: rooms {', '.join(sorted(scene.region_labels))}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000", help="the service's base URL")
    ap.add_argument("--scan", type=Path, required=True, help="bag, .mcap, .r3d or scan folder")
    ap.add_argument("--scene-id", required=True, help="id of the scene to build")
    ap.add_argument("--max-seconds", type=float, default=None, help="training time budget")
    args = ap.parse_args()
    asyncio.run(run(args.url, args.scan, args.scene_id, args.max_seconds))


if __name__ == "__main__":
    main()
