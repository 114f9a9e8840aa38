"""The map of a building against its ground truth, storey by storey (issue 27, "floors").

Per storey, the storey's part of the map (its vertices: ``floor`` k) is measured against the
storey's part of the truth (its rooms, doors and objects, its occupancy grid) with
:func:`~topofield.evaluation.topomap.evaluate_topomap`: one region vertex per room, door
recall and precision, room IoU, object recall. Across the building:

- ``floor_vertices`` / ``storeys``: a floor vertex per storey;
- ``stairs_vertices`` / ``stairs``, and ``stairs_found``: true flights a stairs vertex
  joining the same two storeys covers (their footprints overlap);
- ``stairs_rooms_right``: of the flights found, the share whose ``stairs_region`` edges go
  to the very rooms (layout ids) the flight starts and arrives in;
- ``region_floors_right``: region vertices of a layout room whose ``floor`` is the storey
  that room is on;
- ``entrances_across_storeys``: entrances joining rooms on two storeys (never right).

:func:`evaluate_storeys` adds, per storey, the region accuracy on its held-out surface points
(``accuracy``) and in its free space (``free_space``: the scene's position -> region answer at
the four heights above the storey's own floor, and where its cameras stood).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from topofield.evaluation.free_space import evaluate_free_space
from topofield.evaluation.metrics import evaluate_regions
from topofield.evaluation.topomap import evaluate_topomap
from topofield.scan.ground_truth import BuildingTruth, GroundTruth
from topofield.scan.instances import InstanceTable
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan
from topofield.topomap.schema import TopoMap

if TYPE_CHECKING:
    from topofield.query.engine import SceneQuery
    from topofield.query.free_space import RegionLocator

__all__ = [
    "PER_FLOOR_KEYS",
    "evaluate_floor_map",
    "evaluate_storeys",
    "storey_map",
    "storey_truth",
]

PER_FLOOR_KEYS = (
    "one_vertex_per_room",
    "entrance_recall",
    "entrance_precision",
    "region_iou_mean",
    "object_recall",
)
"""The figures of :func:`evaluate_topomap` reported per storey."""


def storey_map(topomap: TopoMap, floor: int) -> TopoMap:
    """The regions, entrances and objects of storey ``floor`` with the edges among them (a
    copy; a map without floors is all storey 0)."""
    keep = {
        v.id
        for v in topomap.iter_vertices()
        if v.node_type in ("region", "entrance", "object") and (v.floor or 0) == floor
    }
    doc = topomap.to_dict()
    doc["vertices"] = [v for v in doc["vertices"] if v["id"] in keep]
    for v in doc["vertices"]:
        v["regions"] = [r for r in v["regions"] if r in keep]
        if v["node_type"] == "entrance" and len(v["regions"]) != 2:
            v["regions"] = []
    doc["edges"] = [e for e in doc["edges"] if e["start_node"] in keep and e["end_node"] in keep]
    return TopoMap.from_dict(doc)


def storey_truth(gt: GroundTruth, building: BuildingTruth, floor: int) -> GroundTruth:
    """The ground truth of storey ``floor``: its rooms, doors, objects (by their box's middle)
    and occupancy grid."""
    f = building.floors[floor]
    rooms = RegionLayout([r for r in gt.regions if r.id in set(f.regions)], gt.regions.meta)
    doors = [e for e in gt.entrances if e.id in set(f.entrances)]
    items = {}
    for inst in gt.instances:
        if inst.bbox_min is None or inst.bbox_max is None:
            continue
        mid = 0.5 * (np.asarray(inst.bbox_min) + np.asarray(inst.bbox_max))
        if int(building.floor_of(mid[None])[0]) == floor:
            items[inst.id] = inst
    grids = gt.floor_occupancy
    occ = grids[floor] if grids is not None and floor < len(grids) else None
    return dataclasses.replace(
        gt,
        regions=rooms,
        entrances=doors,
        instances=InstanceTable(items),
        occupancy=occ,
        building=None,
        floor_occupancy=None,
    )


def _overlap(a_lo: np.ndarray, a_hi: np.ndarray, b_lo: np.ndarray, b_hi: np.ndarray) -> float:
    d = np.minimum(a_hi, b_hi) - np.maximum(a_lo, b_lo)
    return float(np.prod(np.maximum(d, 0.0)))


def evaluate_floor_map(
    topomap: TopoMap, gt: GroundTruth, scan: Scan | None = None
) -> dict[str, Any]:
    """The building's figures (module docstring): ``per_floor`` (storey -> the
    :data:`PER_FLOOR_KEYS` and counts) and the building-wide ones; ``failures`` lists what
    was missed. Raises ``ValueError`` when ``gt`` is not a building's."""
    building = gt.building
    if building is None:
        raise ValueError("the ground truth is of one storey (no floors.json)")
    failures: list[str] = []
    per_floor: dict[int, dict[str, Any]] = {}
    for f in building.floors:
        ev = evaluate_topomap(storey_map(topomap, f.index), storey_truth(gt, building, f.index),
                              scan=scan)  # fmt: skip
        per_floor[f.index] = {k: ev[k] for k in PER_FLOOR_KEYS} | {"counts": ev["counts"]}
        failures += [f"floor {f.index}: {x}" for x in ev["failures"]]

    storey_of_room = {rid: f.index for f in building.floors for rid in f.regions}
    with_layout = [r for r in topomap.regions() if r.layout_id in storey_of_room]
    right = [r for r in with_layout if r.floor == storey_of_room[r.layout_id]]  # type: ignore[index]
    across = [
        e
        for e in topomap.entrances()
        if len(e.regions) == 2
        and topomap.vertex(e.regions[0]).floor != topomap.vertex(e.regions[1]).floor
    ]
    for e in across:
        failures.append(f"entrance {e.id} joins rooms on two storeys: {e.regions}")

    stairs = topomap.stairs()
    found, rooms_right = 0, 0
    for s in building.stairs:
        lo, hi = np.asarray(s.box_min[:2]), np.asarray(s.box_max[:2])
        cover = [
            v
            for v in stairs
            if v.floors is not None
            and tuple(v.floors) == tuple(s.floors)
            and _overlap(lo, hi, v.bbox_min[:2], v.bbox_max[:2]) > 0
        ]
        if not cover:
            failures.append(f"stairs {s.id} between floors {list(s.floors)} not found")
            continue
        found += 1
        got = {topomap.vertex(n).layout_id for n in topomap.neighbors(cover[0].id, "stairs_region")}
        if got == set(s.regions):
            rooms_right += 1
        else:
            failures.append(
                f"stairs {s.id}: open into rooms {sorted(x for x in got if x is not None)}, "
                f"truth {list(s.regions)}"
            )
    n_stairs = len(building.stairs)
    return {
        "storeys": len(building.floors),
        "floor_vertices": len(topomap.floor_vertices()),
        "stairs": n_stairs,
        "stairs_vertices": len(stairs),
        "stairs_found": found / n_stairs if n_stairs else 1.0,
        "stairs_rooms_right": rooms_right / found if found else (1.0 if not n_stairs else 0.0),
        "region_floors_right": len(right) / len(with_layout) if with_layout else 1.0,
        "entrances_across_storeys": len(across),
        "per_floor": per_floor,
        "failures": failures,
    }


def evaluate_storeys(
    query: SceneQuery,
    locator: RegionLocator,
    scan: Scan,
    gt: GroundTruth,
    topomap: TopoMap | None = None,
    held_out: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict[str, Any]:
    """The building's block of a scene's evaluation: :func:`evaluate_floor_map` of ``topomap``
    (when given) and per storey the surface accuracy of the held-out points ``(points,
    region ids)`` on it and its free-space figures (:func:`evaluate_free_space` with the
    storey's rooms, floor and cameras). ``failures`` is cut to 20 lines."""
    building = gt.building
    if building is None:
        raise ValueError("the ground truth is of one storey (no floors.json)")
    out: dict[str, Any] = (
        evaluate_floor_map(topomap, gt, scan) if topomap is not None else {"per_floor": {}}
    )
    out["failures"] = out.get("failures", [])[:20]
    cams = scan.camera_centers
    frame_floor = np.asarray(building.frame_floor)
    off_stairs = np.asarray(building.frame_stairs) < 0
    for f in building.floors:
        rooms = storey_truth(gt, building, f.index).regions
        per = out["per_floor"].setdefault(f.index, {})
        if held_out is not None:
            pts, rid = held_out
            mine = np.isin(rid, np.asarray(f.regions))
            acc = evaluate_regions(query, rooms, pts[mine], rid[mine])["region_accuracy"]
            per["accuracy"] = acc
            per["points"] = int(mine.sum())
            surface: tuple[np.ndarray, np.ndarray] | None = (pts[mine], rid[mine])
        else:
            surface = None
        on = (frame_floor == f.index) & off_stairs
        fs = evaluate_free_space(locator, rooms, cams[on], surface, floor=f.floor_z)
        per["free_space"] = fs
    return out
