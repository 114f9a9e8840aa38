"""Write a synthetic apartment as a native scan with its ground truth beside it."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from topofield.atomic_files import atomic_write_text
from topofield.scan.folder import (
    ENTRANCES_FILE,
    FLOORS_FILE,
    OCCUPANCY_JSON_FILE,
    OCCUPANCY_PNG_FILE,
    SYNTHETIC_FILE,
    floor_occupancy_files,
)
from topofield.scan.formats.native import NativeScanWriter
from topofield.scan.ground_truth import (
    EXACT_POSES,
    BuildingTruth,
    FloorTruth,
    StairsTruth,
    save_entrances,
    save_exact_poses,
)
from topofield.scan.synthetic.apartment import Apartment, generate_apartment
from topofield.scan.synthetic.config import SyntheticConfig
from topofield.scan.synthetic.perturb import DRIFT_STREAM, drift_poses, perturb_depth
from topofield.scan.synthetic.render import camera_intrinsics, render_frames
from topofield.scan.synthetic.trajectory import plan_trajectory

__all__ = ["GENERATOR_VERSION", "SyntheticTimings", "write_synthetic_scan"]

GENERATOR_VERSION = 1
"""Bumped whenever the same config would produce different images."""


@dataclass
class SyntheticTimings:
    """Seconds spent per stage of :func:`write_synthetic_scan` (filled in when passed)."""

    layout: float = 0.0
    """Floor plan, furniture and trajectory."""
    render: float = 0.0
    """Ray casting (wall time the frames took to come out of the renderer)."""
    write: float = 0.0
    """Encoding and writing files, including the ground truth and the final rename."""
    extra: dict[str, float] = field(default_factory=dict)


def _building_truth(
    apartment: Apartment, frame_floor: np.ndarray, frame_stairs: np.ndarray
) -> BuildingTruth:
    """The storeys, stairs and frames' storeys of a building, for ``floors.json``."""
    cfg = apartment.config
    floors = []
    for k in range(apartment.floors):
        z_min, z_max = apartment.floor_band(k)
        z = apartment.floor_z(k)
        floors.append(
            FloorTruth(
                index=k,
                floor_z=z,
                ceiling_z=round(z + cfg.wall_height, 6),
                z_min=z_min,
                z_max=z_max,
                regions=tuple(r.id for r in apartment.rooms if r.floor == k),
                entrances=tuple(d.id for d in apartment.doors if d.floor_z == z),
            )
        )
    stairs = [
        StairsTruth(
            id=s.id,
            floors=s.floors,
            regions=s.rooms,
            box_min=(s.rect[0], s.rect[1], round(s.z_low, 6)),
            box_max=(s.rect[2], s.rect[3], round(s.z_high, 6)),
        )
        for s in apartment.stairs
    ]
    return BuildingTruth(floors, stairs, frame_floor.tolist(), frame_stairs.tolist())


def _summary(apartment: Apartment) -> dict[str, Any]:
    if apartment.floors > 1:
        return {
            "rooms": [
                {
                    "id": r.id,
                    "label": r.label,
                    "floor": r.floor,
                    "rect": list(r.rect),
                    "hub": list(r.hub or ()),
                }
                for r in apartment.rooms
            ],
            "doors": len(apartment.doors),
            "objects": len(apartment.objects),
            "outer": list(apartment.outer),
            "floors": apartment.floors,
            "stairs": [
                {"id": s.id, "floors": list(s.floors), "rect": list(s.rect), "risers": s.risers}
                for s in apartment.stairs
            ],
        }
    return {
        "rooms": [
            {
                "id": r.id,
                "label": r.label,
                "rect": list(r.rect),
                "hub": list(r.hub or ()),
                **({"notch": list(r.notch)} if r.notch is not None else {}),
            }
            for r in apartment.rooms
        ],
        "doors": len(apartment.doors),
        "objects": len(apartment.objects),
        "outer": list(apartment.outer),
    }


def write_synthetic_scan(
    out: Path,
    config: SyntheticConfig,
    progress: Callable[[float], None] | None = None,
    timings: SyntheticTimings | None = None,
) -> Path:
    """Generate, render and write a synthetic apartment scan to ``out`` (a directory).

    Writes the native scan (``rgb/``, ``depth/``, ``instances/``, ``poses.txt``, ``scan.json``,
    ``regions.json``, ``instances.json`` with labels, 3D boxes and region ids) and beside it the
    ground truth: ``poses_exact.txt`` (when ``pose_drift`` or ``depth_noise`` perturb the
    recorded scan: the poses the frames were rendered from), ``entrances.json``, ``occupancy.png`` + ``occupancy.json`` (exact, at robot
    height, 5 cm cells) and ``synthetic.json`` (the config used); a building of several
    storeys (``config.floors``) adds ``floors.json`` and the occupancy of each upper storey. The directory appears
    atomically: an interrupted generation leaves nothing at ``out`` (an old scan there is
    replaced only on success).

    Args:
        out: destination directory.
        config: what to generate.
        progress: called with the fraction done in [0, 1].
        timings: filled with the seconds per stage when given.
    """
    report = progress or (lambda _f: None)
    tm = timings if timings is not None else SyntheticTimings()
    t0 = time.perf_counter()
    apartment = generate_apartment(config)
    walk = None
    if config.floors > 1:
        from topofield.scan.synthetic.building import plan_building_trajectory

        walk = plan_building_trajectory(apartment, config)
        poses = walk.poses
    else:
        poses = plan_trajectory(apartment, config)
    perturbed = config.depth_noise > 0 or config.pose_drift > 0
    rng = np.random.default_rng(config.seed + DRIFT_STREAM)
    recorded = drift_poses(poses, config.pose_drift, rng)
    tm.layout = time.perf_counter() - t0
    report(0.05)
    n = len(poses)
    writer = NativeScanWriter(
        Path(out),
        camera_intrinsics(config),
        depth_scale=1000.0,
        depth_range=(0.1, config.max_depth),
    )
    with writer:
        frames = render_frames(apartment, config, poses)
        for k in range(n):
            t1 = time.perf_counter()
            frame = next(frames)
            if perturbed:
                # rendered from the exact pose, recorded with the drifted one and noisy depth
                frame = replace(
                    frame,
                    depth=perturb_depth(frame.depth, config.depth_noise, rng),
                    pose=recorded[k],
                )
            t2 = time.perf_counter()
            writer.add(frame)
            tm.render += t2 - t1
            tm.write += time.perf_counter() - t2
            report(0.05 + 0.9 * (k + 1) / n)
        t3 = time.perf_counter()
        writer.set_regions(apartment.regions)
        writer.set_instances(apartment.instance_table())
        save_entrances(writer.extra_path(ENTRANCES_FILE), apartment.entrances())
        apartment.occupancy().save(
            writer.extra_path(OCCUPANCY_PNG_FILE), writer.extra_path(OCCUPANCY_JSON_FILE)
        )
        if walk is not None:
            truth = _building_truth(apartment, walk.floor, walk.stairs)
            truth.save(writer.extra_path(FLOORS_FILE))
            for k in range(1, apartment.floors):
                png, grid_meta = floor_occupancy_files(k)
                apartment.occupancy(floor=k).save(
                    writer.extra_path(png), writer.extra_path(grid_meta)
                )
        if perturbed:
            save_exact_poses(writer.extra_path(EXACT_POSES), poses)
        meta = {
            "generator": "topofield.scan.synthetic",
            "version": GENERATOR_VERSION,
            "config": config.to_dict(),
            "summary": _summary(apartment),
        }
        atomic_write_text(writer.extra_path(SYNTHETIC_FILE), json.dumps(meta, indent=1))
    tm.write += time.perf_counter() - t3
    report(1.0)
    return Path(out)
