"""Replica as packaged for NICE-SLAM.

```
<scan>/results/frame000000.jpg   colour
<scan>/results/depth000000.png   uint16 depth, metres = value / 6553.5
<scan>/traj.txt                  one line per frame: 16 numbers, row-major camera-to-world
```
NICE-SLAM's poses are camera-to-world in the OpenCV camera convention (its loader flips y and z
to reach its own OpenGL-style renderer; we keep OpenCV). The dataset ships no intrinsics per
scan: pass them (``intrinsics=`` an :class:`Intrinsics`, a dict, or a JSON path), or put a
``cam_params.json`` (NICE-SLAM's ``{"camera": {"w","h","fx","fy","cx","cy","scale"}}``) in the
scan directory or its parent. Region layouts come from ``regions=`` or ``<scan>/regions.json``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from topofield.errors import ScanFormatError
from topofield.image_files import read_depth_png, read_rgb
from topofield.scan.camera import Intrinsics
from topofield.scan.formats._common import (
    check_depth_size,
    directory_scan,
    load_intrinsics_arg,
    numeric_sort,
    resize_rgb,
)
from topofield.scan.formats.native import read_poses_txt
from topofield.scan.frame import Frame
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan

__all__ = ["REPLICA_DEPTH_SCALE", "read_replica"]

REPLICA_DEPTH_SCALE = 6553.5


def read_replica(
    path: str | Path,
    regions: RegionLayout | None = None,
    intrinsics: Intrinsics | dict[str, Any] | str | Path | None = None,
    depth_scale: float | None = None,
    depth_range: tuple[float, float] = (0.1, 10.0),
) -> Scan:
    """Open a NICE-SLAM Replica sequence (see the module docstring)."""
    root = Path(path)
    results = root / "results"
    if not results.is_dir():
        raise ScanFormatError(
            "results/ directory missing (expected NICE-SLAM Replica layout)", results
        )
    colors = numeric_sort(list(results.glob("frame*.jpg")) + list(results.glob("frame*.png")))
    depths = numeric_sort(list(results.glob("depth*.png")))
    if not colors:
        raise ScanFormatError("no frame*.jpg colour images", results)
    if len(colors) != len(depths):
        raise ScanFormatError(
            f"{len(colors)} colour images but {len(depths)} depth images", results
        )
    poses = read_poses_txt(root / "traj.txt")
    if len(poses) != len(colors):
        raise ScanFormatError(
            f"traj.txt has {len(poses)} poses but there are {len(colors)} frames", root / "traj.txt"
        )

    if intrinsics is None:
        for cand in (root / "cam_params.json", root.parent / "cam_params.json"):
            if cand.is_file():
                intrinsics = cand
                break
    if intrinsics is None:
        raise ScanFormatError(
            "Replica scans carry no intrinsics: pass intrinsics= (e.g. fx=fy=600, cx=599.5, cy=339.5, "
            "1200x680 for NICE-SLAM's Replica) or put cam_params.json in the scan directory",
            root,
        )
    intr, file_scale = load_intrinsics_arg(intrinsics)
    scale = float(depth_scale or file_scale or REPLICA_DEPTH_SCALE)
    names = [p.stem.replace("frame", "") for p in colors]

    def load(i: int) -> Frame:
        depth = check_depth_size(
            read_depth_png(depths[i], scale), intr.width, intr.height, depths[i]
        )
        rgb = resize_rgb(read_rgb(colors[i]), intr.width, intr.height)
        return Frame(i, names[i], rgb, depth, poses[i], intr)

    return directory_scan(root, "replica", names, poses, intr, load, regions, depth_range)
