"""Entrance vertices between region vertices: where two regions meet on free space shrunk by
a robot radius (nearby boundary pieces of one pair merge; each piece wide enough is an entrance
connecting exactly those two regions), where the camera's path crosses from one region into
another, and moved into the doorways of the region layout."""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
from scipy import ndimage

from topofield.scan.occupancy import FREE, OccupancyGrid
from topofield.scan.regions import RegionLayout
from topofield.topomap.config import MapConfig
from topofield.topomap.free_space import FreeSpaceLabels, _disk
from topofield.topomap.schema import TopoMap, Vertex

__all__ = [
    "EntranceCandidate",
    "add_entrance_vertices",
    "doorway_entrances",
    "find_entrances",
    "trajectory_entrances",
]


@dataclass
class EntranceCandidate:
    """A boundary piece between two region vertices."""

    regions: tuple[int, int]
    """The two region vertex ids (ascending)."""
    lo: np.ndarray
    """(2,) world x-y lower corner of the boundary cells, metres."""
    hi: np.ndarray
    """(2,) upper corner."""
    crossings: int
    """Number of adjacent cell pairs (one cell in each region) in the piece."""
    source: str = "labels"
    """Where it was found: ``labels`` (two region vertices' cells meet), ``path`` (the camera
    walked across), ``doorway`` (a gap in the wall two rooms' polygons share)."""


def find_entrances(labels: FreeSpaceLabels, config: MapConfig) -> list[EntranceCandidate]:
    """Boundary pieces between region vertices on free space shrunk by the robot radius."""
    if labels.vertex_of_cell is None:
        raise ValueError("assign region vertices before searching entrances")
    res = labels.resolution
    vid = labels.vertex_of_cell.copy()
    if config.entrance_robot_radius > 0:
        walk = labels.free & ~ndimage.binary_dilation(
            ~labels.free, structure=_disk(int(np.ceil(config.entrance_robot_radius / res)))
        )
        vid[~walk] = -1
    pairs: dict[tuple[int, int], list[np.ndarray]] = {}
    # horizontal and vertical neighbours (4-adjacency)
    for a, b, ca, cb in (
        (vid[:, :-1], vid[:, 1:], (0, 0), (0, 1)),
        (vid[:-1, :], vid[1:, :], (0, 0), (1, 0)),
    ):
        touch = (a >= 0) & (b >= 0) & (a != b)
        ys, xs = np.nonzero(touch)
        if len(ys) == 0:
            continue
        va, vb = a[ys, xs], b[ys, xs]
        lo_id, hi_id = np.minimum(va, vb), np.maximum(va, vb)
        for key in set(zip(lo_id.tolist(), hi_id.tolist(), strict=True)):
            sel = (lo_id == key[0]) & (hi_id == key[1])
            cells = np.concatenate(
                [
                    np.stack([ys[sel] + ca[0], xs[sel] + ca[1]], axis=1),
                    np.stack([ys[sel] + cb[0], xs[sel] + cb[1]], axis=1),
                ]
            )
            pairs.setdefault(key, []).append(cells)
    out: list[EntranceCandidate] = []
    min_cross = max(1, int(np.ceil(config.min_entrance_width / res - 1e-9)))
    merge = _disk(max(1, round(config.entrance_merge_distance / res / 2)))
    for key in sorted(pairs):
        cells = np.concatenate(pairs[key])
        mask = np.zeros(labels.shape, dtype=bool)
        mask[cells[:, 0], cells[:, 1]] = True
        grown = ndimage.binary_dilation(mask, structure=merge)
        comp, n = ndimage.label(grown, structure=np.ones((3, 3)))
        for k in range(1, n + 1):
            piece = mask & (comp == k)
            iy, ix = np.nonzero(piece)
            # crossings ~ cells on one side of the boundary ~ half the piece's cells
            crossings = int(np.ceil(len(iy) / 2))
            if crossings < min_cross:
                continue
            xy = labels.cell_centers(iy, ix)
            lo, hi = xy.min(axis=0) - res / 2, xy.max(axis=0) + res / 2
            # the passage was shrunk by the robot radius on both sides: give it back along it
            along = int(np.argmax(hi - lo))
            lo[along] -= config.entrance_robot_radius
            hi[along] += config.entrance_robot_radius
            out.append(EntranceCandidate(regions=key, lo=lo, hi=hi, crossings=crossings))
    return out


def add_entrance_vertices(
    topomap: TopoMap, candidates: list[EntranceCandidate], floor_z: float, config: MapConfig
) -> list[Vertex]:
    """One entrance vertex per candidate (box: the boundary cells, floor to door height)."""
    out = []
    for c in candidates:
        a, b = (topomap.vertex(r) for r in c.regions)
        v = Vertex(
            id=topomap.new_vertex_id(),
            node_type="entrance",
            class_name="entrance",
            caption=f"Entrance connecting {a.display_name} and {b.display_name}.",
            bbox_center=(0.0, 0.0, 0.0),
            bbox_extent=(0.0, 0.0, 0.0),
            regions=list(c.regions),
            observations=c.crossings,
            confidence=1.0,
        )
        v.set_box(
            np.array([c.lo[0], c.lo[1], floor_z]),
            np.array([c.hi[0], c.hi[1], floor_z + config.entrance_height]),
        )
        topomap.add_vertex(v)
        out.append(v)
    return out


def _segment_cells(a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    """(K, 2) world points every ``step`` metres from ``a`` to ``b`` (both included)."""
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
    return cast(np.ndarray, a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :])


def trajectory_entrances(
    labels: FreeSpaceLabels,
    occupancy: OccupancyGrid,
    walls: np.ndarray,
    camera_xy: np.ndarray,
    existing: list[EntranceCandidate],
    config: MapConfig,
    door_width: float = 0.9,
) -> tuple[list[EntranceCandidate], int]:
    """Entrances where the camera's path crosses from one region vertex into another.

    Frames are taken in order; between the last frame in region A and the next in region B
    (frames over no region vertex — an unseen doorway floor — are skipped, at most
    ``config.trajectory_max_gap`` metres of path) the straight segments of the path are the
    crossing. A crossing through a wall cell (``walls``: occupied cells under no object, on the
    occupancy grid) is refused: the camera passes through doors, not walls, so such a
    segment is a gap in the poses. A crossing within ``config.trajectory_entrance_distance``
    of an entrance of the same pair confirms it; otherwise a new entrance is placed where the
    path leaves A, ``door_width`` wide across the direction of travel (narrowed to the free
    and unobserved cells between walls there).

    Args:
        camera_xy: (F, 2) world x-y of the camera in time order, metres.
        existing: the entrances found from occupancy.

    Returns:
        (new entrance candidates, crossings refused because they pass through a wall).
    """
    if labels.vertex_of_cell is None:
        raise ValueError("assign region vertices before searching entrances")
    xy = np.asarray(camera_xy, dtype=np.float64).reshape(-1, 2)
    if len(xy) < 2:
        return [], 0
    vid = labels.vertex_at(xy)
    step = occupancy.resolution / 2
    seen: list[EntranceCandidate] = list(existing)
    out: list[EntranceCandidate] = []
    refused = 0

    def through_wall(pts: np.ndarray) -> bool:
        c = occupancy.world_to_cell(pts)
        ok = occupancy.inside(c)
        return bool(walls[c[ok, 1], c[ok, 0]].any())

    last = -1
    for k in range(len(xy)):
        if vid[k] < 0:
            continue
        if last >= 0 and vid[k] != vid[last]:
            path = xy[last : k + 1]
            length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
            if length <= config.trajectory_max_gap:
                pts = np.concatenate(
                    [_segment_cells(path[q], path[q + 1], step) for q in range(len(path) - 1)]
                )
                if through_wall(pts):
                    refused += 1
                else:
                    pair = (int(min(vid[last], vid[k])), int(max(vid[last], vid[k])))
                    pv = labels.vertex_at(pts)
                    # the crossing: from where the path leaves region A to where it enters B
                    off_a = np.flatnonzero(pv != vid[last])
                    leave = int(off_a[0]) if len(off_a) else 0
                    in_b = np.flatnonzero((pv == vid[k]) & (np.arange(len(pv)) >= leave))
                    enter = int(in_b[0]) if len(in_b) else len(pv) - 1
                    mid = pts[(leave + enter) // 2]
                    near = [
                        c
                        for c in seen
                        if c.regions == pair
                        and np.linalg.norm((c.lo + c.hi) / 2 - mid)
                        <= config.trajectory_entrance_distance
                    ]
                    if not near:
                        d = pts[min(leave + 1, len(pts) - 1)] - pts[max(leave - 1, 0)]
                        if np.linalg.norm(d) < 1e-9:
                            d = path[-1] - path[0]
                        d = d / max(float(np.linalg.norm(d)), 1e-9)
                        cand = _crossing_box(mid, d, occupancy, walls, door_width, pair)
                        out.append(cand)
                        seen.append(cand)
        last = k
    return out, refused


def _crossing_box(
    mid: np.ndarray,
    direction: np.ndarray,
    occupancy: OccupancyGrid,
    walls: np.ndarray,
    door_width: float,
    pair: tuple[int, int],
) -> EntranceCandidate:
    """An entrance box at a crossing: across the (axis-snapped) direction of travel, as wide as
    the open cells between walls there (at most ``door_width`` either side of the path)."""
    along = 0 if abs(direction[0]) >= abs(direction[1]) else 1  # axis of travel
    across = 1 - along
    res = occupancy.resolution
    half = [0.0, 0.0]
    for s, sign in enumerate((-1.0, 1.0)):
        t = 0.0
        while t < door_width:
            p = mid.copy()
            p[across] += sign * (t + res)
            c = occupancy.world_to_cell(p[None])[0]
            if not occupancy.inside(c[None])[0] or walls[c[1], c[0]]:
                break
            t += res
        half[s] = t
    lo, hi = mid.copy(), mid.copy()
    lo[across] -= max(half[0], res)
    hi[across] += max(half[1], res)
    lo[along] -= res
    hi[along] += res
    return EntranceCandidate(regions=pair, lo=lo, hi=hi, crossings=1, source="path")


def doorway_entrances(
    candidates: list[EntranceCandidate],
    topomap: TopoMap,
    layout: RegionLayout,
    occupancy: OccupancyGrid,
    walls: np.ndarray,
    config: MapConfig,
) -> tuple[list[EntranceCandidate], int]:
    """Each entrance moved into its doorway (issue 25): the piece of free cells on the boundary
    that its two rooms' polygons share (a door is a gap in the wall between two rooms), the
    nearest within ``config.doorway_reach``; an entrance whose rooms share no such gap stays
    where the field's labels met, unless both region vertices are rooms of the layout and the
    entrance came from their cells meeting (not from the camera's path): those rooms' cells met
    only where a wall went unseen. Two entrances of one pair moved into one doorway are one; a
    doorway no entrance came near (a door seen only in passing) gets one. Two region vertices
    of one room (pieces of one polygon) have no doorway between them.

    Args:
        candidates: the entrances found (from the labels and the camera's path).
        layout: the region layout the scene was built with; its rooms are the region vertices'
            (by ``layout_id``, else by label: the polygon holding the vertex's box centre when
            several share it).
        walls: (H, W) bool wall cells on the occupancy grid (no doorway holds one).

    Returns:
        (the entrances, how many moved or added).
    """
    if not len(layout) or len(topomap.regions()) < 2:
        return candidates, 0
    h, w = occupancy.shape
    res = occupancy.resolution
    iy, ix = np.mgrid[0:h, 0:w]
    centres = occupancy.cell_to_world(np.stack([ix.ravel(), iy.ravel()], axis=1))
    rid = layout.region_of(centres).reshape(h, w)
    passable = (occupancy.cells == FREE) & ~walls  # seen open: an unseen wall is no door
    min_cells = max(1, int(np.ceil(config.min_entrance_width / res - 1e-9)))
    gaps: dict[tuple[int, int], list[tuple[np.ndarray, np.ndarray]]] = {}

    def rooms_of(vertex_id: int) -> list[int]:
        v = topomap.vertex(vertex_id)
        if v.layout_id is not None:  # the vertex is a room of the layout
            return [v.layout_id] if v.layout_id in layout.ids else []
        same = [r.id for r in layout.regions if r.label == v.class_name]
        inside = layout.region_of(np.asarray(v.bbox_center[:2], dtype=np.float64)[None])[0]
        return [int(inside)] if inside in same else same

    def doorways(pair: tuple[int, int]) -> list[tuple[np.ndarray, np.ndarray]]:
        if pair in gaps:
            return gaps[pair]
        ra, rb = rooms_of(pair[0]), rooms_of(pair[1])
        if set(ra) & set(rb) or not ra or not rb:  # two pieces of one room: no wall between
            gaps[pair] = []
            return []
        a, b = np.isin(rid, ra), np.isin(rid, rb)
        edge = np.zeros((h, w), dtype=bool)
        for m, n in ((a, b), (b, a)):  # cells of one room 4-adjacent to the other's
            edge[:, :-1] |= m[:, :-1] & n[:, 1:]
            edge[:, 1:] |= m[:, 1:] & n[:, :-1]
            edge[:-1, :] |= m[:-1, :] & n[1:, :]
            edge[1:, :] |= m[1:, :] & n[:-1, :]
        gap = edge & passable
        comp, k = ndimage.label(
            ndimage.binary_closing(gap, np.ones((3, 3))) & edge, np.ones((3, 3))
        )
        out = []
        for c in range(1, k + 1):
            cy, cx = np.nonzero(comp == c)
            if max(np.ptp(cy), np.ptp(cx)) + 1 < min_cells:
                continue
            xy = occupancy.cell_to_world(np.stack([cx, cy], axis=1))
            out.append((xy.min(axis=0) - res / 2, xy.max(axis=0) + res / 2))
        gaps[pair] = out
        return out

    out: list[EntranceCandidate] = []
    taken: set[tuple[tuple[int, int], int]] = set()
    moved = 0
    for c in candidates:
        mid = (c.lo + c.hi) / 2
        ways = doorways(c.regions)
        if not ways:
            rooms = [topomap.vertex(r).layout_id for r in c.regions]
            if c.source == "labels" and None not in rooms and rooms[0] != rooms[1]:
                # two rooms of the layout whose polygons share no open gap: their free cells
                # met only where a wall was not seen (the camera never walked across there)
                continue
            out.append(c)
            continue
        d = [float(np.linalg.norm(np.clip(mid, lo, hi) - mid)) for lo, hi in ways]
        k = int(np.argmin(d))
        if d[k] > config.doorway_reach:
            out.append(c)
            continue
        if (c.regions, k) in taken:
            continue  # a second entrance of this doorway
        taken.add((c.regions, k))
        lo, hi = ways[k][0].copy(), ways[k][1].copy()
        across = int(np.argmin(hi - lo))  # the wall's thickness: a door is a passage through it
        lo[across] -= config.entrance_robot_radius
        hi[across] += config.entrance_robot_radius
        moved += int(d[k] > 0 or not np.allclose(mid, (lo + hi) / 2, atol=res))
        out.append(EntranceCandidate(c.regions, lo, hi, c.crossings, c.source))
    # a doorway no entrance came near (a door seen only in passing): an entrance of its own
    regions = [v.id for v in topomap.regions()]
    for i, va in enumerate(regions):
        for vb in regions[i + 1 :]:
            pair = (min(va, vb), max(va, vb))
            for k, (lo, hi) in enumerate(doorways(pair)):
                if (pair, k) in taken:
                    continue
                lo, hi = lo.copy(), hi.copy()
                across = int(np.argmin(hi - lo))
                lo[across] -= config.entrance_robot_radius
                hi[across] += config.entrance_robot_radius
                out.append(EntranceCandidate(pair, lo, hi, 1, "doorway"))
                taken.add((pair, k))
                moved += 1
    return out, moved
