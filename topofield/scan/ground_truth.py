"""Ground truth that synthetic scans carry beside the scan (for evaluation, never training).

Files in a scan directory: ``entrances.json`` (doors and the two regions each connects),
``occupancy.png`` + ``occupancy.json`` (free space at robot height), the 3D boxes in
``instances.json``, ``poses_exact.txt`` (the exact camera-to-world poses of a scan whose
recorded ``poses.txt`` carries simulated odometry drift; issue 29), and for a building of
several storeys ``floors.json`` (:class:`BuildingTruth`: the storeys, the stairs between them,
the storey of every frame) with ``occupancy.floor<k>.*`` per upper storey (issue 27).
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
    FLOORS_FILE,
    INSTANCES_FILE,
    OCCUPANCY_JSON_FILE,
    OCCUPANCY_PNG_FILE,
    REGIONS_FILE,
    ScanFolder,
    floor_occupancy_files,
)
from topofield.scan.instances import InstanceTable
from topofield.scan.occupancy import OccupancyGrid
from topofield.scan.regions import RegionLayout

__all__ = [
    "EXACT_POSES",
    "BuildingTruth",
    "Entrance",
    "FloorTruth",
    "GroundTruth",
    "StairsTruth",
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


@dataclass(frozen=True)
class FloorTruth:
    """One storey of a building."""

    index: int
    """0 for the ground floor, upwards."""
    floor_z: float
    """Height of its floor, metres."""
    ceiling_z: float
    """Height of its ceiling, metres."""
    z_min: float
    """Lower end of its height band (the middle of the slab below; the floor itself for the
    ground floor), metres: the z range its regions carry in ``regions.json``."""
    z_max: float
    """Upper end of its height band (the middle of the slab above; the ceiling for the top
    storey), metres."""
    regions: tuple[int, ...]
    """Ids of its regions."""
    entrances: tuple[int, ...]
    """Ids of its doors (``entrances.json``)."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "floor_z": self.floor_z,
            "ceiling_z": self.ceiling_z,
            "z_min": self.z_min,
            "z_max": self.z_max,
            "regions": list(self.regions),
            "entrances": list(self.entrances),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FloorTruth:
        return cls(
            index=int(d["index"]),
            floor_z=float(d["floor_z"]),
            ceiling_z=float(d["ceiling_z"]),
            z_min=float(d["z_min"]),
            z_max=float(d["z_max"]),
            regions=tuple(int(r) for r in d["regions"]),
            entrances=tuple(int(e) for e in d["entrances"]),
        )


@dataclass(frozen=True)
class StairsTruth:
    """A flight of stairs between two storeys: a box from the lower floor to the upper one."""

    id: int
    floors: tuple[int, int]
    """(lower, upper) storey it joins."""
    regions: tuple[int, int]
    """(region it starts in, region it arrives in)."""
    box_min: tuple[float, float, float]
    """World minimum corner of the flight (x, y at its footprint, z at the lower floor), metres."""
    box_max: tuple[float, float, float]
    """World maximum corner (z at the upper floor), metres."""

    @property
    def polygon(self) -> np.ndarray:
        """(4, 2) footprint, counter-clockwise, world (x, y) metres."""
        x0, y0, _ = self.box_min
        x1, y1, _ = self.box_max
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: which (N, 3) world points lie inside the box."""
        p = np.asarray(points, dtype=np.float64)
        lo, hi = np.array(self.box_min), np.array(self.box_max)
        return cast(np.ndarray, np.all((p >= lo) & (p <= hi), axis=1))

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "floors": list(self.floors),
            "regions": list(self.regions),
            "box_min": list(self.box_min),
            "box_max": list(self.box_max),
            "polygon": self.polygon.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StairsTruth:
        def xyz(v: Any) -> tuple[float, float, float]:
            x, y, z = (float(c) for c in v)
            return (x, y, z)

        return cls(
            id=int(d["id"]),
            floors=(int(d["floors"][0]), int(d["floors"][1])),
            regions=(int(d["regions"][0]), int(d["regions"][1])),
            box_min=xyz(d["box_min"]),
            box_max=xyz(d["box_max"]),
        )


@dataclass
class BuildingTruth:
    """The storeys of a synthetic building, its stairs, and the storey of every frame
    (``floors.json``)."""

    floors: list[FloorTruth]
    """Bottom up; ``floors[k].index == k``."""
    stairs: list[StairsTruth]
    frame_floor: list[int]
    """Per frame: the storey whose band holds the ground under the camera."""
    frame_stairs: list[int]
    """Per frame: the id of the flight the camera stands on, -1 elsewhere."""

    def floor_of(self, points: np.ndarray) -> np.ndarray:
        """(N,) storey of (N, 3) world points (or (N,) heights) by the storeys' height bands;
        below the lowest band: 0, above the highest: the top storey."""
        p = np.asarray(points, dtype=np.float64)
        z = p[:, 2] if p.ndim == 2 else p
        bounds = np.array([f.z_max for f in self.floors[:-1]])
        return np.searchsorted(bounds, z, side="right").astype(np.int64)

    def on_stairs(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: which (N, 3) world points lie inside a flight's box."""
        p = np.asarray(points, dtype=np.float64)
        out = np.zeros(len(p), dtype=bool)
        for s in self.stairs:
            out |= s.contains(p)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "floors": [f.to_dict() for f in self.floors],
            "stairs": [s.to_dict() for s in self.stairs],
            "frame_floor": list(self.frame_floor),
            "frame_stairs": list(self.frame_stairs),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BuildingTruth:
        return cls(
            floors=[FloorTruth.from_dict(f) for f in d["floors"]],
            stairs=[StairsTruth.from_dict(s) for s in d["stairs"]],
            frame_floor=[int(v) for v in d.get("frame_floor", [])],
            frame_stairs=[int(v) for v in d.get("frame_stairs", [])],
        )

    def save(self, path: Path) -> None:
        from topofield.atomic_files import atomic_write_text

        atomic_write_text(Path(path), json.dumps(self.to_dict(), indent=1))

    @classmethod
    def load(cls, path: Path) -> BuildingTruth:
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except FileNotFoundError as exc:
            raise ScanFormatError("floors file not found", path) from exc
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, IndexError) as exc:
            raise ScanFormatError(f"malformed floors file: {exc}", path) from exc


@dataclass
class GroundTruth:
    """What a synthetic scan knows about itself."""

    regions: RegionLayout
    instances: InstanceTable
    entrances: list[Entrance]
    occupancy: OccupancyGrid | None
    building: BuildingTruth | None = None
    """Storeys and stairs of a building (None: one floor)."""
    floor_occupancy: list[OccupancyGrid] | None = None
    """Occupancy per storey of a building, ``[0]`` is :attr:`occupancy` (None: one floor)."""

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
        building, per_floor = None, None
        if d.path(FLOORS_FILE).exists():
            building = BuildingTruth.load(d.path(FLOORS_FILE))
            grids = []
            for f in building.floors:
                png, meta = floor_occupancy_files(f.index)
                if d.path(png).exists():
                    grids.append(OccupancyGrid.load(d.path(png), d.path(meta)))
            per_floor = grids if len(grids) == len(building.floors) else None
        return cls(regions, instances, entrances, occ, building, per_floor)

    def object_boxes(self) -> dict[int, tuple[np.ndarray, np.ndarray, str]]:
        """Instance id -> (min, max, label) for every instance with a box."""
        return {
            i.id: (np.array(i.bbox_min), np.array(i.bbox_max), i.label)
            for i in self.instances
            if i.bbox_min is not None
        }
