"""The map of a building (issue 27, "floors"): one map per storey, joined under floor vertices,
with stairs between them.

A scan of several storeys (:func:`topofield.floors.find_floors`) is mapped one storey at a
time by :func:`~topofield.topomap.mapping.build_topomap` (``storey=(floors, k)``): the frames
whose camera stands on storey k, its own occupancy grid (the points in its height band, its
floor height), the layout's rooms on it, the doorways of those rooms only, and the objects
whose points lie on it. Every vertex carries its ``floor``; an entrance never joins two
storeys. The storeys' maps are then joined into one (fresh vertex and edge ids, storey by
storey, bottom up), rooms named as the whole layout names them (unique across the building),
and the building level added:

- a ``floor`` vertex per storey ("floor 1" the lowest): its box the storey's extent on its grid
  times its height band, with a ``floor_region`` edge to each of its rooms;
- a ``stairs`` vertex per flight (:class:`~topofield.floors.Stairs`): its box the footprint
  times the heights it climbs (lower floor to upper floor), ``floors`` the two storeys, a
  ``stairs_floor`` edge to each, and a ``stairs_region`` edge to the room it stands in on the
  lower storey and the room it opens into on the upper one (the room holding most of the free
  cells round its footprint on that storey's label grid; the nearest room's box where none).

```python
topomap = build_floor_topomap(scan, oracle, floors, occupancies, validator=prior)
topomap.floor_vertices()   # [floor 1, floor 2]
topomap.stairs()           # [stairs 1 (floors [0, 1])]
```
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from topofield.floors import FloorLayout, Stairs
from topofield.perception.protocols import Detector, TextEncoder
from topofield.scan.occupancy import UNKNOWN, OccupancyGrid
from topofield.scan.scan import Scan
from topofield.topomap.config import MapConfig, RegionOracle
from topofield.topomap.mapping import BuildState, build_topomap
from topofield.topomap.schema import Edge, EdgeType, MapMeta, TopoMap, Vertex
from topofield.topomap.validators import EdgeValidator, PriorValidator

__all__ = [
    "STAIRS_REACH",
    "add_building_level",
    "build_floor_topomap",
    "floor_name",
    "join_storeys",
    "storey_frames",
]

STAIRS_REACH = 0.5
"""How far round a flight's footprint the free cells that tell which room it opens into are
gathered, metres."""


def floor_name(index: int) -> str:
    """The name of storey ``index``: "floor 1" for the lowest (index 0), upwards."""
    return f"floor {index + 1}"


def storey_frames(scan: Scan, floors: FloorLayout, frames: Sequence[int]) -> list[list[int]]:
    """``frames`` split by the storey their camera stands on (its height band), bottom up."""
    frames = [int(i) for i in frames]
    out: list[list[int]] = [[] for _ in floors.floors]
    if not frames:
        return out
    storey = floors.floor_of(scan.poses[frames, :3, 3])
    for i, k in zip(frames, storey.tolist(), strict=True):
        out[k].append(i)
    return out


def build_floor_topomap(
    scan: Scan,
    oracle: RegionOracle,
    floors: FloorLayout,
    occupancies: Sequence[OccupancyGrid],
    text_encoder: TextEncoder | None = None,
    validator: EdgeValidator | None = None,
    config: MapConfig | None = None,
    detector: Detector | None = None,
    frame_indices: Sequence[int] | None = None,
    states: list[BuildState] | None = None,
) -> TopoMap:
    """The map of a scan of several storeys: each storey mapped on its own, joined under floor
    vertices, with stairs between them (module docstring).

    Args:
        floors: the scan's storeys and stairs.
        occupancies: one occupancy grid per storey, bottom up.
        states: filled with each storey's :class:`BuildState` when given.
        The rest: as :func:`~topofield.topomap.mapping.build_topomap`.
    """
    if len(occupancies) != len(floors.floors):
        raise ValueError(
            f"{len(floors.floors)} storeys need as many occupancy grids, got {len(occupancies)}"
        )
    config = config or MapConfig()
    validator = validator if validator is not None else PriorValidator(text_encoder)
    frames = list(range(len(scan))) if frame_indices is None else [int(i) for i in frame_indices]
    per_storey = storey_frames(scan, floors, frames)
    maps: list[TopoMap] = []
    built: list[BuildState] = []
    for k, grid in enumerate(occupancies):
        state = BuildState()
        maps.append(
            build_topomap(
                scan,
                oracle,
                grid,
                text_encoder,
                validator,
                config,
                detector,
                per_storey[k],
                state,
                storey=(floors, k),
            )
        )
        built.append(state)
    t0 = time.perf_counter()
    topomap, ids = join_storeys(maps, oracle.region_labels)
    if scan.regions is not None:
        names = scan.regions.names()
        for r in topomap.regions():
            if r.layout_id is not None and r.layout_id in names:
                r.name = names[r.layout_id]
    add_building_level(topomap, floors, occupancies, built, ids)
    topomap.meta.build_seconds["building"] = round(time.perf_counter() - t0, 4)  # type: ignore[attr-defined]
    if states is not None:
        states[:] = built
    return topomap


def join_storeys(
    maps: Sequence[TopoMap], region_labels: Sequence[str]
) -> tuple[TopoMap, list[dict[int, int]]]:
    """One map of the storeys' maps (bottom up): fresh vertex and edge ids, the ``regions``
    lists and edge endpoints following them, the meta of the lowest storey with per-storey
    figures under ``floors`` and the counts and stage seconds summed. Returns the map and,
    per storey, old vertex id -> new."""
    out = TopoMap(MapMeta(revision=0, region_labels=list(region_labels)))
    ids: list[dict[int, int]] = []
    summed: dict[str, Any] = {}
    seconds: dict[str, float] = {}
    per_floor: list[dict[str, Any]] = []
    frames_seen = 0
    for k, m in enumerate(maps):
        new: dict[int, int] = {}
        for v in m.iter_vertices():
            new[v.id] = out.new_vertex_id()
        for v in m.iter_vertices():
            copy = v.model_copy(deep=True)
            copy.id = new[v.id]
            copy.regions = [new[r] for r in v.regions]
            out.add_vertex(copy)
        for e in m.edges:
            copy_e = e.model_copy(deep=True)
            copy_e.id = out.new_edge_id()
            copy_e.start_node, copy_e.end_node = new[e.start_node], new[e.end_node]
            out.add_edge(copy_e)
        ids.append(new)
        extra = m.meta.model_extra or {}
        frames_seen += m.meta.frames_seen
        for key in (
            "trajectory_entrances",
            "doorway_entrances_moved",
            "trajectory_crossings_refused",
        ):
            summed[key] = summed.get(key, 0) + int(extra.get(key, 0))
        for key, sec in dict(extra.get("build_seconds", {})).items():
            seconds[key] = round(seconds.get(key, 0.0) + float(sec), 4)
        per_floor.append(
            {
                "floor": k,
                "floor_z": extra.get("floor_z"),
                "region_height": extra.get("region_height"),
                "frames_seen": m.meta.frames_seen,
                "counts": m.counts(),
            }
        )
        if k == 0:
            for key, value in extra.items():
                setattr(out.meta, key, value)
    out.meta.frames_seen = frames_seen
    rejected = [r for m in maps for r in (m.meta.model_extra or {}).get("rejected_edges", [])]
    for key, value in {
        **summed,
        "build_seconds": seconds,
        "floors": per_floor,
        "rejected_edges": rejected,
    }.items():
        setattr(out.meta, key, value)
    return out, ids


def _grid_extent(grid: OccupancyGrid) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) corners of the cells the grid knows (free or occupied), metres."""
    known = np.argwhere(grid.cells != UNKNOWN)
    o, res = np.asarray(grid.origin), grid.resolution
    if not len(known):
        h, w = grid.shape
        return o, o + np.array([w, h]) * res
    (iy0, ix0), (iy1, ix1) = known.min(axis=0), known.max(axis=0) + 1
    return o + np.array([ix0, iy0]) * res, o + np.array([ix1, iy1]) * res


def add_building_level(
    topomap: TopoMap,
    floors: FloorLayout,
    occupancies: Sequence[OccupancyGrid],
    states: Sequence[BuildState],
    ids: Sequence[dict[int, int]],
) -> None:
    """Floor vertices with their floor-region edges, stairs vertices with their stairs-floor and
    stairs-region edges (module docstring); ``states`` / ``ids``: each storey's build state and
    its vertex ids in ``topomap``."""
    floor_ids: list[int] = []
    for f, grid in zip(floors.floors, occupancies, strict=True):
        lo, hi = _grid_extent(grid)
        v = Vertex(
            id=topomap.new_vertex_id(),
            node_type="floor",
            class_name="floor",
            name=floor_name(f.index),
            bbox_center=(0.0, 0.0, 0.0),
            bbox_extent=(0.0, 0.0, 0.0),
            floor=f.index,
            caption=f"The {_ordinal(f.index)} storey, its floor at {f.floor_z:.2f} m.",
        )
        v.set_box(np.array([*lo, f.z_min]), np.array([*hi, max(f.z_max, f.z_min)]))
        topomap.add_vertex(v)
        floor_ids.append(v.id)
        for r in topomap.regions_on_floor(f.index):
            _edge(topomap, "floor_region", v.id, r.id, "contains", f"{floor_name(f.index)} "
                  f"contains the {r.display_name}.")  # fmt: skip
    for n, s in enumerate(floors.stairs):
        a, b = s.floors
        za, zb = floors.floors[a].floor_z, floors.floors[b].floor_z
        v = Vertex(
            id=topomap.new_vertex_id(),
            node_type="stairs",
            class_name="stairs",
            name=f"stairs {n + 1}",
            bbox_center=(0.0, 0.0, 0.0),
            bbox_extent=(0.0, 0.0, 0.0),
            floor=a,
            floors=[a, b],
            caption=f"Stairs between {floor_name(a)} and {floor_name(b)}.",
        )
        v.set_box(np.array([*s.xy_min, min(za, zb)]), np.array([*s.xy_max, max(za, zb)]))
        topomap.add_vertex(v)
        for k, how in ((a, "stands in"), (b, "opens into")):
            _edge(topomap, "stairs_floor", v.id, floor_ids[k], "connects",
                  f"The stairs reach {floor_name(k)}.")  # fmt: skip
            room = _stairs_room(topomap, s, states[k], ids[k], k)
            if room is not None:
                _edge(topomap, "stairs_region", v.id, room.id, how,
                      f"The stairs {how} the {room.display_name} on {floor_name(k)}.")  # fmt: skip


def _ordinal(index: int) -> str:
    n = index + 1
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def _edge(topomap: TopoMap, edge_type: EdgeType, a: int, b: int, rel: str, caption: str) -> None:
    topomap.add_edge(
        Edge(
            id=topomap.new_edge_id(),
            edge_type=edge_type,
            start_node=a,
            end_node=b,
            relationship=rel,
            caption=caption,
        )
    )


def _stairs_room(
    topomap: TopoMap, stairs: Stairs, state: BuildState, ids: dict[int, int], floor: int
) -> Vertex | None:
    """The room of storey ``floor`` a flight stands in / opens into: the region vertex holding
    most free cells of the storey's label grid within :data:`STAIRS_REACH` of its footprint,
    else the room whose box lies nearest the footprint."""
    rooms = topomap.regions_on_floor(floor)
    if not rooms:
        return None
    lo = np.asarray(stairs.xy_min) - STAIRS_REACH
    hi = np.asarray(stairs.xy_max) + STAIRS_REACH
    labels = state.labels
    if labels is not None and labels.vertex_of_cell is not None:
        h, w = labels.shape
        iy, ix = np.mgrid[0:h, 0:w]
        xy = labels.cell_centers(iy.ravel(), ix.ravel())
        near = np.all((xy >= lo) & (xy <= hi), axis=1)
        owner = labels.vertex_of_cell.ravel()[near]
        owner = owner[owner >= 0]
        if owner.size:
            vid, count = np.unique(owner, return_counts=True)
            best = int(vid[int(np.argmax(count))])
            if best in ids:
                return topomap.vertex(ids[best])
    centre = 0.5 * (np.asarray(stairs.xy_min) + np.asarray(stairs.xy_max))

    def gap(r: Vertex) -> float:
        d = np.maximum(np.maximum(r.bbox_min[:2] - centre, centre - r.bbox_max[:2]), 0.0)
        return float(np.hypot(*d))

    return min(rooms, key=gap)
