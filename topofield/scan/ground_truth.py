"""Ground truth that synthetic scans carry beside the scan (for evaluation, never training).

Files in a scan directory: ``entrances.json`` (doors and the two regions each connects),
``occupancy.png`` + ``occupancy.json`` (free space at robot height), the 3D boxes in
``instances.json``, and ``poses_exact.txt`` (the exact camera-to-world poses of a scan whose
recorded ``poses.txt`` carries simulated odometry drift; issue 29).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from topofield.errors import ScanFormatError
from topofield.scan.folder import (
    ENTRANCES_FILE,
    INSTANCES_FILE,
    OCCUPANCY_JSON_FILE,
    OCCUPANCY_PNG_FILE,
    REGIONS_FILE,
    ScanFolder,
)
from topofield.scan.instances import InstanceTable
from topofield.scan.occupancy import OccupancyGrid
from topofield.scan.regions import RegionLayout

__all__ = [
    "EXACT_POSES",
    "Entrance",
    "GroundTruth",
    "load_entrances",
    "load_exact_poses",
    "save_entrances",
    "save_exact_poses",
]

EXACT_POSES = "poses_exact.txt"
"""Ground-truth poses beside a scan recorded with drift: the format of ``poses.txt``."""


def save_exact_poses(path: Path, poses: np.ndarray) -> None:
    """Write (F, 4, 4) camera-to-world poses as ``poses.txt`` lines (16 numbers, row-major)."""
    from topofield.atomic_files import atomic_write_text

    lines = [" ".join(f"{v:.9g}" for v in p.ravel()) for p in np.asarray(poses)]
    atomic_write_text(Path(path), "\n".join(lines) + "\n")


def load_exact_poses(scan_dir: str | Path) -> np.ndarray | None:
    """The exact poses (F, 4, 4) kept beside a perturbed scan, or None when it has none."""
    from topofield.scan.formats.native import read_poses_txt

    path = Path(scan_dir) / EXACT_POSES
    return read_poses_txt(path) if path.exists() else None


@dataclass(frozen=True)
class Entrance:
    """A door opening between two regions."""

    id: int
    center: tuple[float, float, float]
    """World position of the middle of the opening at floor level, metres."""
    width: float
    """Opening width, metres."""
    regions: tuple[int, int]
    """Ids of the two regions it connects."""
    normal_axis: str
    """'x' when the wall runs along y (crossing the door moves in x), else 'y'."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "center": list(self.center),
            "width": self.width,
            "regions": list(self.regions),
            "normal_axis": self.normal_axis,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Entrance:
        return cls(
            id=int(d["id"]),
            center=cast("tuple[float, float, float]", tuple(float(x) for x in d["center"])),
            width=float(d["width"]),
            regions=(int(d["regions"][0]), int(d["regions"][1])),
            normal_axis=str(d.get("normal_axis", "x")),
        )


def save_entrances(path: Path, entrances: list[Entrance]) -> None:
    from topofield.atomic_files import atomic_write_text

    atomic_write_text(
        Path(path), json.dumps({"entrances": [e.to_dict() for e in entrances]}, indent=1)
    )


def load_entrances(path: Path) -> list[Entrance]:
    try:
        data = json.loads(Path(path).read_text())
        return [Entrance.from_dict(d) for d in data["entrances"]]
    except FileNotFoundError as exc:
        raise ScanFormatError("entrances file not found", path) from exc
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, IndexError) as exc:
        raise ScanFormatError(f"malformed entrances file: {exc}", path) from exc


@dataclass
class GroundTruth:
    """What a synthetic scan knows about itself."""

    regions: RegionLayout
    instances: InstanceTable
    entrances: list[Entrance]
    occupancy: OccupancyGrid | None

    @classmethod
    def load(cls, scan_dir: str | Path) -> GroundTruth:
        d = ScanFolder(Path(scan_dir))
        regions = RegionLayout.load(d.path(REGIONS_FILE))
        instances = (
            InstanceTable.load(d.path(INSTANCES_FILE))
            if d.path(INSTANCES_FILE).exists()
            else InstanceTable()
        )
        entrances = (
            load_entrances(d.path(ENTRANCES_FILE)) if d.path(ENTRANCES_FILE).exists() else []
        )
        occ = None
        if d.path(OCCUPANCY_PNG_FILE).exists():
            occ = OccupancyGrid.load(d.path(OCCUPANCY_PNG_FILE), d.path(OCCUPANCY_JSON_FILE))
        return cls(regions, instances, entrances, occ)

    def object_boxes(self) -> dict[int, tuple[np.ndarray, np.ndarray, str]]:
        """Instance id -> (min, max, label) for every instance with a box."""
        return {
            i.id: (np.array(i.bbox_min), np.array(i.bbox_max), i.label)
            for i in self.instances
            if i.bbox_min is not None
        }
