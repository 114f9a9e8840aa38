"""ScanNet's exported frame layout (SensReader ``--export_*``).

```
<scan>/color/<i>.jpg                 colour (1296x968 in ScanNet; resized to the depth grid)
<scan>/depth/<i>.png                 uint16 millimetres
<scan>/pose/<i>.txt                  4x4 camera-to-world (OpenCV axes), '-inf' when tracking failed
<scan>/intrinsic/intrinsic_depth.txt 4x4 camera matrix of the depth camera
<scan>/instance-filt/<i>.png         optional per-pixel instance ids (objectId + 1)
<scan>/<scene>.aggregation.json      optional labels of those instances (segGroups)
```
Frames whose pose is not finite (ScanNet marks lost tracking with -inf) are skipped with a
logged warning; a finite pose that is not rigid is an error.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from topofield.errors import ScanFormatError
from topofield.image_files import read_depth_png, read_label_png, read_rgb
from topofield.scan.camera import Intrinsics, check_pose
from topofield.scan.formats._common import (
    check_depth_size,
    directory_scan,
    numeric_sort,
    read_numbers,
    resize_labels,
    resize_rgb,
)
from topofield.scan.frame import Frame
from topofield.scan.instances import InstanceInfo, InstanceTable
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan

__all__ = ["read_scannet"]

log = logging.getLogger(__name__)


def _read_matrix(path: Path) -> np.ndarray:
    m = read_numbers(path)
    if m.size != 16:
        raise ScanFormatError(f"expected a 4x4 matrix (16 numbers), got {m.size}", path)
    return m.reshape(4, 4)


def _instance_table(root: Path) -> InstanceTable:
    aggs = list(root.glob("*.aggregation.json")) + list(root.glob("*_vh_clean.aggregation.json"))
    if not aggs:
        return InstanceTable()
    path = aggs[0]
    try:
        groups = json.loads(path.read_text())["segGroups"]
        items = {
            int(g["objectId"]) + 1: InstanceInfo(int(g["objectId"]) + 1, str(g["label"]))
            for g in groups
        }
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ScanFormatError(f"malformed aggregation file: {exc}", path) from exc
    return InstanceTable(items)


def read_scannet(
    path: str | Path,
    regions: RegionLayout | None = None,
    depth_scale: float = 1000.0,
    depth_range: tuple[float, float] = (0.1, 10.0),
) -> Scan:
    """Open an exported ScanNet scene (see the module docstring)."""
    root = Path(path)
    for sub in ("color", "depth", "pose"):
        if not (root / sub).is_dir():
            raise ScanFormatError(
                f"{sub}/ directory missing (expected ScanNet export layout)", root / sub
            )
    colors = numeric_sort(
        [p for p in (root / "color").iterdir() if p.suffix.lower() in (".jpg", ".png")]
    )
    stems = [p.stem for p in colors]
    if not stems:
        raise ScanFormatError("no colour images", root / "color")
    depth_files = {p.stem: p for p in (root / "depth").glob("*.png")}
    pose_files = {p.stem: p for p in (root / "pose").glob("*.txt")}
    missing_d = [s for s in stems if s not in depth_files]
    missing_p = [s for s in stems if s not in pose_files]
    if missing_d:
        raise ScanFormatError(
            f"{len(missing_d)} frames have no depth image (first: {missing_d[0]}.png)",
            root / "depth",
        )
    if missing_p:
        raise ScanFormatError(
            f"{len(missing_p)} frames have no pose (first: {missing_p[0]}.txt)", root / "pose"
        )
    k = _read_matrix(root / "intrinsic" / "intrinsic_depth.txt")
    first_depth = read_depth_png(depth_files[stems[0]], depth_scale)
    intr = Intrinsics.from_matrix(k, first_depth.shape[1], first_depth.shape[0])

    keep: list[str] = []
    poses: list[np.ndarray] = []
    skipped = 0
    for s in stems:
        pose = _read_matrix(pose_files[s])
        if not np.all(np.isfinite(pose)):
            skipped += 1
            continue
        poses.append(check_pose(pose, str(pose_files[s])))
        keep.append(s)
    if skipped:
        log.warning("%s: skipped %d frames whose pose is not finite (lost tracking)", root, skipped)
    if not keep:
        raise ScanFormatError("no frame has a valid pose", root / "pose")
    table = _instance_table(root)
    inst_dir = root / "instance-filt"
    color_by_stem = dict(zip(stems, colors, strict=True))

    def load(i: int) -> Frame:
        s = keep[i]
        depth = check_depth_size(
            read_depth_png(depth_files[s], depth_scale),
            intr.width,
            intr.height,
            depth_files[s],
            expected="the first frame's is",
        )
        rgb = resize_rgb(read_rgb(color_by_stem[s]), intr.width, intr.height)
        inst = None
        if (inst_dir / f"{s}.png").is_file():
            inst = resize_labels(read_label_png(inst_dir / f"{s}.png"), intr.width, intr.height)
        return Frame(i, s, rgb, depth, poses[i], intr, inst)

    return directory_scan(
        root, "scannet", keep, np.stack(poses), intr, load, regions, depth_range, table
    )
