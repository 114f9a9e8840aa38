"""Topometric mapping (paper, "Mapping"): a scan + the trained field -> a :class:`TopoMap`.

Stages (timed separately in ``meta["build_seconds"]``):

1. objects — detections with confidence above ``min_detection_score`` in every
   ``frame_stride``-th frame are back-projected and merged across frames into instances; those
   seen in at least ``min_observations`` frames become object vertices. This pass also measures
   the floor and ceiling heights from the frames' points.
2. regions — free space sampled on a grid just above the floor, labelled by the field
   (:mod:`topofield.topomap.free_space`). With a region layout (drawn, proposed or edited),
   one region vertex per room polygon (:mod:`topofield.topomap.room_vertices`). Without one,
   the labels are split into connected pieces per label (:mod:`topofield.topomap.regions`);
   pieces of one label are one room unless walls (occupied cells under no object) and doors
   part them: furniture in the middle of a room and unobserved floor do not.
3. entrances — where two region vertices meet on walkable space, and where the camera's own
   path crosses from one region vertex into another (never through a wall).
4. edges — candidates from geometry (:mod:`topofield.topomap.edges`), validated by an
   :class:`~topofield.topomap.validators.EdgeValidator`, then template captions.

A scan of several storeys is mapped one storey at a time (``storey``: the storey's frames,
grid, rooms and objects, every vertex with its ``floor``) and the storeys' maps joined by
:mod:`topofield.topomap.floors_map`.

World frame: metres, z up, x = east, y = north.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from topofield.floors import FloorLayout, layout_of_floor
from topofield.perception.protocols import Detector, TextEncoder
from topofield.scan.occupancy import OccupancyGrid
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan
from topofield.topomap.config import MapConfig, RegionOracle
from topofield.topomap.edges import (
    add_validated,
    assign_objects,
    object_object_candidates,
    object_region_votes,
    refresh_captions,
    region_edges,
)
from topofield.topomap.entrances import (
    add_entrance_vertices,
    doorway_entrances,
    find_entrances,
    trajectory_entrances,
)
from topofield.topomap.free_space import FreeSpaceLabels, label_free_space
from topofield.topomap.objects import ObjectTracker, observe_detection, track_vertex
from topofield.topomap.region_boxes import (
    extend_region_boxes,
    label_hidden_cells,
    refine_region_boxes,
)
from topofield.topomap.regions import add_region_vertices, find_region_pieces
from topofield.topomap.room_vertices import layout_region_vertices
from topofield.topomap.schema import Edge, MapMeta, TopoMap, Vertex
from topofield.topomap.validators import EdgeDecision, EdgeValidator, PriorValidator
from topofield.topomap.walls import wall_cells

__all__ = ["BuildState", "build_topomap", "default_detector", "track_objects"]


@dataclass
class BuildState:
    """What mapping learned beside the map (for updating and diagnostics)."""

    labels: FreeSpaceLabels | None = None
    """The labelled free-space samples."""
    tracker: ObjectTracker | None = None
    """All object tracks (also those seen too rarely to be vertices)."""
    floor_z: float = 0.0
    """Floor height, metres."""
    height: float = 2.5
    """Floor-to-ceiling height used for region boxes, metres."""
    rejected: list[tuple[Edge, EdgeDecision]] = field(default_factory=list)
    """Candidate edges the validator refused, with its decisions."""


def default_detector(scan: Scan, config: MapConfig) -> Detector | None:
    """The scan's own instance annotations as detector, or None when it has none."""
    if len(scan.instance_table) == 0:
        return None
    from topofield.perception import get_detector

    return get_detector(
        "annotations", min_score=config.min_detection_score, instance_table=scan.instance_table
    )


def track_objects(
    scan: Scan,
    frame_indices: Sequence[int],
    detector: Detector | None,
    config: MapConfig,
    tracker: ObjectTracker | None = None,
) -> tuple[ObjectTracker, np.ndarray]:
    """Detect, back-project and merge objects over the frames; also returns a sample (K,) of
    the frames' point heights (z, metres) for floor / ceiling estimates."""
    tracker = tracker or ObjectTracker(config)
    heights = observe_objects(scan, frame_indices, detector, config, tracker)
    tracker.consolidate()
    z = np.concatenate(heights) if heights else np.zeros(0, np.float32)
    return tracker, z


def observe_objects(
    scan: Scan,
    frame_indices: Sequence[int],
    detector: Detector | None,
    config: MapConfig,
    tracker: ObjectTracker,
) -> list[np.ndarray]:
    """:func:`track_objects` without the consolidation: the frames' detections added to
    ``tracker`` frame after frame (so frames added later, in order, to the same tracker make
    the tracks one pass over all of them makes); returns each frame's point heights."""
    heights = []
    for frame in scan.frames(frame_indices):
        pts, valid, _ = frame.points(16, *scan.depth_range)
        heights.append(pts[valid, 2])
        if detector is None:
            continue
        for det in detector.detect(frame, scan.instance_table):
            if det.score < config.min_detection_score:
                continue
            obs = observe_detection(frame, det, config, scan.depth_range)
            if obs is not None:
                tracker.add(obs)
    return heights


def build_topomap(
    scan: Scan,
    oracle: RegionOracle,
    occupancy: OccupancyGrid,
    text_encoder: TextEncoder | None = None,
    validator: EdgeValidator | None = None,
    config: MapConfig | None = None,
    detector: Detector | None = None,
    frame_indices: Sequence[int] | None = None,
    state: BuildState | None = None,
    storey: tuple[FloorLayout, int] | None = None,
    tracked: tuple[ObjectTracker, np.ndarray] | None = None,
) -> TopoMap:
    """Build the topometric map of a scan from the field.

    Args:
        scan: posed RGB-D frames (objects are detected in them).
        oracle: the field's region inference (:class:`~topofield.topomap.config.RegionOracle`).
        occupancy: free space at robot height (world x-y).
        text_encoder: sentence encoder for the default :class:`PriorValidator`.
        validator: edge validator; None = ``PriorValidator(text_encoder)``.
        config: mapping parameters.
        detector: object detector; None = the scan's instance annotations (no objects when the
            scan has none).
        frame_indices: frames to use (default all).
        state: filled with the labelled samples, object tracks and rejected edges when given.
        storey: (the scan's floors, k): map storey k alone — ``occupancy`` and
            ``frame_indices`` are that storey's, its floor height and ceiling come from the
            floor layout, its rooms are the layout's rooms on it
            (:func:`~topofield.floors.layout_of_floor`), only objects whose points lie in its
            height band are kept, and every vertex gets ``floor`` k.
        tracked: :func:`track_objects`'s result over the used frames (every
            ``config.frame_stride``-th of ``frame_indices``), when the caller has it (a live
            scene tracks its frames as they come); None: tracked here. Not changed: a storey
            keeps its objects in a copy of the tracker.

    Returns:
        The map, ``meta.revision`` 0, with ``meta["build_seconds"]`` per stage.
    """
    config = config or MapConfig()
    state = state if state is not None else BuildState()
    validator = validator if validator is not None else PriorValidator(text_encoder)
    frames = list(range(len(scan))) if frame_indices is None else [int(i) for i in frame_indices]
    used = frames[:: config.frame_stride]
    if detector is None:
        detector = default_detector(scan, config)
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    tracker, heights = tracked or track_objects(scan, used, detector, config)
    timings["objects"] = time.perf_counter() - t0
    layout = scan.regions if config.regions_from_layout and scan.regions else None
    if storey is not None:
        floors, level = storey
        floor = floors.floors[level]
        # an object seen through the stairwell from this storey stands on another one (the
        # caller's tracker, a live scene's, keeps every storey's tracks)
        tracker = copy.copy(tracker)
        tracker.tracks = [
            t for t in tracker.tracks if _on_storey(t.points, t.lo, t.hi, floors, level)
        ]
        config = dataclasses.replace(
            config, floor_z=floor.floor_z, region_height=_storey_height(floors, level)
        )
        if layout is not None:
            layout = layout_of_floor(layout, floors.floors, level)
    floor_z, height = _floor_and_height(heights, config)

    topomap = TopoMap(
        MapMeta(
            revision=0,
            region_labels=list(oracle.region_labels),
            frames_seen=len(used),
        )
    )
    t0 = time.perf_counter()
    labels, occ_walls, label_walls = _add_regions(
        topomap, occupancy, oracle, tracker, floor_z, height, config, layout
    )
    timings["regions"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    rooms = scan.regions
    if storey is not None and rooms is not None:
        rooms = layout_of_floor(rooms, storey[0].floors, storey[1])
    counts = _add_entrances(
        topomap, scan, frames, labels, occupancy, occ_walls, floor_z, config, rooms
    )
    timings["entrances"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    points = _add_object_vertices(topomap, tracker, config)
    timings["object_vertices"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    state.rejected = _fit_boxes_and_edges(
        topomap, labels, label_walls, oracle, validator, points, config, layout
    )
    timings["edges"] = time.perf_counter() - t0

    state.labels, state.tracker, state.floor_z, state.height = labels, tracker, floor_z, height
    if storey is not None:
        for vertex in topomap.iter_vertices():
            vertex.floor = storey[1]
    meta = topomap.meta
    extra = {
        "scan": scan.name,
        "floor_z": floor_z,
        "region_height": height,
        "validator": validator.name,
        **counts,
        "build_seconds": {k: round(v, 4) for k, v in timings.items()},
        "rejected_edges": [
            {
                "edge_type": e.edge_type,
                "start_node": e.start_node,
                "end_node": e.end_node,
                "reason": d.reason,
                "source": d.source,
            }
            for e, d in state.rejected
        ],
        "config": _jsonable(dataclasses.asdict(config)),
    }
    for k, v in extra.items():
        setattr(meta, k, v)
    return topomap


def _on_storey(
    points: np.ndarray, lo: np.ndarray, hi: np.ndarray, floors: FloorLayout, k: int
) -> bool:
    """Whether an object track stands on storey ``k``: the median height of its points (of its
    box where it has none) lies in the storey's band."""
    z = float(np.median(points[:, 2])) if len(points) else 0.5 * float(lo[2] + hi[2])
    return int(floors.floor_of(np.array([z]))[0]) == k


def _storey_height(floors: FloorLayout, k: int) -> float:
    """Floor-to-ceiling height of storey ``k`` (to its band's top where no ceiling was seen
    above its cameras' heads), metres, at least 2."""
    f = floors.floors[k]
    head = (f.camera_z if f.camera_z is not None else f.floor_z) + 0.3
    top = f.ceiling_z if f.ceiling_z is not None and f.ceiling_z >= head else f.z_max
    return max(2.0, float(top - f.floor_z))


def _floor_and_height(heights: np.ndarray, config: MapConfig) -> tuple[float, float]:
    """(floor z, floor-to-ceiling height) in metres: the configured values, else the 1st and
    99.5th percentiles of the frames' point heights (at least 2 m apart)."""
    if config.floor_z is not None:
        floor_z = float(config.floor_z)
    else:
        floor_z = float(np.percentile(heights, 1.0)) if len(heights) else 0.0
    if config.region_height is not None:
        height = float(config.region_height)
    else:
        height = float(np.percentile(heights, 99.5)) - floor_z if len(heights) else 2.5
        height = max(height, 2.0)
    return floor_z, height


def _add_regions(
    topomap: TopoMap,
    occupancy: OccupancyGrid,
    oracle: RegionOracle,
    tracker: ObjectTracker,
    floor_z: float,
    height: float,
    config: MapConfig,
    layout: RegionLayout | None = None,
) -> tuple[FreeSpaceLabels, np.ndarray, np.ndarray]:
    """Region vertices: one per room of ``layout``, else from the labelled free space parted
    by walls; returns (the labels, wall cells on the occupancy grid, wall cells on the label
    grid)."""
    labels = label_free_space(occupancy, oracle, floor_z, config)
    # walls = occupied cells under no object standing on the floor (furniture does not part
    # rooms, walls do)
    standing = [
        t
        for t in tracker.tracks
        if t.observations >= config.min_observations and t.lo[2] < floor_z + 0.3
    ]
    occ_walls, label_walls = wall_cells(
        occupancy,
        labels,
        [(t.lo, t.hi) for t in standing],
        object_points=[t.points for t in standing],
        # furniture seen from above only (a nightstand's top) explains the wall cells at its
        # sides, though its bottom was not seen standing on the floor
        face_boxes=[
            (t.lo, t.hi)
            for t in tracker.tracks
            if t.observations >= config.min_observations and t.lo[2] < floor_z + 0.8
        ],
    )
    if layout is not None:
        layout_region_vertices(topomap, labels, layout, floor_z, height, config)
    else:
        pieces = find_region_pieces(labels, config)
        add_region_vertices(topomap, labels, pieces, floor_z, height, config, walls=label_walls)
    return labels, occ_walls, label_walls


def _add_entrances(
    topomap: TopoMap,
    scan: Scan,
    frames: list[int],
    labels: FreeSpaceLabels,
    occupancy: OccupancyGrid,
    occ_walls: np.ndarray,
    floor_z: float,
    config: MapConfig,
    rooms: RegionLayout | None,
) -> dict[str, int]:
    """Entrance vertices where region vertices meet, where the camera's path crosses between
    them, moved into the doorways of ``rooms`` (the layout's, or a storey's rooms); returns the
    counts the map's meta records."""
    candidates = find_entrances(labels, config)
    refused, from_path = 0, 0
    if config.trajectory_entrances and len(frames) > 1:
        # the camera's path in time order (all the frames given, not only the detection stride)
        camera_xy = scan.poses[sorted(frames), :2, 3]
        extra, refused = trajectory_entrances(
            labels, occupancy, occ_walls, camera_xy, candidates, config
        )
        candidates = candidates + extra
        from_path = len(extra)
    doorways = 0
    if config.doorway_entrances and rooms is not None:
        candidates, doorways = doorway_entrances(
            candidates, topomap, rooms, occupancy, occ_walls, config
        )
    add_entrance_vertices(topomap, candidates, floor_z, config)
    return {
        "trajectory_entrances": from_path,
        "doorway_entrances_moved": doorways,
        "trajectory_crossings_refused": refused,
    }


def _add_object_vertices(
    topomap: TopoMap, tracker: ObjectTracker, config: MapConfig
) -> dict[int, np.ndarray]:
    """An object vertex per track seen often enough; returns vertex id -> the track's points."""
    points: dict[int, np.ndarray] = {}
    for track in tracker.tracks:
        if track.observations < config.min_observations:
            continue
        v = topomap.add_vertex(track_vertex(topomap, track))
        track.vertex_id = v.id
        points[v.id] = track.points
    return points


def _fit_boxes_and_edges(
    topomap: TopoMap,
    labels: FreeSpaceLabels,
    label_walls: np.ndarray,
    oracle: RegionOracle,
    validator: EdgeValidator,
    points: dict[int, np.ndarray],
    config: MapConfig,
    layout: RegionLayout | None = None,
) -> list[tuple[Edge, EdgeDecision]]:
    """Region boxes trimmed and grown to the walls (rooms of a layout keep their polygons'
    bounds), then the validated edges and captions; returns the candidate edges the validator
    refused."""
    objects = topomap.objects()
    if layout is None:
        # provisional members (best vote) trim the region boxes; then vote again and validate
        votes = object_region_votes(topomap, objects, oracle, config, points)
        members: dict[int, list[Vertex]] = {}
        for o in objects:
            if votes.get(o.id):
                members.setdefault(votes[o.id][0][0], []).append(o)
        refine_region_boxes(topomap, labels, config, members)
        hidden = label_hidden_cells(labels, label_walls, oracle, config)
        extend_region_boxes(topomap, labels, label_walls, config, hidden)
    votes = object_region_votes(topomap, objects, oracle, config, points, layout)
    _, rejected = assign_objects(topomap, objects, votes, validator, config)
    _, rejected2 = add_validated(
        topomap, object_object_candidates(topomap, config), validator, config
    )
    add_validated(topomap, region_edges(topomap), validator, config)
    refresh_captions(topomap, config)
    return [*rejected, *rejected2]


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
