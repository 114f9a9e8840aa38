"""Ground-truth evaluation of a topometric map, and ground-truth region oracles.

Metrics of :func:`evaluate_topomap` (synthetic scans carry the ground truth):

- ``region_iou_mean``: GT rooms matched one-to-one to region vertices of the same label
  (Hungarian, by IoU); mean over GT rooms of the **2D (x-y) box IoU** between the vertex box
  and the room polygon's bounding box (0 for an unmatched room).
- ``entrance_recall`` / ``entrance_precision``: an entrance vertex matches a GT door when it
  connects the region vertices matched to the door's two rooms and its box centre lies within
  ``entrance_distance`` (x-y) of the door's opening (its centre ± half its width along the
  wall); one-to-one, nearest first.
- ``object_recall``: share of GT objects visible in at least ``min_visible_frames`` frames
  (counted from the scan's instance masks, ``min_pixels`` pixels or more) matched to an object
  vertex of the same class whose box centre lies within ``object_distance`` (3D).
- ``object_region_edge_accuracy``: share of matched objects whose object-region edge points to
  the region vertex matched to the object's GT room.
- ``one_vertex_per_room``: share of GT rooms holding the box centre of exactly one region
  vertex, of the room's label (in a building: in 3-D, the room's own storey).
- ``entrances_through_walls``: unmatched entrance vertices centred on a GT wall (occupied
  cells under no object), away from every door.
- ``plan_success_rate``: for every pair of rooms that a door path connects in the ground truth
  (both orders when ``ordered_pairs``), plan from
  the free cell nearest the GT room centre that can reach the rest of the flat (largest
  connected piece of the GT free space inflated by the robot radius plus
  :data:`START_CLEARANCE`; a centre can lie in a pocket behind furniture, or one that only a
  gap as wide as the robot joins to the room) to the region vertex of the other room; success when
  a plan comes back and its last waypoint lies in that room.
- ``plan_length_ratio``: mean over successes of the waypoint path length over the shortest
  8-connected path on the GT occupancy grid (inflated by the planner's robot radius) between
  the same two points.

Oracles: :class:`LayoutOracle` answers from the region layout (one-hot scores);
:class:`NoisyOracle` adds the errors a learned field makes (wrong labels near walls, a few in
the open), deterministic and spatially coherent.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np
from scipy import ndimage
from scipy.cluster.hierarchy import DisjointSet
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from topofield.errors import PlanningError
from topofield.scan.ground_truth import Entrance, GroundTruth
from topofield.scan.instances import InstanceInfo
from topofield.scan.occupancy import OCCUPIED, OccupancyGrid
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan
from topofield.topomap.planning import Planner
from topofield.topomap.relations import box_iou
from topofield.topomap.schema import TopoMap, Vertex

__all__ = [
    "MAP_METRICS",
    "START_CLEARANCE",
    "LayoutOracle",
    "NoisyOracle",
    "evaluate_topomap",
    "grid_distances",
    "instance_visibility",
    "match_regions",
]

MAP_METRICS: tuple[str, ...] = (
    "region_iou_mean",
    "entrance_recall",
    "entrance_precision",
    "object_recall",
    "object_region_edge_accuracy",
    "plan_success_rate",
    "plan_length_ratio",
)
"""The headline figures every :func:`evaluate_topomap` result carries (``topofield eval``'s
"Topometric map" table, ``benchmarks topomap``), in the order they are shown."""

START_CLEARANCE = 0.1
"""Metres of free space beyond the robot radius that a plan's start must keep to the rest of
the flat (``plan_success_rate``)."""


class LayoutOracle:
    """A perfect field: one-hot region scores from the layout (all zeros outside every region)."""

    def __init__(self, layout: RegionLayout, use_height: bool = False) -> None:
        """``use_height``: a point is in a room only within the room's z range too (a
        building's layout, whose storeys' rooms share x-y)."""
        self.layout = layout
        self.region_labels: list[str] = list(layout.labels)
        self.use_height = use_height

    def region_scores(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, R) float32 one-hot scores."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        li = self.layout.label_index_of(pts if self.use_height else pts[:, :2])
        out = np.zeros((len(pts), len(self.region_labels)), dtype=np.float32)
        ok = np.flatnonzero(li >= 0)
        out[ok, li[ok]] = 1.0
        return out


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser on uint64 arrays."""
    x = (x + np.uint64(0x9E3779B97F4A7C15)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    x = ((x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    x = ((x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    return cast(np.ndarray, x ^ (x >> np.uint64(31)))


def _unit(h: np.ndarray) -> np.ndarray:
    return cast(np.ndarray, (h >> np.uint64(11)).astype(np.float64) / float(1 << 53))


class NoisyOracle(LayoutOracle):
    """The layout with a learned field's typical mistakes.

    The plane is cut into ``cell`` m lattice cells; a cell whose centre lies within ``band`` m
    of a region boundary (walls, doors) takes another label with probability ``p_wall``, any
    other cell with probability ``p_interior``. The other label is a random one
    (``confuse="random"``) or, near a boundary, the label of the region across it
    (``confuse="across"``: the bleeding across walls and doors that fields show).
    Deterministic for a ``seed`` (the same point always gets the same answer, like a field).
    """

    def __init__(
        self,
        layout: RegionLayout,
        p_wall: float = 0.3,
        p_interior: float = 0.02,
        band: float = 0.4,
        cell: float = 0.25,
        seed: int = 0,
        confuse: str = "random",
    ) -> None:
        super().__init__(layout)
        if confuse not in ("random", "across"):
            raise ValueError(f"confuse must be 'random' or 'across', got {confuse!r}")
        self.p_wall, self.p_interior, self.band = p_wall, p_interior, band
        self.cell, self.seed, self.confuse = cell, seed, confuse
        segs = [np.stack([r.polygon, np.roll(r.polygon, -1, axis=0)], axis=1) for r in layout]
        self._segments = np.concatenate(segs) if segs else np.zeros((0, 2, 2))

    def _boundary(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance of each point to the nearest region boundary, and that boundary point."""
        a, b = self._segments[:, 0], self._segments[:, 1]  # (S, 2)
        ab = b - a
        t = np.einsum("nsd,sd->ns", xy[:, None, :] - a[None], ab)
        t = np.clip(t / np.maximum(np.einsum("sd,sd->s", ab, ab), 1e-12), 0.0, 1.0)
        closest = a[None] + t[..., None] * ab[None]  # (N, S, 2)
        d = np.linalg.norm(xy[:, None, :] - closest, axis=2)
        k = np.argmin(d, axis=1)
        rows = np.arange(len(xy))
        return d[rows, k], closest[rows, k]

    def region_scores(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        li = self.layout.label_index_of(pts[:, :2])
        n_labels = len(self.region_labels)
        if n_labels > 1 and len(pts):
            cells = np.floor(pts[:, :2] / self.cell).astype(np.int64)
            key = (
                (cells[:, 0].astype(np.uint64) * np.uint64(0x1F123BB5))
                ^ (cells[:, 1].astype(np.uint64) * np.uint64(0x5F356495))
                ^ np.uint64(self.seed * 0x2545F491 + 1)
            )
            h1 = _mix(key)
            h2 = _mix(h1)
            uniq, inv = np.unique(cells, axis=0, return_inverse=True)
            inv = inv.ravel()
            centres = (uniq + 0.5) * self.cell
            dist, closest = self._boundary(centres)
            near = dist[inv] < self.band
            p = np.where(near, self.p_wall, self.p_interior)
            flip = (_unit(h1) < p) & (li >= 0)
            other = (li + 1 + (h2 % np.uint64(n_labels - 1)).astype(np.int64)) % n_labels
            if self.confuse == "across":
                # the label just across the nearest boundary, seen from the cell centre
                step = closest - centres
                norm = np.maximum(np.linalg.norm(step, axis=1, keepdims=True), 1e-9)
                across = self.layout.label_index_of(closest + step / norm * 0.15)
                own = self.layout.label_index_of(centres)
                across = np.where(across == own, -1, across)[inv]
                other = np.where(near & (across >= 0), across, other)
            li = np.where(flip, other, li)
        out = np.zeros((len(pts), n_labels), dtype=np.float32)
        ok = np.flatnonzero(li >= 0)
        out[ok, li[ok]] = 1.0
        return out


def instance_visibility(
    scan: Scan, min_pixels: int = 50, frame_indices: Sequence[int] | None = None
) -> dict[int, int]:
    """Instance id -> number of frames in which it covers at least ``min_pixels`` pixels."""
    counts: dict[int, int] = {}
    indices = range(len(scan)) if frame_indices is None else frame_indices
    for frame in scan.frames(indices):
        if frame.instances is None:
            continue
        ids, n = np.unique(frame.instances, return_counts=True)
        for i, c in zip(ids.tolist(), n.tolist(), strict=True):
            if i > 0 and c >= min_pixels:
                counts[i] = counts.get(i, 0) + 1
    return counts


def match_regions(
    topomap: TopoMap, layout: RegionLayout
) -> tuple[dict[int, int], dict[int, float]]:
    """GT region id -> matched region vertex id, and GT region id -> 2D box IoU (Hungarian on IoU,
    labels must agree)."""
    regions = list(layout)
    verts = topomap.regions()
    if not regions or not verts:
        return {}, {r.id: 0.0 for r in regions}
    iou = np.zeros((len(regions), len(verts)))
    for i, r in enumerate(regions):
        lo, hi = r.bounds
        for j, v in enumerate(verts):
            if v.class_name == r.label:
                iou[i, j] = box_iou(lo, hi, v.bbox_min[:2], v.bbox_max[:2])
    rows, cols = linear_sum_assignment(-iou)
    match, ious = {}, {r.id: 0.0 for r in regions}
    for i, j in zip(rows, cols, strict=True):
        if iou[i, j] > 0:
            match[regions[i].id] = verts[j].id
            ious[regions[i].id] = float(iou[i, j])
    return match, ious


def grid_distances(free: np.ndarray, start: tuple[int, int], resolution: float) -> np.ndarray:
    """Shortest 8-connected path length (metres, no corner cutting) from ``start`` (iy, ix) to
    every cell of a free mask (inf where unreachable). Same moves as
    :func:`~topofield.topomap.pathfinding.grid_astar`."""
    h, w = free.shape
    idx = np.arange(h * w).reshape(h, w)
    rows, cols, costs = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ys, ye = max(0, -dy), h - max(0, dy)
        xs, xe = max(0, -dx), w - max(0, dx)
        a = free[ys:ye, xs:xe] & free[ys + dy : ye + dy, xs + dx : xe + dx]
        if dy and dx:
            a &= free[ys + dy : ye + dy, xs:xe] & free[ys:ye, xs + dx : xe + dx]
        src = idx[ys:ye, xs:xe][a]
        dst = idx[ys + dy : ye + dy, xs + dx : xe + dx][a]
        rows += [src, dst]
        cols += [dst, src]
        c = np.sqrt(2.0) if dy and dx else 1.0
        costs += [np.full(len(src), c), np.full(len(src), c)]
    graph = coo_matrix(
        (np.concatenate(costs), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w, h * w)
    ).tocsr()
    d = dijkstra(graph, directed=False, indices=start[0] * w + start[1])
    return cast(np.ndarray, d.reshape(h, w) * resolution)  # scipy is untyped


def evaluate_topomap(
    topomap: TopoMap,
    ground_truth: GroundTruth,
    planner: Planner | Callable[[TopoMap], Planner] | None = None,
    *,
    scan: Scan | None = None,
    visibility: dict[int, int] | None = None,
    min_visible_frames: int = 3,
    min_pixels: int = 50,
    entrance_distance: float = 0.6,
    object_distance: float = 0.5,
    ordered_pairs: bool = False,
) -> dict[str, Any]:
    """The map's metrics against ground truth (see the module docstring).

    Args:
        planner: a :class:`Planner` or a factory ``topomap -> Planner``; None skips planning
            (NaN metrics).
        scan: to count object visibility (or pass ``visibility`` from
            :func:`instance_visibility`); without either every GT object counts.

    Returns:
        The seven metrics (floats), ``"region_iou_min"`` (the worst room, 0 when a room has
        no region vertex), ``"plan_length_ratio_max"`` (the worst pair), ``"counts"``
        (dict) and ``"failures"`` (list of str, one line per miss).
    """
    gt = ground_truth
    layout = gt.regions
    failures: list[str] = []
    match, ious = match_regions(topomap, layout)
    region_iou_mean = float(np.mean(list(ious.values()))) if ious else 0.0
    for rid, iou in ious.items():
        if iou < 0.7:
            failures.append(f"region {rid} ({layout[rid].label}): IoU {iou:.2f}")

    ents = topomap.entrances()
    used, matched_doors = _match_entrances(ents, gt, match, entrance_distance, failures)
    entrance_recall = len(matched_doors) / len(gt.entrances) if gt.entrances else 1.0
    through_walls = _entrances_through_walls(
        [e for e in ents if e.id not in used], gt, entrance_distance
    )
    for e in through_walls:
        failures.append(
            f"entrance vertex {e.id} at {np.round(e.bbox_center[:2], 2).tolist()} lies in a wall"
        )
    one_vertex = _one_vertex_per_room(topomap, layout, failures)
    entrance_precision = len(used) / len(ents) if ents else (1.0 if not gt.entrances else 0.0)

    if visibility is None and scan is not None:
        visibility = instance_visibility(scan, min_pixels)
    gt_objects = [
        i
        for i in gt.instances
        if i.bbox_min is not None
        and (visibility is None or visibility.get(i.id, 0) >= min_visible_frames)
    ]
    objs = topomap.objects()
    obj_match = _match_objects(gt_objects, objs, object_distance, failures)
    object_recall = len(obj_match) / len(gt_objects) if gt_objects else 1.0
    edge_acc = _object_region_accuracy(topomap, gt, match, obj_match, failures)

    ratios: list[float]
    success_rate, ratios, n_pairs = float("nan"), [], 0
    if planner is not None:
        pl = planner if isinstance(planner, Planner) else planner(topomap)
        success_rate, ratios, n_pairs = _evaluate_plans(pl, gt, match, ordered_pairs, failures)

    return {
        "region_iou_mean": region_iou_mean,
        "region_iou_min": float(min(ious.values())) if ious else 0.0,
        "one_vertex_per_room": one_vertex,
        "entrances_through_walls": len(through_walls),
        "entrance_recall": entrance_recall,
        "entrance_precision": entrance_precision,
        "object_recall": object_recall,
        "object_region_edge_accuracy": edge_acc,
        "plan_success_rate": success_rate,
        "plan_length_ratio": float(np.mean(ratios)) if ratios else float("nan"),
        "plan_length_ratio_max": float(np.max(ratios)) if ratios else float("nan"),
        "counts": {
            "gt_regions": len(layout),
            "region_vertices": len(topomap.regions()),
            "gt_entrances": len(gt.entrances),
            "entrance_vertices": len(ents),
            "gt_objects_visible": len(gt_objects),
            "object_vertices": len(objs),
            "objects_matched": len(obj_match),
            "plan_pairs": n_pairs,
        },
        "failures": failures,
    }


def _match_entrances(
    ents: list[Vertex],
    gt: GroundTruth,
    match: dict[int, int],
    entrance_distance: float,
    failures: list[str],
) -> tuple[set[int], set[int]]:
    """(entrance vertex ids, door ids) matched one to one, nearest first: an entrance of the
    two rooms' region vertices within ``entrance_distance`` of the door's opening. Appends a
    line per door not found and per spurious entrance to ``failures``."""
    used: set[int] = set()
    cand = []
    for door in gt.entrances:
        va, vb = match.get(door.regions[0]), match.get(door.regions[1])
        for e in ents:
            if va is None or vb is None or set(e.regions) != {va, vb}:
                continue
            d = _door_distance(door, np.asarray(e.bbox_center[:2]))
            if d <= entrance_distance:
                cand.append((d, door.id, e.id))
    matched_doors: set[int] = set()
    for _d, did, eid in sorted(cand):
        if did in matched_doors or eid in used:
            continue
        matched_doors.add(did)
        used.add(eid)
    for door in gt.entrances:
        if door.id not in matched_doors:
            failures.append(
                f"door {door.id} between regions {door.regions} at {door.center[:2]} not found"
            )
    for e in ents:
        if e.id not in used:
            failures.append(
                f"spurious entrance vertex {e.id} at {np.round(e.bbox_center[:2], 2).tolist()} {e.regions}"
            )
    return used, matched_doors


def _match_objects(
    gt_objects: list[InstanceInfo],
    objs: list[Vertex],
    object_distance: float,
    failures: list[str],
) -> dict[int, int]:
    """GT instance id -> object vertex id: a one-to-one assignment (Hungarian) of vertices of
    the instance's class within ``object_distance`` of its box centre, least distance in all.
    Appends a line per instance not found to ``failures``."""
    obj_match: dict[int, int] = {}
    if gt_objects and objs:
        cost = np.full((len(gt_objects), len(objs)), 1e6)
        for i, g in enumerate(gt_objects):
            c = (np.asarray(g.bbox_min) + np.asarray(g.bbox_max)) / 2
            for j, o in enumerate(objs):
                if o.class_name == g.label:
                    d = float(np.linalg.norm(np.asarray(o.bbox_center) - c))
                    if d <= object_distance:
                        cost[i, j] = d
        rows, cols = linear_sum_assignment(cost)
        obj_match = {
            gt_objects[i].id: objs[j].id
            for i, j in zip(rows, cols, strict=True)
            if cost[i, j] < 1e6
        }
    for g in gt_objects:
        if g.id not in obj_match:
            failures.append(f"object {g.id} ({g.label}) not found")
    return obj_match


def _object_region_accuracy(
    topomap: TopoMap,
    gt: GroundTruth,
    match: dict[int, int],
    obj_match: dict[int, int],
    failures: list[str],
) -> float:
    """Share of matched objects whose object-region edge goes to the region vertex matched to
    the instance's room (its own, else the room holding its box centre)."""
    correct = 0
    for gid, vid in obj_match.items():
        info = gt.instances[gid]
        region_id = info.region_id
        if region_id is None:
            c = (np.asarray(info.bbox_min) + np.asarray(info.bbox_max)) / 2
            region_id = int(gt.regions.region_of(c[None, :2])[0])
        want = match.get(region_id)
        got = topomap.region_of_object(vid)
        if want is not None and got is not None and got.id == want:
            correct += 1
        else:
            failures.append(
                f"object {gid} ({info.label}) -> region vertex {got.id if got else None}, expected {want}"
            )
    return correct / len(obj_match) if obj_match else 0.0


def _door_distance(door: Entrance, xy: np.ndarray) -> float:
    """Distance (x-y, metres) from a point to a door's opening (a segment of the door's width
    along its wall; a wide open-plan opening is matched anywhere along it)."""
    c = np.asarray(door.center[:2], dtype=np.float64)
    along = np.array([0.0, 1.0]) if door.normal_axis == "x" else np.array([1.0, 0.0])
    t = float(np.clip(np.dot(xy - c, along), -door.width / 2, door.width / 2))
    return float(np.linalg.norm(xy - (c + t * along)))


def _entrances_through_walls(
    ents: list[Vertex], gt: GroundTruth, entrance_distance: float
) -> list[Vertex]:
    """Unmatched entrance vertices whose box centre lies on (within 0.1 m of) a wall of the
    ground truth (occupied cells under no object box, grown by a cell: the grid rasterises a
    piece of furniture up to a cell beyond its box) and away from every door."""
    occ = gt.occupancy
    if occ is None or not ents:
        return []
    walls = occ.cells == OCCUPIED
    h, w = occ.shape
    ys, xs = np.mgrid[0:h, 0:w]
    centres = occ.cell_to_world(np.stack([xs.ravel(), ys.ravel()], axis=1)).reshape(h, w, 2)
    for info in gt.instances:
        if info.bbox_min is None or info.bbox_max is None:
            continue
        lo = np.asarray(info.bbox_min[:2]) - occ.resolution
        hi = np.asarray(info.bbox_max[:2]) + occ.resolution
        walls &= ~np.all((centres >= lo) & (centres <= hi), axis=2)
    near = ndimage.binary_dilation(walls, iterations=max(1, round(0.1 / occ.resolution)))
    out = []
    for e in ents:
        xy = np.asarray(e.bbox_center[:2])
        if any(_door_distance(d, xy) <= entrance_distance for d in gt.entrances):
            continue
        c = occ.world_to_cell(xy[None])[0]
        if occ.inside(c[None])[0] and near[c[1], c[0]]:
            out.append(e)
    return out


def _one_vertex_per_room(topomap: TopoMap, layout: RegionLayout, failures: list[str]) -> float:
    """Share of ground-truth rooms that hold the box centre of exactly one region vertex, of
    the room's label (a room split in two by a sofa, or two rooms merged into one vertex,
    fails). In a building's map (floor vertices) the centre is taken in 3-D, so a room holds
    only the vertices of its own storey (rooms stacked on two storeys share their x-y)."""
    if len(layout) == 0:
        return 1.0
    verts = topomap.regions()
    dims = 3 if topomap.floor_count > 1 else 2
    centres = np.array([v.bbox_center[:dims] for v in verts]).reshape(-1, dims)
    inside = layout.region_of(centres) if len(verts) else np.zeros(0, dtype=np.int64)
    good = 0
    for r in layout:
        mine = [v for v, rid in zip(verts, inside, strict=True) if rid == r.id]
        if len(mine) == 1 and mine[0].class_name == r.label:
            good += 1
        else:
            failures.append(
                f"room {r.id} ({r.label}): {len(mine)} region vertices "
                f"{[(v.id, v.class_name) for v in mine]}"
            )
    return good / len(layout)


def _door_components(gt: GroundTruth) -> dict[int, int]:
    """Room id -> id of its piece of the ground-truth door graph."""
    rooms = [r.id for r in gt.regions]
    pieces = DisjointSet(rooms)
    for d in gt.entrances:
        a, b = d.regions
        if a in pieces and b in pieces:
            pieces.merge(a, b)
    return {k: int(pieces[k]) for k in rooms}


def _room_centre(layout: RegionLayout, rid: int) -> np.ndarray:
    poly = layout[rid].polygon
    x, y = poly[:, 0], poly[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    a = cross.sum() / 2
    if abs(a) < 1e-9:
        return cast(np.ndarray, poly.mean(axis=0))
    c = np.array([((x + np.roll(x, -1)) * cross).sum(), ((y + np.roll(y, -1)) * cross).sum()])
    return cast(np.ndarray, c / (6 * a))


def _evaluate_plans(
    planner: Planner,
    gt: GroundTruth,
    match: dict[int, int],
    ordered: bool,
    failures: list[str],
) -> tuple[float, list[float], int]:
    occ = gt.occupancy
    if occ is None:
        raise ValueError("planning metrics need the ground-truth occupancy grid")
    inflated: OccupancyGrid = occ.inflated(planner.config.robot_radius)
    ids = [r.id for r in gt.regions]

    # Starts stand where the robot can reach the rest of the flat: the free cell nearest to
    # the room's centre inside the room and in the largest connected piece of the inflated
    # ground-truth free space (a room centre can lie in a pocket behind furniture); preferably
    # also in that piece with START_CLEARANCE to spare (a pocket behind a bed that a gap
    # exactly as wide as the robot joins to the room is no place to start from).
    def main_piece(free: np.ndarray) -> np.ndarray:
        pieces, n = ndimage.label(free, structure=np.ones((3, 3)))
        return pieces == (int(np.argmax(np.bincount(pieces.ravel())[1:])) + 1) if n else free

    main = main_piece(inflated.free)
    roomy = main & main_piece(occ.inflated(planner.config.robot_radius + START_CLEARANCE).free)
    h, w = main.shape
    ys, xs = np.mgrid[0:h, 0:w]
    centres = inflated.cell_to_world(np.stack([xs.ravel(), ys.ravel()], axis=1))
    cell_region = gt.regions.region_of(centres).reshape(h, w)
    starts = {}
    for rid in ids:
        cand = np.flatnonzero((roomy & (cell_region == rid)).ravel())
        if len(cand) == 0:
            cand = np.flatnonzero((main & (cell_region == rid)).ravel())
        if len(cand) == 0:
            failures.append(f"room {rid}: no free cell reachable from the rest of the flat")
            continue
        c = _room_centre(gt.regions, rid)
        k = cand[int(np.argmin(np.linalg.norm(centres[cand] - c, axis=1)))]
        starts[rid] = centres[k]
    free = inflated.free
    piece_of = _door_components(gt)
    ok, ratios, n = 0, [], 0
    for a in ids:
        if a not in starts:
            continue
        dist = None
        for b in ids:
            if a == b or (not ordered and b < a):
                continue
            if piece_of.get(a) != piece_of.get(b):
                continue  # no door path between them in the ground truth
            n += 1
            if b not in match:
                failures.append(f"plan {a}->{b}: room {b} has no region vertex")
                continue
            start = starts[a]
            try:
                res = planner.plan((float(start[0]), float(start[1]), planner.z), match[b])
            except PlanningError as exc:
                failures.append(f"plan {a}->{b}: {exc.reason}: {exc}")
                continue
            end = (
                np.array(res.waypoints[-1].as_tuple()[:2])
                if res.waypoints
                else np.array(res.goal_position[:2])
            )
            if int(gt.regions.region_of(end[None])[0]) != b:
                failures.append(
                    f"plan {a}->{b}: ends at {np.round(end, 2).tolist()}, outside the room"
                )
                continue
            if dist is None:
                sc = inflated.world_to_cell(start[None])[0]
                dist = grid_distances(free, (int(sc[1]), int(sc[0])), inflated.resolution)
            ec = inflated.world_to_cell(end[None])[0]
            shortest = float(dist[ec[1], ec[0]]) if inflated.inside(ec[None])[0] else float("inf")
            if not np.isfinite(shortest):
                # the plan ends on a cell the finer GT grid calls blocked: use the nearest free one
                q = inflated.nearest_free(end, 0.3)
                if q is not None:
                    qc = inflated.world_to_cell(q[None])[0]
                    shortest = float(dist[qc[1], qc[0]])
            ok += 1
            if np.isfinite(shortest) and shortest > 0:
                ratios.append(res.length / shortest)
                if res.length / shortest > 1.2:
                    failures.append(
                        f"plan {a}->{b}: length {res.length:.2f} m vs shortest {shortest:.2f} m"
                    )
    return (ok / n if n else 1.0), ratios, n
