"""Posed RGB-D scans: frames, cameras, back-projection, region layouts, readers and the
synthetic apartment that serves as the embedded default."""

from __future__ import annotations

from topofield.scan.camera import Intrinsics, backproject, check_pose, is_rigid, project
from topofield.scan.formats import open_scan
from topofield.scan.frame import Frame
from topofield.scan.ground_truth import Entrance, GroundTruth
from topofield.scan.instances import InstanceInfo, InstanceTable
from topofield.scan.occupancy import OccupancyGrid
from topofield.scan.regions import Region, RegionLayout
from topofield.scan.scan import Scan, ScanBounds

__all__ = [
    "Entrance",
    "Frame",
    "GroundTruth",
    "InstanceInfo",
    "InstanceTable",
    "Intrinsics",
    "OccupancyGrid",
    "Region",
    "RegionLayout",
    "Scan",
    "ScanBounds",
    "backproject",
    "check_pose",
    "is_rigid",
    "open_scan",
    "project",
]
