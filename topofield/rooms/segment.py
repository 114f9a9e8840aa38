"""Rooms from geometry: a region layout proposed from the occupancy grid alone.

The distance-transform / watershed family of room segmentation (the survey of the ROS
``ipa_room_segmentation`` package, Bormann et al. 2016; HOV-SG segments floors into rooms the
same way): walls and furniture at robot height are obstacles, and doors are the narrow passages
between free-space basins.

0. Doorways are closed (:func:`wall_line_cuts`, wall-line evidence): where two collinear runs
   of wall end in thin jambs facing each other across at most ``max_opening`` of unwalled
   cells (a door, a double door, the stubs either side of an open-plan opening), a virtual
   wall joins them. A door wider than ``door_width`` holds the cores of both rooms, so without
   this two rooms behind a double door (two bedrooms of one type included) became one; a
   corner, a T-junction or a block's end (an L-shaped room) is thicker than
   ``jamb_thickness`` across the line and never a jamb. Gaps in a wall line narrower than any
   door (``narrow_gap``; a wall seen in pieces, or unseen behind a wardrobe against it) are
   closed as wall, not as doorways: a room parted from its neighbour by a weakly seen wall
   stays a room (issue 25: a cluttered room too narrow for a core was flooded from its
   neighbour's through such a gap). A line is ``line_tolerance`` wide, so a wall whose faces
   were seen in neighbouring cells along it is one line.
1. Free space (unknown counts as blocked); specks smaller than ``min_room_area`` are dropped.
2. The Euclidean distance of every free cell to the nearest blocked one. Cells farther than
   half the widest door (``door_width / 2``) are room *cores*: a door is too narrow to hold one,
   so the cores of two rooms joined by a door are apart. Cores smaller than ``min_core_area``
   (a nook behind furniture) are dropped.
3. The cores flood the free space as markers of a watershed on the negated distance
   (``scipy.ndimage.watershed_ift``): basins meet on the distance's ridges of lowest clearance,
   i.e. in the doors.
4. Rooms too small (``min_room_area``) merge into the neighbour they touch most; two rooms that
   touch along more than ``max_door_width`` of free space are one room (a wide opening no
   wall line bounds is not a door); a small room cut off by a doorway merges across it. A free component without a core (a narrow corridor) is a room of its own when large
   enough.
5. A room the camera only looked into from its door is a wedge of seen floor: the rooms grow
   (breadth first, stopped by walls, unseen wall cores and doorway cuts) over the unseen cells
   enclosed between seen ones along a row or a column (:func:`enclosed_unseen`).
6. Every blocked cell of the apartment's footprint (walls, furniture; holes filled) goes to the
   room of its nearest free cell, so walls split at their middle and a room's polygon reaches
   the wall centreline, like a drawn layout. Each room's outline is traced along cell edges and
   simplified (Ramer-Douglas-Peucker, ``simplify`` metres).

The output is an ordinary :class:`~topofield.scan.regions.RegionLayout` labelled ``room 1..N``
(names come later: :mod:`topofield.rooms.naming`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from topofield.errors import InputError
from topofield.floors import FloorLayout, find_floors
from topofield.scan.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from topofield.scan.regions import Region, RegionLayout
from topofield.scan.scan import Scan

__all__ = [
    "RoomSegmentation",
    "SegmentConfig",
    "mask_outline",
    "propose_layout",
    "propose_storeys",
    "segment_rooms",
    "doorway_cuts",
    "enclosed_unseen",
    "structure_grid",
    "structure_grid_from_scan",
    "wall_line_cuts",
]

_FOUR = ndimage.generate_binary_structure(2, 1)
_EIGHT = ndimage.generate_binary_structure(2, 2)


@dataclass
class SegmentConfig:
    """How rooms are cut out of the occupancy grid."""

    door_width: float = 1.1
    """Widest passage that still separates two rooms, metres (doors are 0.8-1.0 m). Cores are
    the cells farther than half of it from any obstacle."""
    max_door_width: float = 1.6
    """Two rooms touching along more free space than this (metres, the longest straight run of
    their boundary) are merged: the opening is too wide for a door."""
    min_core_area: float = 0.5
    """Smallest core that seeds a room, square metres."""
    min_room_area: float = 2.0
    """Smallest room, square metres; smaller ones merge into a neighbour."""
    close_gaps: float = 0.3
    """Unseen gaps narrower than this (metres) in what the scan saw are closed before the
    apartment's footprint (everything enclosed by what was seen) is taken."""
    max_opening: float = 3.6
    """Widest gap in a wall line that is closed as a doorway, metres: two collinear wall pieces
    whose ends face each other across at most this much unwalled space (door jambs, the stubs
    either side of an open-plan opening) are joined by a virtual wall before the rooms are cut
    (0: off)."""
    jamb_thickness: float = 0.3
    """Thickest wall end that counts as a jamb, metres (across the wall line; thicker ends are
    where a wall meets another one or a block: corners, T-junctions, L-shaped rooms)."""
    min_wall_run: float = 0.15
    """Shortest piece of wall along its line that may bound a doorway, metres (a wall's own
    thickness seen end-on is shorter)."""
    narrow_gap: float = 0.5
    """Gaps in a wall line narrower than this (metres) are closed whatever their ends look
    like: no door is so narrow (a bathroom's is 0.6 m or more), so it is wall the camera did
    not see (behind a wardrobe standing against it, or seen only below ``wall_band``), and
    without it a cluttered room leaked into its neighbour (issue 25; 0: off)."""
    line_tolerance: float = 0.05
    """How far apart across a wall line (metres) two pieces of wall may lie and still be one
    line: a wall's face falls into one cell or its neighbour along its length."""
    wall_break: float = 0.1
    """Breaks along a wall line at most this long (metres) are wall seen in pieces: the runs
    either side are one run (a stub of wall seen in fragments still bounds its opening)."""
    simplify: float = 0.04
    """Tolerance of the outline simplification, metres: under half a wall's thickness (0.1 m
    walls), so a polygon's edge stays inside the wall it follows and the points on each face
    keep their own room (0.08 cut one wall face in ten into the next room, issue 25)."""
    resolution: float = 0.05
    """Cell size of the structure grid built from a scan (metres)."""
    wall_band: tuple[float, float] = (1.0, 2.0)
    """Heights above the floor (metres) whose points are structure: walls and tall furniture,
    not beds, tables or sofas (below) nor the wall above a door (above)."""
    z_range: tuple[float, float] | None = None
    """The z range of every proposed region (floor, ceiling), metres; None: unbounded."""

    def __post_init__(self) -> None:
        if not self.door_width > 0 or not self.max_door_width >= self.door_width:
            raise ValueError("need 0 < door_width <= max_door_width")
        if self.min_core_area < 0 or self.min_room_area < 0 or self.simplify < 0:
            raise ValueError("areas and the simplification tolerance must be >= 0")
        if self.max_opening < 0 or self.jamb_thickness <= 0 or self.min_wall_run <= 0:
            raise ValueError("need max_opening >= 0, jamb_thickness > 0 and min_wall_run > 0")
        if self.narrow_gap < 0 or self.line_tolerance < 0 or self.wall_break < 0:
            raise ValueError("need narrow_gap, line_tolerance and wall_break >= 0")


@dataclass
class RoomSegmentation:
    """The proposed rooms, on the occupancy grid's cells."""

    layout: RegionLayout
    """One region per room, ids 0..N-1, labels ``room 1..N``."""
    rooms: np.ndarray
    """(H, W) int64 room index (the region id) per cell of the footprint, -1 elsewhere."""
    free_rooms: np.ndarray
    """(H, W) int64 room index of the free cells only, -1 elsewhere."""
    doors: list[tuple[int, int, tuple[float, float]]] = field(default_factory=list)
    """Where two rooms meet in free space: (room a, room b, world (x, y) of the middle)."""
    grid: OccupancyGrid | None = None
    """The grid the rooms were cut from."""


def segment_rooms(
    occupancy: OccupancyGrid, config: SegmentConfig | None = None
) -> RoomSegmentation:
    """Propose one region per room of ``occupancy`` (see the module docstring).

    Raises:
        InputError: the grid has no free space big enough for a room.
    """
    cfg = config or SegmentConfig()
    res = float(occupancy.resolution)
    cell_area = res * res
    wall = occupancy.cells == OCCUPIED
    seen = occupancy.cells != UNKNOWN
    gap = max(1, round(cfg.close_gaps / res))
    footprint = ndimage.binary_fill_holes(
        ndimage.binary_closing(np.pad(seen, gap), structure=_disk(gap))
    )[gap:-gap, gap:-gap]
    cuts, hidden_wall = wall_line_cuts(wall, res, cfg, unseen=~seen)
    wall = wall | hidden_wall
    free = _clean_free(footprint & ~wall & ~cuts, max(1, round(cfg.min_room_area / cell_area)))
    if not free.any():
        raise InputError(
            f"no free space of at least {cfg.min_room_area} m² in the occupancy grid: "
            "cannot propose rooms (is the floor visible in the depth?)"
        )
    dist = ndimage.distance_transform_edt(free) * res  # metres to the nearest blocked cell
    cores, n_cores = ndimage.label(dist > cfg.door_width / 2, structure=_EIGHT)
    if n_cores:
        sizes = ndimage.sum_labels(np.ones_like(cores), cores, index=np.arange(1, n_cores + 1))
        keep = np.flatnonzero(sizes * cell_area >= cfg.min_core_area) + 1
        lut = np.zeros(n_cores + 1, np.int64)
        lut[keep] = np.arange(1, len(keep) + 1)
        cores, n_cores = lut[cores], len(keep)
    # free components that hold no core (narrow corridors): their own seed
    comps, n_comps = ndimage.label(free, structure=_EIGHT)
    with_core = np.unique(comps[cores > 0])
    for c in range(1, n_comps + 1):
        if c not in with_core:
            n_cores += 1
            cores[comps == c] = n_cores
    rooms = _watershed(dist, cores, free)
    rooms = _merge(rooms, free, cfg, res, cuts)
    # step 5: rooms reach into what the scan saw only from their door (unseen, but enclosed)
    # (only over cells outside the footprint: the unseen inside of a wall or of a wardrobe,
    # enclosed by what was seen, is no passage into a room; it goes to its nearest room below)
    hidden = enclosed_unseen(seen) & ~footprint
    solid = wall | (ndimage.binary_closing(wall, structure=_EIGHT) & ~seen)
    grown = _grow(rooms, hidden & ~solid & ~cuts)
    full = _spread(rooms, footprint & _near(free, max(1, int(np.ceil(0.2 / res)))))
    # the seen walls went to the rooms that saw them (step 6); the hidden floor after them
    full = np.where((full < 0) & hidden, grown, full)
    layout_regions: list[Region] = []
    for k in range(int(rooms.max()) + 1):
        poly = mask_outline(full == k, occupancy.origin, res, cfg.simplify)
        if poly is None:
            continue
        zr = cfg.z_range or (None, None)
        layout_regions.append(
            Region(len(layout_regions), f"room {len(layout_regions) + 1}", poly, zr[0], zr[1])
        )
    if not layout_regions:
        raise InputError("no room could be outlined in the occupancy grid")
    layout = RegionLayout(layout_regions)
    doors = _doors(rooms, occupancy) + _cut_doors(rooms, cuts, occupancy)
    return RoomSegmentation(layout, full, rooms, doors, occupancy)


def structure_grid(
    points: np.ndarray,
    resolution: float = 0.05,
    band: tuple[float, float] = (1.0, 2.0),
    floor_z: float | None = None,
    min_hits: int = 2,
) -> OccupancyGrid:
    """A grid of the building's structure from world points (back-projected depth).

    OCCUPIED where at least ``min_hits`` points lie ``band`` metres above the floor (walls and
    the tallest furniture; beds, tables and sofas stay below it, so the gaps between them do not
    look like doors), FREE where anything else was seen, UNKNOWN where nothing was. The floor
    is the 2nd percentile of z unless given.
    """
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        raise InputError("no points to build a structure grid from (no valid depth)")
    fz = float(np.percentile(pts[:, 2], 2)) if floor_z is None else float(floor_z)
    lo = pts[:, :2].min(axis=0) - 2 * resolution
    hi = pts[:, :2].max(axis=0) + 2 * resolution
    w, h = (np.ceil((hi - lo) / resolution).astype(int) + 1).tolist()
    cxy = np.floor((pts[:, :2] - lo) / resolution).astype(np.int64)
    flat = cxy[:, 1] * w + cxy[:, 0]
    z = pts[:, 2] - fz
    in_band = (z > band[0]) & (z < band[1])
    hits = np.bincount(flat[in_band], minlength=w * h).reshape(h, w)
    seen = np.bincount(flat, minlength=w * h).reshape(h, w) > 0
    cells = np.full((h, w), UNKNOWN, dtype=np.uint8)
    cells[seen] = FREE
    cells[hits >= min_hits] = OCCUPIED
    return OccupancyGrid(cells, resolution, (float(lo[0]), float(lo[1])))


def structure_grid_from_scan(
    scan: Scan,
    frames: list[int] | None = None,
    resolution: float = 0.05,
    stride: int = 2,
    band: tuple[float, float] = (1.0, 2.0),
) -> OccupancyGrid:
    """:func:`structure_grid` of the back-projected depth of ``frames`` (default: all)."""
    pts = []
    for frame in scan.frames(range(len(scan)) if frames is None else frames):
        p, valid, _ = frame.points(stride, *scan.depth_range)
        pts.append(p[valid])
    if not pts:
        raise InputError(f"scan {scan.name} has no frames to propose rooms from")
    return structure_grid(np.concatenate(pts), resolution, band)


def propose_layout(
    scan: Scan, frames: list[int] | None = None, config: SegmentConfig | None = None
) -> RoomSegmentation:
    """Rooms of ``scan`` from its depth alone (:func:`structure_grid_from_scan` +
    :func:`segment_rooms`), each region spanning the scan's floor to ceiling; a scan of several
    storeys (:func:`topofield.floors.find_floors`) is proposed storey by storey
    (:func:`propose_storeys`)."""
    cfg = config or SegmentConfig()
    if cfg.z_range is None:
        floors = find_floors(scan)
        if len(floors.floors) > 1:
            return propose_storeys(scan, floors, frames, cfg)
    grid = structure_grid_from_scan(scan, frames, cfg.resolution, band=cfg.wall_band)
    if cfg.z_range is None:
        b = scan.bounds(stride=8, frame_step=max(1, len(scan) // 40))
        cfg = dataclasses.replace(cfg, z_range=(float(b.lo[2]), float(b.hi[2])))
    return segment_rooms(grid, cfg)


def propose_storeys(
    scan: Scan,
    floors: FloorLayout,
    frames: list[int] | None = None,
    config: SegmentConfig | None = None,
    stride: int = 2,
) -> RoomSegmentation:
    """Rooms of a scan of several storeys, each storey on its own (issue 27): the structure grid
    of the points in its height band seen from the frames whose camera stands on it, its floor
    at the storey's floor height, and its rooms bounded to its band (``z_min`` / ``z_max``). The
    regions are numbered across the storeys bottom up ("room 1".. continuing); the doors join
    rooms of one storey; ``rooms``, ``free_rooms`` and ``grid`` are the lowest storey's.

    Raises:
        InputError: a storey has no room (no free space of a room's size seen on it).
    """
    cfg = config or SegmentConfig()
    frames = list(range(len(scan))) if frames is None else [int(i) for i in frames]
    storey = floors.floor_of(scan.poses[frames, :3, 3]) if frames else np.zeros(0, np.int64)
    regions: list[Region] = []
    doors: list[tuple[int, int, tuple[float, float]]] = []
    first: RoomSegmentation | None = None
    for f in floors.floors:
        own = [i for i, k in zip(frames, storey.tolist(), strict=True) if k == f.index]
        pts = []
        for frame in scan.frames(own):
            q, valid, _ = frame.points(stride, *scan.depth_range)
            q = q[valid]
            pts.append(q[(q[:, 2] >= f.z_min) & (q[:, 2] < f.z_max)])
        if not pts or not sum(len(q) for q in pts):
            raise InputError(
                f"storey {f.index + 1} of scan {scan.name} has no depth to propose rooms from"
            )
        grid = structure_grid(np.concatenate(pts), cfg.resolution, cfg.wall_band, f.floor_z)
        # a flight rises through its storeys' wall band: its footprint is part of the room it
        # stands in (a hallway), not a wall that parts it
        for st in floors.stairs:
            if f.index in st.floors:
                lo = grid.world_to_cell(np.asarray([st.xy_min]))[0]
                hi = grid.world_to_cell(np.asarray([st.xy_max]))[0]
                h, w = grid.shape
                x0, x1 = max(0, int(lo[0])), min(w, int(hi[0]) + 1)
                y0, y1 = max(0, int(lo[1])), min(h, int(hi[1]) + 1)
                grid.cells[y0:y1, x0:x1] = FREE
        try:
            seg = segment_rooms(grid, dataclasses.replace(cfg, z_range=(f.z_min, f.z_max)))
        except InputError as exc:
            raise InputError(f"storey {f.index + 1}: {exc}") from exc
        first = first or seg
        base = len(regions)
        for r in seg.layout.regions:
            regions.append(dataclasses.replace(r, id=base + r.id, label=f"room {base + r.id + 1}"))
        doors += [(a + base, b + base, xy) for a, b, xy in seg.doors]
    assert first is not None  # a floor layout has at least one storey
    return RoomSegmentation(RegionLayout(regions), first.rooms, first.free_rooms, doors, first.grid)


# --- steps ----------------------------------------------------------------------------------


def _clean_free(free: np.ndarray, min_cells: int) -> np.ndarray:
    """Free space without one-cell specks and without components smaller than ``min_cells``."""
    free = ndimage.binary_opening(free, structure=_FOUR)
    comps, n = ndimage.label(free, structure=_EIGHT)
    if n == 0:
        return free
    sizes = np.bincount(comps.ravel(), minlength=n + 1)
    big = sizes >= min_cells
    big[0] = False
    return np.asarray(big[comps], dtype=bool)


def _watershed(dist: np.ndarray, cores: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Flood ``free`` from the core markers, highest clearance first (a priority-flood
    watershed on the negated distance): (H, W) room index, -1 outside the free space."""
    import heapq

    h, w = free.shape
    out = np.where(cores > 0, cores - 1, -1).astype(np.int64)
    out[~free] = -1
    flat_out = out.ravel()
    flat_free = free.ravel()
    flat_dist = dist.ravel()
    heap: list[tuple[float, int]] = []
    seeds = np.flatnonzero(flat_out >= 0)
    # start from the seeds' boundary cells only (their inner cells are labelled already)
    for i in seeds.tolist():
        heap.append((-float(flat_dist[i]), i))
    heapq.heapify(heap)
    while heap:
        _, i = heapq.heappop(heap)
        y, x = divmod(i, w)
        lab = flat_out[i]
        for j, ok in (
            (i - 1, x > 0),
            (i + 1, x < w - 1),
            (i - w, y > 0),
            (i + w, y < h - 1),
        ):
            if ok and flat_free[j] and flat_out[j] < 0:
                flat_out[j] = lab
                heapq.heappush(heap, (-float(flat_dist[j]), j))
    return _compact(out)


def _compact(rooms: np.ndarray) -> np.ndarray:
    """Room indices renumbered 0..N-1 in order of first appearance (row-major), -1 kept."""
    ids = np.unique(rooms[rooms >= 0])
    lut = np.full(int(rooms.max(initial=-1)) + 2, -1, np.int64)
    lut[ids + 1] = np.arange(len(ids))
    return np.asarray(lut[rooms + 1], dtype=np.int64)


def _contacts(rooms: np.ndarray) -> dict[tuple[int, int], int]:
    """Pairs of rooms whose free cells touch (4-neighbours) -> number of touching cell pairs."""
    out: dict[tuple[int, int], int] = {}
    for a, b in (
        (rooms[:, :-1], rooms[:, 1:]),
        (rooms[:-1, :], rooms[1:, :]),
    ):
        m = (a >= 0) & (b >= 0) & (a != b)
        if not m.any():
            continue
        lo, hi = np.minimum(a[m], b[m]), np.maximum(a[m], b[m])
        pairs, counts = np.unique(np.stack([lo, hi], axis=1), axis=0, return_counts=True)
        for (i, j), c in zip(pairs.tolist(), counts.tolist(), strict=True):
            out[(i, j)] = out.get((i, j), 0) + c
    return out


def _merge(
    rooms: np.ndarray,
    free: np.ndarray,
    cfg: SegmentConfig,
    res: float,
    cuts: np.ndarray | None = None,
) -> np.ndarray:
    """Merge rooms joined by a wide opening, then rooms too small (into the neighbour they
    touch most, across a doorway cut too), until nothing changes."""
    rooms = rooms.copy()
    for _ in range(256):
        n = int(rooms.max()) + 1
        if n <= 1:
            break
        areas = np.bincount(rooms[rooms >= 0], minlength=n) * res * res
        contacts = _contacts(rooms)
        wide = [(c, p) for p, c in contacts.items() if c * res > cfg.max_door_width]
        if wide:
            _, (i, j) = max(wide)
            rooms[rooms == j] = i
            rooms = _compact(rooms)
            continue
        small = int(np.argmin(areas))
        if areas[small] >= cfg.min_room_area:
            break
        across = contacts
        if cuts is not None and cuts.any():
            across = _contacts(_spread(rooms, (rooms >= 0) | cuts))
        touching = [(c, p) for p, c in across.items() if small in p]
        if not touching:
            if n > 1 and areas[small] < cfg.min_room_area:
                rooms[rooms == small] = -1  # an isolated speck: not a room
                rooms = _compact(rooms)
                continue
            break
        _, (i, j) = max(touching)
        other = j if i == small else i
        rooms[rooms == small] = other
        rooms = _compact(rooms)
    return rooms


def enclosed_unseen(seen: np.ndarray) -> np.ndarray:
    """Unseen cells that lie between seen cells along their row or along their column: (H, W)
    bool.

    A room the camera only looked into from its door is seen as a wedge; the rest of it lies
    behind walls the camera never saw from inside, so closing the seen cells does not enclose
    it. Taking the cells enclosed along a row or a column (one half of the rectilinear convex
    hull, Ottmann, Soisalon-Soininen & Wood 1984) brings it back while the space outside an
    L-shaped footprint (open along both of its rows and columns) stays out.
    """
    seen = np.asarray(seen, dtype=bool)
    inside = np.zeros_like(seen)
    for axis in (0, 1):
        before = np.maximum.accumulate(seen, axis=axis)
        after = np.flip(np.maximum.accumulate(np.flip(seen, axis=axis), axis=axis), axis=axis)
        inside |= before & after
    return np.asarray(inside & ~seen, dtype=bool)


def _grow(rooms: np.ndarray, passable: np.ndarray) -> np.ndarray:
    """``rooms`` flooded (4-neighbours, breadth first) over the unlabelled ``passable`` cells
    they reach: a geodesic spread that walls and doorway cuts stop."""
    out = rooms.copy()
    todo = passable & (out < 0)
    h, w = out.shape
    while True:
        new = out.copy()
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            src = np.full_like(out, -1)
            src[max(dy, 0) : h + min(dy, 0), max(dx, 0) : w + min(dx, 0)] = out[
                max(-dy, 0) : h + min(-dy, 0), max(-dx, 0) : w + min(-dx, 0)
            ]
            take = todo & (new < 0) & (src >= 0)
            new[take] = src[take]
        if np.array_equal(new, out):
            return out
        out = new


def _disk(r: int) -> np.ndarray:
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return np.asarray((xx**2 + yy**2) <= r * r, dtype=bool)


def _near(mask: np.ndarray, cells: int) -> np.ndarray:
    return np.asarray(ndimage.binary_dilation(mask, structure=_EIGHT, iterations=cells), bool)


def _spread(rooms: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Every footprint cell takes the room of its nearest free cell."""
    _, idx = ndimage.distance_transform_edt(rooms < 0, return_indices=True)
    out = np.asarray(rooms[idx[0], idx[1]], dtype=np.int64)
    out[~footprint] = -1
    return out


def _doors(
    rooms: np.ndarray, occupancy: OccupancyGrid
) -> list[tuple[int, int, tuple[float, float]]]:
    """The middle of every piece of free-space boundary between two rooms."""
    out = []
    for (i, j), _ in sorted(_contacts(rooms).items()):
        a = rooms == i
        b = ndimage.binary_dilation(rooms == j, structure=_FOUR)
        touch = a & b
        lab, n = ndimage.label(ndimage.binary_dilation(touch, structure=_EIGHT, iterations=2))
        for k in range(1, n + 1):
            ys, xs = np.nonzero(touch & (lab == k))
            if len(xs) == 0:
                continue
            xy = occupancy.cell_to_world(np.array([[xs.mean(), ys.mean()]]))[0]
            out.append((i, j, (float(xy[0]), float(xy[1]))))
    return out


def _cut_doors(
    rooms: np.ndarray, cuts: np.ndarray, occupancy: OccupancyGrid
) -> list[tuple[int, int, tuple[float, float]]]:
    """The middle of every doorway cut with a different room on either side."""
    out: list[tuple[int, int, tuple[float, float]]] = []
    if not cuts.any():
        return out
    lab, n = ndimage.label(cuts, structure=_EIGHT)
    for k in range(1, n + 1):
        piece = lab == k
        ring = ndimage.binary_dilation(piece, structure=_EIGHT, iterations=2) & (rooms >= 0)
        ids, counts = np.unique(rooms[ring], return_counts=True)
        if len(ids) < 2:
            continue
        a, b = sorted(ids[np.argsort(counts)[::-1][:2]].tolist())
        ys, xs = np.nonzero(piece)
        xy = occupancy.cell_to_world(np.array([[xs.mean(), ys.mean()]]))[0]
        out.append((int(a), int(b), (float(xy[0]), float(xy[1]))))
    return out


def doorway_cuts(
    wall: np.ndarray,
    resolution: float,
    config: SegmentConfig,
    unseen: np.ndarray | None = None,
) -> np.ndarray:
    """Virtual walls across the doorways of wall lines: (H, W) bool, True on the cells that
    close a doorway (:func:`wall_line_cuts`, its first half)."""
    return wall_line_cuts(wall, resolution, config, unseen)[0]


def wall_line_cuts(
    wall: np.ndarray,
    resolution: float,
    config: SegmentConfig,
    unseen: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The gaps of wall lines, closed: ``(doorways, hidden walls)``, two (H, W) bool masks of
    the cells that close them.

    Wall-line evidence, as floor-plan room segmentation uses it (doors as gaps between
    collinear wall segments: Bormann et al. 2016, section II; the door hypotheses of Ambrus
    et al. 2017 and of Kakuma et al. 2016). Along every row and column of the grid, runs of
    wall of at least ``min_wall_run`` (longer than they are thick unless they meet a wall across
    them: a wall crossing the line, seen end-on, is no run along it) are taken in order:

    - two runs whose ends face each other across at most ``max_opening`` of unwalled cells
      (free or unseen) are jambs of one opening when each end is thin across the line (at
      most ``jamb_thickness`` for at least half of ``min_wall_run``, or for one cell as thick
      as a wall: the end of a wall or a stub beside a corner or a T-junction, not a corner, a
      T-junction, the side of a block or a stray cell): the gap is a *doorway*. A stub one
      cell beyond a wall seen on its inner face only (shorter than ``min_wall_run``) bounds
      a doorway where it faces a wall, a run as long as ``door_width`` in the same column;
    - a gap narrower than ``narrow_gap`` is a *hidden wall* whatever its ends: no door is so
      narrow, so it is wall the camera did not see (behind a wardrobe standing against it, or
      seen only below the band of heights), and breaks of at most ``wall_break`` inside a
      run are hidden wall too.

    ``unseen`` cells between two wall cells (a wall's inside, seen from both faces) count as
    wall here. A line is ``line_tolerance`` wide across (a wall's face falls into one cell or
    its neighbour along its length); each cut lies in the columns of the wall it joins, so it
    is as thick as that wall. Only axis-aligned lines of the grid are searched.
    """
    doorways = np.zeros_like(wall, dtype=bool)
    hidden = np.zeros_like(wall, dtype=bool)
    if config.max_opening <= 0 or not wall.any():
        return doorways, hidden
    closed = wall
    if unseen is not None:
        closed = wall | (ndimage.binary_closing(wall, structure=_EIGHT) & unseen)
    max_gap = int(np.floor(config.max_opening / resolution + 1e-9))
    min_run = max(2, int(np.ceil(config.min_wall_run / resolution - 1e-9)))
    max_thick = max(1, int(np.floor(config.jamb_thickness / resolution + 1e-9)))
    narrow = int(np.ceil(config.narrow_gap / resolution - 1e-9))
    tol = int(np.floor(config.line_tolerance / resolution + 1e-9))
    bridge = int(np.floor(config.wall_break / resolution + 1e-9))
    door_run = int(np.ceil(config.door_width / resolution - 1e-9))
    min_jamb = max(2, -(-min_run // 2))  # half of min_run: a stub beside a corner
    for transposed, grid in ((False, closed), (True, closed.T)):
        door = np.zeros_like(grid, dtype=bool)
        wall_cut = np.zeros_like(grid, dtype=bool)
        # lines run along axis 0; the line at column x holds the wall of columns x +- tol
        band = ndimage.maximum_filter1d(grid, size=2 * tol + 1, axis=1)
        # thickness across the line of the wall at a band cell (its thickest column there)
        thick = ndimage.maximum_filter1d(_run_lengths(grid, axis=1), size=2 * tol + 1, axis=1)
        for x in range(grid.shape[1]):
            line = band[:, x]
            if line.sum() < 2 * min_run:
                continue
            edges = np.flatnonzero(np.diff(np.concatenate([[0], line.astype(np.int8), [0]])))
            starts, ends = _bridged(edges[0::2], edges[1::2] - 1, bridge)  # inclusive ends
            own = grid[:, x]  # this column's own wall
            across = thick[:, x]
            for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
                mine = a + np.flatnonzero(own[a : b + 1])
                if len(mine) > 1:  # the breaks between this column's pieces of the run
                    wall_cut[mine[0] : mine[-1] + 1, x] = True
            for k in range(len(starts) - 1):
                s1, e1, s2, e2 = int(starts[k]), int(ends[k]), int(starts[k + 1]), int(ends[k + 1])
                gap = s2 - e1 - 1
                if gap > max_gap or not (own[e1] or own[s2]):
                    continue  # too wide, or the wall line passes beside this column
                is_door = gap >= narrow
                # a stub beside a corner may be one cell long where it faces a wall (a run as
                # long as the widest door, in this very column: not a piece of furniture)
                wall_run = door_run if own[e1] and own[s2] else len(line) + 1
                if not (
                    _along(across, s1, e1, min_run, max_thick, is_door and e2 - s2 >= wall_run)
                    and _along(across, s2, e2, min_run, max_thick, is_door and e1 - s1 >= wall_run)
                ):
                    continue
                if is_door and not (
                    _is_jamb(line, across, e1, s1, max_thick, min_jamb)
                    and _is_jamb(line, across, s2, e2, max_thick, min_jamb)
                ):
                    continue  # a doorway wants jambs either side
                # from this column's own wall either side (the band's ends may lie beyond)
                mine1 = np.flatnonzero(own[s1 : e1 + 1])
                mine2 = np.flatnonzero(own[s2 : e2 + 1])
                lo = s1 + int(mine1[-1]) + 1 if len(mine1) else e1 + 1
                hi = s2 + int(mine2[0]) if len(mine2) else s2
                (door if is_door else wall_cut)[lo:hi, x] = True
        doorways |= door.T if transposed else door
        hidden |= wall_cut.T if transposed else wall_cut
    hidden &= ~closed
    return np.asarray(doorways & ~closed & ~hidden, dtype=bool), np.asarray(hidden, dtype=bool)


def _along(
    thick: np.ndarray, start: int, end: int, min_run: int, max_thick: int, stub: bool
) -> bool:
    """Whether the run ``start..end`` (inclusive) of a line is wall along it: at least
    ``min_run`` long and longer than it is thick across (``thick``) unless it meets a wall
    across it, or, with ``stub``, any run that meets a wall across it (a stub beside a
    corner, which may be one cell beyond a wall seen on its inner face only; whether its end
    is a jamb is for :func:`_is_jamb`). A wall crossing the line, seen end-on, is not."""
    n = end - start + 1
    across = thick[start : end + 1]
    meets = bool((across > max_thick).any())
    return (n >= min_run and (n > int(across.max()) or meets)) or (stub and meets)


def _is_jamb(
    col: np.ndarray, thick: np.ndarray, end: int, other: int, max_thick: int, min_jamb: int
) -> bool:
    """Whether the end ``end`` of the run ``end..other`` of a line is a jamb: its wall is thin
    across (``thick`` at most ``max_thick``) for ``min_jamb`` cells along the line, or for one
    cell as thick as a wall (two cells) across it, a stub beside a T-junction. A corner or a
    wall seen end-on is thick at once; a stray cell beside a wall is one cell either way."""
    step = -1 if other < end else 1
    seg = np.arange(end, other + step, step)
    on = col[seg]
    fat = np.flatnonzero(on & (thick[seg] > max_thick))
    thin = int(on[: int(fat[0]) if len(fat) else len(seg)].sum())
    return thin >= min_jamb or (thin >= 1 and int(thick[end]) >= 2)


def _bridged(starts: np.ndarray, ends: np.ndarray, bridge: int) -> tuple[np.ndarray, np.ndarray]:
    """Runs (inclusive ``starts``/``ends``) with the breaks of at most ``bridge`` cells between
    them closed: one run each."""
    if bridge <= 0 or len(starts) < 2:
        return starts, ends
    keep = (starts[1:] - ends[:-1] - 1) > bridge  # the breaks that stay
    return starts[np.concatenate([[True], keep])], ends[np.concatenate([keep, [True]])]


def _run_lengths(mask: np.ndarray, axis: int) -> np.ndarray:
    """Length (cells) of the run of True along ``axis`` that each cell belongs to (0 off it)."""
    m = mask if axis == 1 else mask.T
    out = np.zeros(m.shape, np.int64)
    for r in range(m.shape[0]):
        row = m[r]
        if not row.any():
            continue
        edges = np.flatnonzero(np.diff(np.concatenate([[0], row.astype(np.int8), [0]])))
        for a, b in zip(edges[0::2].tolist(), edges[1::2].tolist(), strict=True):
            out[r, a:b] = b - a
    return out if axis == 1 else out.T


# --- outlines -------------------------------------------------------------------------------


def mask_outline(
    mask: np.ndarray, origin: tuple[float, float], resolution: float, simplify: float = 0.0
) -> np.ndarray | None:
    """The outer outline of the largest piece of ``mask`` as a (K, 2) world polygon (holes
    filled), traced along cell edges and simplified to ``simplify`` metres; None when empty."""
    comps, n = ndimage.label(mask, structure=_FOUR)
    if n == 0:
        return None
    sizes = np.bincount(comps.ravel(), minlength=n + 1)
    sizes[0] = 0
    piece = ndimage.binary_fill_holes(comps == int(np.argmax(sizes)))
    loop = _trace(piece)
    if len(loop) < 3:
        return None
    pts = np.asarray(origin) + np.asarray(loop, dtype=np.float64) * resolution
    if simplify > 0:
        pts = _rdp_closed(pts, simplify)
    return pts if len(pts) >= 3 else None


def _trace(mask: np.ndarray) -> list[tuple[int, int]]:
    """Corner points (x, y) of the outer boundary of one 4-connected, hole-free piece, walked
    counter-clockwise along cell edges; collinear corners dropped."""
    m = np.pad(mask, 1)
    inside = m[1:-1, 1:-1]
    h, w = inside.shape
    nxt: dict[tuple[int, int], list[tuple[int, int]]] = {}

    def add(sel: np.ndarray, d0: tuple[int, int], d1: tuple[int, int]) -> None:
        ys, xs = np.nonzero(sel)
        for x, y in zip(xs.tolist(), ys.tolist(), strict=True):
            nxt.setdefault((x + d0[0], y + d0[1]), []).append((x + d1[0], y + d1[1]))

    add(inside & ~m[:-2, 1:-1], (0, 0), (1, 0))  # below free: bottom edge, east
    add(inside & ~m[1:-1, 2:], (1, 0), (1, 1))  # right free: right edge, north
    add(inside & ~m[2:, 1:-1], (1, 1), (0, 1))  # above free: top edge, west
    add(inside & ~m[1:-1, :-2], (0, 1), (0, 0))  # left free: left edge, south
    if not nxt:
        return []
    start = min(nxt)
    loop = [start]
    prev_dir = (1, 0)
    cur = start
    for _ in range(4 * (h + 2) * (w + 2)):
        options = nxt.get(cur)
        if not options:
            break
        if len(options) > 1:  # a pinch: take the left-most turn to stay on this piece
            options.sort(key=lambda p: _turn(prev_dir, (p[0] - cur[0], p[1] - cur[1])))
        step = options.pop(0)
        prev_dir = (step[0] - cur[0], step[1] - cur[1])
        cur = step
        if cur == start:
            break
        loop.append(cur)
    return _drop_collinear(loop)


def _turn(a: tuple[int, int], b: tuple[int, int]) -> int:
    """0 left, 1 straight, 2 right, 3 back for unit steps a then b."""
    cross = a[0] * b[1] - a[1] * b[0]
    dot = a[0] * b[0] + a[1] * b[1]
    return 0 if cross > 0 else 1 if dot > 0 else 2 if cross < 0 else 3


def _drop_collinear(loop: list[tuple[int, int]]) -> list[tuple[int, int]]:
    out = []
    n = len(loop)
    for i in range(n):
        a, b, c = loop[i - 1], loop[i], loop[(i + 1) % n]
        if (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]) != 0:
            out.append(b)
    return out


def _rdp(pts: np.ndarray, tol: float) -> np.ndarray:
    if len(pts) < 3:
        return pts
    a, b = pts[0], pts[-1]
    ab = b - a
    norm = float(np.hypot(*ab))
    rel = pts - a
    d = (
        np.abs(ab[0] * rel[:, 1] - ab[1] * rel[:, 0]) / norm
        if norm > 0
        else np.hypot(rel[:, 0], rel[:, 1])
    )
    k = int(np.argmax(d))
    if d[k] <= tol:
        return np.stack([a, b])
    return np.concatenate([_rdp(pts[: k + 1], tol)[:-1], _rdp(pts[k:], tol)])


def _rdp_closed(pts: np.ndarray, tol: float) -> np.ndarray:
    """Ramer-Douglas-Peucker on a closed polygon: split at the two farthest-apart vertices."""
    if len(pts) <= 4:
        return pts
    i = 0
    j = int(np.argmax(np.hypot(*(pts - pts[0]).T)))
    first = _rdp(pts[i : j + 1], tol)
    second = _rdp(np.concatenate([pts[j:], pts[:1]]), tol)
    return np.concatenate([first[:-1], second[:-1]])
