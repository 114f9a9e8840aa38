"""Region and entrance vertices from free space labelled by the field.

1. Sample the free space of the occupancy grid on a regular grid (just above the floor, see
   :attr:`~topofield.topomap.config.MapConfig.sample_height`) and ask the field (a
   :class:`~topofield.topomap.config.RegionOracle`) for each sample's region (paper:
   "averagely sample k points ... and infer their related regions").
2. Smooth the labels with a majority filter and split every label into connected pieces of
   walkable space (two bedrooms share a label but not a floor); drop small pieces (noise).
   The cores of the pieces (their cells deep inside) regrow through free space, so that every
   free cell belongs to the region whose core reaches it first; same-label pieces whose cells
   then touch are one room. Each region's box is the extent of its cells that agree with its
   label, floor to ceiling.
3. Shrink the free space by a robot radius; where cells of two region vertices touch there,
   the touching cells form boundary pieces; nearby pieces of the same pair merge; each piece
   wide enough is an entrance vertex connecting exactly those two regions.

Grid cell ``[iy, ix]`` of a :class:`FreeSpaceLabels` covers world
``origin + ([ix, ix+1), [iy, iy+1)) * resolution`` (x east, y north), like
:class:`~topofield.scan.occupancy.OccupancyGrid`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from topofield.scan.occupancy import FREE, OCCUPIED, OccupancyGrid
from topofield.scan.regions import RegionLayout
from topofield.topomap.config import MapConfig, RegionOracle, oracle_labels
from topofield.topomap.schema import TopoMap, Vertex

__all__ = [
    "FreeSpaceLabels",
    "RegionPiece",
    "add_entrance_vertices",
    "add_region_vertices",
    "doorway_entrances",
    "extend_region_boxes",
    "find_entrances",
    "find_region_pieces",
    "grow_regions",
    "label_hidden_cells",
    "label_free_space",
    "refine_region_boxes",
    "same_room_pairs",
    "trajectory_entrances",
    "wall_cells",
]

_FOUR = ndimage.generate_binary_structure(2, 1)


def _disk(radius_cells: int) -> np.ndarray:
    r = max(0, int(radius_cells))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx**2 + yy**2) <= r * r


@dataclass
class FreeSpaceLabels:
    """Free space sampled on a grid and labelled by the field."""

    origin: tuple[float, float]
    """World (x, y) of the lower corner of cell [0, 0], metres."""
    resolution: float
    """Cell size, metres."""
    free: np.ndarray
    """(H, W) bool: the sample at the cell centre is free space."""
    labels: np.ndarray
    """(H, W) int64 index into ``region_labels`` after smoothing, -1 = not free or unsure."""
    raw_labels: np.ndarray
    """(H, W) int64 labels as the field gave them (before smoothing)."""
    region_labels: list[str]
    """The oracle's vocabulary."""
    sample_z: float
    """World z at which the samples were taken."""
    vertex_of_cell: np.ndarray | None = None
    """(H, W) int64 region vertex id of each cell, -1 = none (set by :func:`add_region_vertices`)."""

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.free.shape[0]), int(self.free.shape[1]))

    def cell_centers(self, iy: np.ndarray, ix: np.ndarray) -> np.ndarray:
        """(N, 2) world x, y of cells given by row / column index arrays."""
        return np.stack(
            [
                self.origin[0] + (np.asarray(ix) + 0.5) * self.resolution,
                self.origin[1] + (np.asarray(iy) + 0.5) * self.resolution,
            ],
            axis=1,
        )

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) world x, y -> (N, 2) int (ix, iy), possibly outside the grid."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))[:, :2]
        return np.floor((xy - np.asarray(self.origin)) / self.resolution).astype(np.int64)

    def extent_mask(self, vertex_id: int, label_index: int) -> np.ndarray:
        """(H, W) bool: the cells that span a region vertex's box — its cells whose label
        agrees with it or is unsure (cells the growth took across a door or from a wrongly
        labelled patch belong to it but do not stretch its box)."""
        if self.vertex_of_cell is None:
            raise ValueError("region vertices have not been assigned yet")
        mine = self.vertex_of_cell == vertex_id
        agree = mine & ((self.labels == label_index) | (self.labels < 0))
        return agree if agree.any() else mine

    def vertex_at(self, xy: np.ndarray) -> np.ndarray:
        """(N,) region vertex id of the cell holding each world point, -1 outside / none."""
        if self.vertex_of_cell is None:
            raise ValueError("region vertices have not been assigned yet")
        c = self.cell_of(xy)
        h, w = self.shape
        ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
        out = np.full(len(c), -1, dtype=np.int64)
        out[ok] = self.vertex_of_cell[c[ok, 1], c[ok, 0]]
        return out


def label_free_space(
    occupancy: OccupancyGrid, oracle: RegionOracle, floor_z: float, config: MapConfig
) -> FreeSpaceLabels:
    """Sample the free space every ``config.region_resolution`` metres at
    ``floor_z + config.sample_height`` and label each sample with the oracle."""
    res = float(config.region_resolution)
    h_occ, w_occ = occupancy.shape
    width_m, height_m = w_occ * occupancy.resolution, h_occ * occupancy.resolution
    w, h = max(1, int(np.ceil(width_m / res))), max(1, int(np.ceil(height_m / res)))
    origin = occupancy.origin
    iy, ix = np.mgrid[0:h, 0:w]
    xy = np.stack(
        [origin[0] + (ix.ravel() + 0.5) * res, origin[1] + (iy.ravel() + 0.5) * res], axis=1
    )
    free = occupancy.is_free(xy).reshape(h, w)
    z = float(floor_z + config.sample_height)
    raw = np.full((h, w), -1, dtype=np.int64)
    fy, fx = np.nonzero(free)
    if len(fy):
        pts = np.column_stack([xy.reshape(h, w, 2)[fy, fx], np.full(len(fy), z)])
        raw[fy, fx] = oracle_labels(oracle, pts, config.min_label_margin)
    labels = _majority(raw, free, len(oracle.region_labels), config.label_smoothing / res)
    return FreeSpaceLabels(origin, res, free, labels, raw, list(oracle.region_labels), z)


def _majority(raw: np.ndarray, free: np.ndarray, n_labels: int, window_cells: float) -> np.ndarray:
    """Majority filter over labelled free cells (non-free and unsure cells do not vote)."""
    k = round(window_cells)
    if k < 2 or n_labels < 2:
        return raw.copy()
    k = k | 1  # odd
    votes = np.stack(
        [
            ndimage.uniform_filter((raw == i).astype(np.float32), size=k, mode="constant")
            for i in range(n_labels)
        ]
    )
    best = np.argmax(votes, axis=0)
    has = votes.max(axis=0) > 1e-6
    out = np.where(free & has, best, -1).astype(np.int64)
    return out


@dataclass
class RegionPiece:
    """A connected piece of walkable space with one label: a region vertex to be."""

    label_index: int
    """Index into the vocabulary."""
    mask: np.ndarray
    """(H, W) bool cells of the piece."""
    area: float
    """Square metres."""
    split_from: int | None = None
    """Index of the piece this one was cut from where its open space narrows (a door between
    two rooms of one label), or None."""


def find_region_pieces(labels: FreeSpaceLabels, config: MapConfig) -> list[RegionPiece]:
    """Connected pieces of each label (4-connected cells) that are large enough to be regions."""
    cell_area = labels.resolution**2
    pieces: list[RegionPiece] = []
    for li in range(len(labels.region_labels)):
        comp, n = ndimage.label(labels.labels == li, structure=_FOUR)
        if n == 0:
            continue
        sizes = np.bincount(comp.ravel(), minlength=n + 1)[1:] * cell_area
        largest = float(sizes.max())
        for k in np.argsort(-sizes, kind="stable"):
            area = float(sizes[k])
            if area < config.min_region_area or area < config.min_region_fraction * largest:
                continue
            pieces.append(RegionPiece(li, comp == (k + 1), area))
    return pieces


def grow_regions(seeds: np.ndarray, free: np.ndarray, max_steps: int = 1000) -> np.ndarray:
    """Grow labelled seed cells (ids >= 0, -1 elsewhere) through 4-connected free space until
    every reachable free cell holds the id of the seed that reaches it first (a geodesic
    Voronoi partition of the free space; ties go to the larger id)."""
    out = np.where(free, seeds, -1).astype(np.int64)
    for _ in range(max_steps):
        todo = free & (out < 0)
        if not todo.any():
            break
        nb = ndimage.maximum_filter(out, footprint=_FOUR, mode="constant", cval=-1)
        take = todo & (nb >= 0)
        if not take.any():
            break
        out[take] = nb[take]
    return out


def _touching_pairs(cells: np.ndarray) -> set[tuple[int, int]]:
    """Pairs of ids (>= 0) held by 4-adjacent cells."""
    out: set[tuple[int, int]] = set()
    for a, b in ((cells[:, :-1], cells[:, 1:]), (cells[:-1, :], cells[1:, :])):
        touch = (a >= 0) & (b >= 0) & (a != b)
        lo, hi = np.minimum(a[touch], b[touch]), np.maximum(a[touch], b[touch])
        out |= set(zip(lo.tolist(), hi.tolist(), strict=True))
    return out


def add_region_vertices(
    topomap: TopoMap,
    labels: FreeSpaceLabels,
    pieces: list[RegionPiece],
    floor_z: float,
    height: float,
    config: MapConfig,
    walls: np.ndarray | None = None,
) -> list[Vertex]:
    """Region vertices from the pieces.

    The cores of the pieces (their cells at least ``config.core_clearance`` inside the piece,
    or 60% of the piece's largest depth when it is narrow) grow through free space until every
    reachable free cell belongs to the core that reaches it first. Pieces of one label whose
    grown cells touch are one room (split by furniture or by wrong labels along a wall) and
    become one vertex; pieces of one label that only connect through other regions (two
    bedrooms off a hallway) stay apart. A vertex's box is the extent of its cells whose label
    agrees with it, padded; z from the floor up ``height``. Sets ``labels.vertex_of_cell``.

    With ``walls`` ((H, W) bool on the label grid: occupied cells under no object, see
    :func:`wall_cells`), the decision is by walls and doors instead (:func:`same_room_pairs`):
    pieces of one label that a sofa or unobserved floor separates are one room, and two rooms of
    one type joined by a door stay two.
    """
    res = labels.resolution
    pad = res / 2 if config.region_box_pad is None else float(config.region_box_pad)
    by_walls = walls is not None and config.same_room_opening > 0
    if by_walls:
        assert walls is not None
        pieces = _split_at_narrows(pieces, labels.free, walls, res, config)
    seeds = np.full(labels.shape, -1, dtype=np.int64)
    for k, piece in enumerate(pieces):
        # the piece's core: its cells deep inside it (far from walls, furniture and other
        # labels); labels the field gets wrong near walls and doors, and thin leaks through a
        # door, are not part of it; the growth below decides those cells
        depth = ndimage.distance_transform_edt(piece.mask) * res
        thr = min(config.core_clearance, 0.6 * float(depth.max()))
        seeds[piece.mask & (depth >= thr)] = k
    grown = grow_regions(seeds, labels.free)
    # union of same-label pieces whose grown cells touch
    group = list(range(len(pieces)))

    def find(i: int) -> int:
        while group[i] != i:
            group[i] = group[group[i]]
            i = group[i]
        return i

    if by_walls:
        merge = same_room_pairs(labels, pieces, grown, walls, config)
    else:
        merge = {
            (i, j)
            for i, j in _touching_pairs(grown)
            if pieces[i].label_index == pieces[j].label_index
        }
    for i, j in sorted(merge):
        group[find(i)] = find(j)
    roots = sorted(
        {find(i) for i in range(len(pieces))},
        key=lambda r: min(k for k in range(len(pieces)) if find(k) == r),
    )
    vertex_of_cell = np.full(labels.shape, -1, dtype=np.int64)
    out = []
    for root in roots:
        members = [k for k in range(len(pieces)) if find(k) == root]
        label_index = pieces[members[0]].label_index
        mask = np.isin(grown, members)
        raw = labels.raw_labels[mask]
        v = Vertex(
            id=topomap.new_vertex_id(),
            node_type="region",
            class_name=labels.region_labels[label_index],
            bbox_center=(0.0, 0.0, 0.0),
            bbox_extent=(0.0, 0.0, 0.0),
            observations=int(sum(pieces[k].mask.sum() for k in members)),
            confidence=float(np.mean(raw == label_index)) if raw.size else 0.0,
        )
        vertex_of_cell[mask] = v.id
        out.append((v, label_index))
    labels.vertex_of_cell = vertex_of_cell
    for v, label_index in out:
        iy, ix = np.nonzero(labels.extent_mask(v.id, label_index))
        xy = labels.cell_centers(iy, ix)
        v.set_box(
            np.array([*(xy.min(axis=0) - pad), floor_z]),
            np.array([*(xy.max(axis=0) + pad), floor_z + height]),
        )
        topomap.add_vertex(v)
    return [v for v, _ in out]


def wall_cells(
    occupancy: OccupancyGrid,
    labels: FreeSpaceLabels,
    object_boxes: list[tuple[np.ndarray, np.ndarray]],
    margin: float = 0.075,
    object_points: list[np.ndarray] | None = None,
    point_margin: float = 0.1,
    min_wall_cells: int = 4,
    min_wall_length: float = 1.05,
    door_gap: float = 1.5,
    face_boxes: list[tuple[np.ndarray, np.ndarray]] | None = None,
    face_margin: float = 0.3,
) -> tuple[np.ndarray, np.ndarray]:
    """Walls: occupied cells of the occupancy grid that no object box covers.

    Args:
        object_boxes: (lo (2+,), hi (2+,)) world x-y boxes of the objects found (furniture
            standing on the floor), grown by ``margin`` metres (robust boxes are a little
            smaller than the furniture's occupied cells).
        object_points: (N, 2+) world points of those objects: occupied cells within
            ``point_margin`` of one are the object's too (a sofa's end seen from the side, that
            its robust box, trimmed to the front it was mostly seen from, leaves out).
        min_wall_cells, min_wall_length, door_gap: stray pieces of the label grid's walls are
            furniture (the edge of a bed its mask left out, seen from a low camera), not walls:
            8-connected pieces of fewer than ``min_wall_cells`` cells, and pieces shorter than
            ``min_wall_length`` metres that are thicker than 0.35 m or have no other wall on
            their line within ``door_gap`` metres beyond their ends (a wall beside a door is a
            jamb: thin, and it lines up with the wall across the door).
        face_boxes, face_margin: a piece of wall cells that lies wholly within ``face_margin``
            metres of one object box (of ``object_boxes`` or ``face_boxes``: objects the
            camera saw only from above, a nightstand's top) is that object's side (the foot of
            a bed its mask left out), not a wall; a wall beside furniture runs on beyond it.

    Returns:
        ((H_occ, W_occ) bool on the occupancy grid, (H, W) bool on the label grid: a label cell
        is a wall when any occupancy cell in it is).
    """
    occ = occupancy.cells == OCCUPIED
    h, w = occupancy.shape
    if object_boxes:
        ys, xs = np.nonzero(occ)
        xy = occupancy.cell_to_world(np.stack([xs, ys], axis=1))
        under = np.zeros(len(xy), dtype=bool)
        for lo, hi in object_boxes:
            lo2, hi2 = np.asarray(lo)[:2] - margin, np.asarray(hi)[:2] + margin
            under |= np.all((xy >= lo2 - 1e-9) & (xy <= hi2 + 1e-9), axis=1)
        occ = occ.copy()
        occ[ys[under], xs[under]] = False
    pts = [np.asarray(p)[:, :2] for p in object_points or [] if len(p)]
    if pts:
        xy = np.concatenate(pts)
        c = occupancy.world_to_cell(xy)
        ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
        foot = np.zeros((h, w), dtype=bool)
        foot[c[ok, 1], c[ok, 0]] = True
        k = max(0, round(point_margin / occupancy.resolution))
        if k:
            foot = ndimage.binary_dilation(foot, structure=_disk(k))
        occ = occ & ~foot
    ys, xs = np.nonzero(occ)
    out = np.zeros(labels.shape, dtype=bool)
    if len(ys):
        c = labels.cell_of(occupancy.cell_to_world(np.stack([xs, ys], axis=1)))
        lh, lw = labels.shape
        ok = (c[:, 0] >= 0) & (c[:, 0] < lw) & (c[:, 1] >= 0) & (c[:, 1] < lh)
        out[c[ok, 1], c[ok, 0]] = True
    if out.any():
        out &= ~_stray_walls(out, labels.resolution, min_wall_cells, min_wall_length, door_gap)
    boxes = list(object_boxes) + list(face_boxes or [])
    if face_margin > 0 and out.any() and boxes:
        out &= ~_furniture_faces(out, labels, boxes, face_margin)
    return occ.reshape(h, w), out


def _stray_walls(
    walls: np.ndarray, res: float, min_cells: int, min_length: float, door_gap: float
) -> np.ndarray:
    """(H, W) bool: the cells of ``walls`` in stray pieces (see :func:`wall_cells`)."""
    comp, n = ndimage.label(walls, structure=np.ones((3, 3), dtype=bool))
    stray = np.bincount(comp.ravel(), minlength=n + 1) < min_cells
    g = round(door_gap / res)
    for k, sl in enumerate(ndimage.find_objects(comp), start=1):
        if sl is None or stray[k]:
            continue
        rows, cols = sl
        tall, wide = rows.stop - rows.start, cols.stop - cols.start
        if max(tall, wide) * res >= min_length:
            continue
        if min(tall, wide) * res > 0.35:  # a short fat blob: no wall, no jamb is that thick
            stray[k] = True
            continue
        other = walls & (comp != k)
        # a jamb: another wall on the piece's own line across a door-sized gap
        along_x = other[rows, max(0, cols.start - g) : cols.start].any() or bool(
            other[rows, cols.stop : cols.stop + g].any()
        )
        along_y = other[max(0, rows.start - g) : rows.start, cols].any() or bool(
            other[rows.stop : rows.stop + g, cols].any()
        )
        if not ((along_x and wide >= tall) or (along_y and tall >= wide)):
            stray[k] = True
    stray[0] = False
    return stray[comp]


def _furniture_faces(
    walls: np.ndarray,
    labels: FreeSpaceLabels,
    boxes: list[tuple[np.ndarray, np.ndarray]],
    margin: float,
) -> np.ndarray:
    """(H, W) bool: the cells of ``walls`` in 8-connected pieces that lie wholly within
    ``margin`` of one of the x-y ``boxes``."""
    comp, n = ndimage.label(walls, structure=np.ones((3, 3), dtype=bool))
    ys, xs = np.mgrid[0 : labels.shape[0], 0 : labels.shape[1]]
    xy = labels.cell_centers(ys.ravel(), xs.ravel()).reshape(*labels.shape, 2)
    face = np.zeros(n + 1, dtype=bool)
    for lo, hi in boxes:
        lo2, hi2 = np.asarray(lo)[:2] - margin, np.asarray(hi)[:2] + margin
        inside = np.all((xy >= lo2) & (xy <= hi2), axis=2)
        face |= np.bincount(comp[walls & ~inside], minlength=n + 1) == 0
    face[0] = False
    return face[comp]


def _split_at_narrows(
    pieces: list[RegionPiece], free: np.ndarray, walls: np.ndarray, res: float, config: MapConfig
) -> list[RegionPiece]:
    """Split each piece where the open space around it narrows: the open space is the piece's
    cells and every cell that is neither free nor a wall (furniture, unobserved floor); its
    deep cells are those farther than ``config.same_room_opening`` plus a cell from its border,
    and a door, also a double door, between two rooms of one label parts them. The open space
    is shared out to the deep parts by growth, and the piece with it: one piece per deep part
    that holds at least ``config.min_region_area / 4`` of its cells. :func:`same_room_pairs`
    joins those again that only furniture or unobserved floor parts."""
    out: list[RegionPiece] = []
    cell_area = res * res
    for parent, piece in enumerate(pieces):
        open_ = ~walls & (piece.mask | ~free)
        ys, xs = np.nonzero(piece.mask)
        box = np.zeros_like(open_)
        box[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1] = True
        open_ &= box
        depth = ndimage.distance_transform_edt(np.pad(open_, 1))[1:-1, 1:-1] * res
        comp, n = ndimage.label(depth > config.same_room_opening + res, structure=_FOUR)
        if n <= 1:
            out.append(piece)
            continue
        parts = grow_regions(np.where(comp > 0, comp, -1), open_)
        masks = [piece.mask & (parts == k) for k in range(1, n + 1)]
        keep = [m for m in masks if m.sum() * cell_area >= config.min_region_area / 4]
        if len(keep) <= 1:
            out.append(piece)
            continue
        # cells the growth did not reach (a pocket) go to the nearest kept part
        rest = piece.mask & ~np.any(keep, axis=0)
        if rest.any():
            seeds = np.full(piece.mask.shape, -1, dtype=np.int64)
            for k, m in enumerate(keep):
                seeds[m] = k
            grown = grow_regions(seeds, piece.mask)
            keep = [piece.mask & (grown == k) for k in range(len(keep))]
        for m in keep:
            out.append(RegionPiece(piece.label_index, m, float(m.sum() * cell_area), parent))
    return out


def _owners(owner: np.ndarray, share: float = 0.2) -> set[int]:
    """Component ids (> 0) holding at least ``share`` of the given cells."""
    ids, counts = np.unique(owner[owner > 0], return_counts=True)
    total = max(1, int(counts.sum()))
    return {int(k) for k, c in zip(ids, counts, strict=True) if c >= share * total}


def same_room_pairs(
    labels: FreeSpaceLabels,
    pieces: list[RegionPiece],
    grown: np.ndarray,
    walls: np.ndarray,
    config: MapConfig,
) -> set[tuple[int, int]]:
    """Pairs of same-label pieces (indices into ``pieces``) that are one room.

    The open space of a pair is every cell of the pair's joint box that is no wall and not
    held by another piece's grown cells (furniture and unobserved cells count as open). The
    pair is one room when a disk of radius ``config.same_room_opening`` can slide within that
    space from cells of one piece to cells of the other (nothing narrower than the disk
    separates them: a sofa or a table in the middle of a room); or when their grown cells
    touch and the joint space is too narrow for the disk anywhere (a hallway) or one of them is
    small (a patch of wrong labels along a wall) and they were not cut apart at a narrows (a
    bedroom seen only through its door is still a room). Two parts cut apart at a narrows are
    one room when the narrows is as wide as one of them (:func:`_arm_of`, an L's arm; a door
    is narrower than the rooms on both its sides).
    """
    res = labels.resolution
    r = max(1, round(config.same_room_opening / res))
    disk = _disk(r)
    touching = _touching_pairs(grown)
    small = 4.0  # m²: a piece this small beside a room is a labelling patch, not a room
    out: set[tuple[int, int]] = set()
    for i in range(len(pieces)):
        for j in range(i + 1, len(pieces)):
            if pieces[i].label_index != pieces[j].label_index:
                continue
            a, b = grown == i, grown == j
            ys, xs = np.nonzero(a | b)
            y0, y1 = ys.min(), ys.max() + 1
            x0, x1 = xs.min(), xs.max() + 1
            sub = (slice(y0, y1), slice(x0, x1))
            held = grown[sub]
            open_ = ~walls[sub] & ((held == i) | (held == j) | (held < 0))
            # the disk's centres: where a disk of radius r fits in the open space; two cells
            # are joined through a wide passage when the centres that reach them connect
            centres = ndimage.binary_erosion(
                np.pad(open_, r, constant_values=False), structure=disk
            )[r:-r, r:-r]
            opened = np.zeros_like(centres)
            if centres.any():
                comp, _ = ndimage.label(centres, structure=_FOUR)
                _, (iy, ix) = ndimage.distance_transform_edt(~centres, return_indices=True)
                reach = ndimage.binary_dilation(centres, structure=disk) & open_
                opened = reach
                owner = np.where(reach, comp[iy, ix], 0)
                # a piece sits in the components that own a fair share of its cells (cells the
                # growth took through a door reach into the other room's component)
                ca, cb = _owners(owner[a[sub] & reach]), _owners(owner[b[sub] & reach])
                if ca & cb:
                    out.add((i, j))
                    continue
            siblings = pieces[i].split_from is not None and (
                pieces[i].split_from == pieces[j].split_from
            )
            if siblings and _arm_of(a[sub], b[sub], open_, res, config.same_room_arm):
                out.add((i, j))
                continue
            if (i, j) in touching:
                narrow = not opened[a[sub]].any() or not opened[b[sub]].any()
                # two parts cut apart at a narrows (a door) are two rooms however little of
                # one was seen; only a patch that was never parted from its room is a patch
                tiny = not siblings and min(pieces[i].area, pieces[j].area) < small
                if narrow or tiny:
                    out.add((i, j))
    return out


def _arm_of(a: np.ndarray, b: np.ndarray, open_: np.ndarray, res: float, margin: float) -> bool:
    """Whether the narrows between the cells ``a`` and ``b`` in the open space ``open_`` is
    the width of one of them (an arm of an L-shaped room, as wide as where it joins the rest):
    the smaller of their largest clearances (distance to the nearest wall or other room's
    floor) is at most ``margin`` metres above the bottleneck's clearance, the deepest level at
    which they stay connected. A door is narrower than the rooms on both its sides."""
    if margin <= 0:
        return False
    depth = ndimage.distance_transform_edt(np.pad(open_, 1))[1:-1, 1:-1] * res
    da, db = a & open_, b & open_
    if not da.any() or not db.any():
        return False
    wide = min(float(depth[da].max()), float(depth[db].max()))
    neck = 0.0
    for t in np.arange(res, wide + 1e-9, res):
        m = depth >= t
        comp, _ = ndimage.label(m, structure=_FOUR)
        shared = np.intersect1d(comp[da & m], comp[db & m])
        if not (shared > 0).any():
            break
        neck = float(t)
    return wide <= neck + margin


def refine_region_boxes(
    topomap: TopoMap,
    labels: FreeSpaceLabels,
    config: MapConfig,
    members: dict[int, list[Vertex]] | None = None,
) -> None:
    """Trim protrusions from region boxes: a box becomes the extent of its cells after a
    morphological opening of radius ``config.extent_opening`` (wrong labels leaking through a
    door are narrow), grown again by the footprints of the region's objects (``members``:
    region id -> objects; default: their object-region edges), which restores furniture strips
    that the opening trimmed; never beyond the untrimmed box."""
    if labels.vertex_of_cell is None or config.extent_opening <= 0:
        return
    res = labels.resolution
    pad = res / 2 if config.region_box_pad is None else float(config.region_box_pad)
    r = max(1, round(config.extent_opening / res))
    for v in topomap.regions():
        mask = labels.extent_mask(v.id, labels.region_labels.index(v.class_name))
        opened = ndimage.binary_opening(mask, structure=_disk(r))
        if opened.sum() < 0.5 * mask.sum():
            continue
        iy, ix = np.nonzero(opened)
        xy = labels.cell_centers(iy, ix)
        lo0, hi0 = v.bbox_min, v.bbox_max
        lo = np.maximum(xy.min(axis=0) - pad, lo0[:2])
        hi = np.minimum(xy.max(axis=0) + pad, hi0[:2])
        # the region's objects belong to it: their footprints extend the box, also beyond the
        # free-space samples (a bed against the wall leaves no free floor beside it), by at
        # most ``object_extent_margin``
        margin = config.object_extent_margin
        objs = members.get(v.id, []) if members is not None else topomap.objects_in_region(v.id)
        for o in objs:
            c = np.asarray(o.bbox_center[:2])
            if np.all(c >= lo0[:2]) and np.all(c <= hi0[:2]):
                lo = np.minimum(lo, np.maximum(o.bbox_min[:2], lo0[:2] - margin))
                hi = np.maximum(hi, np.minimum(o.bbox_max[:2], hi0[:2] + margin))
        if np.all(hi > lo):
            v.set_box(np.array([*lo, lo0[2]]), np.array([*hi, hi0[2]]))


def label_hidden_cells(
    labels: FreeSpaceLabels, walls: np.ndarray, oracle: RegionOracle, config: MapConfig
) -> np.ndarray:
    """(H, W) int64 label index the field gives the hidden cells (neither free nor a wall:
    unobserved floor, furniture) within ``config.hidden_extension`` of a region vertex's cells,
    at the samples' height; -1 elsewhere and where the field is unsure."""
    out = np.full(labels.shape, -1, dtype=np.int64)
    if labels.vertex_of_cell is None or config.hidden_extension <= 0:
        return out
    hidden = ~labels.free & ~walls
    near = (
        ndimage.distance_transform_edt(labels.vertex_of_cell < 0) * labels.resolution
        <= config.hidden_extension
    )
    iy, ix = np.nonzero(hidden & near)
    if len(iy):
        xy = labels.cell_centers(iy, ix)
        pts = np.column_stack([xy, np.full(len(iy), labels.sample_z)])
        out[iy, ix] = oracle_labels(oracle, pts, config.min_label_margin)
    return out


def _box_cells(labels: FreeSpaceLabels, v: Vertex) -> np.ndarray:
    """(H, W) bool: the label cells whose centres lie in a vertex's x-y box."""
    res = labels.resolution
    h, w = labels.shape
    ox, oy = labels.origin
    ix0 = int(np.clip(np.ceil((v.bbox_min[0] - ox) / res - 0.5), 0, w))
    ix1 = int(np.clip(np.floor((v.bbox_max[0] - ox) / res - 0.5) + 1, 0, w))
    iy0 = int(np.clip(np.ceil((v.bbox_min[1] - oy) / res - 0.5), 0, h))
    iy1 = int(np.clip(np.floor((v.bbox_max[1] - oy) / res - 0.5) + 1, 0, h))
    out = np.zeros((h, w), dtype=bool)
    out[iy0:iy1, ix0:ix1] = True
    return out


def _wall_lines(
    labels: FreeSpaceLabels, v: Vertex, walls: np.ndarray, config: MapConfig
) -> np.ndarray:
    """(H, W) bool: the rows and columns beyond a region box's sides in which walls cover at
    least ``config.wall_line_share`` of the box's span, filled between their outermost wall
    cells there (a wall seen in pieces runs on between them; beyond its last piece it may end,
    as the face of an L-shaped room's corner block does)."""
    res = labels.resolution
    h, w = labels.shape
    ox, oy = labels.origin
    ix0 = int(np.clip(np.floor((v.bbox_min[0] - ox) / res + 1e-6), 0, w))
    ix1 = int(np.clip(np.ceil((v.bbox_max[0] - ox) / res - 1e-6), 0, w))
    iy0 = int(np.clip(np.floor((v.bbox_min[1] - oy) / res + 1e-6), 0, h))
    iy1 = int(np.clip(np.ceil((v.bbox_max[1] - oy) / res - 1e-6), 0, h))
    out = np.zeros((h, w), dtype=bool)
    if ix1 <= ix0 or iy1 <= iy0:
        return out
    span = walls[:, ix0:ix1]
    for iy in np.flatnonzero(span.mean(axis=1) >= config.wall_line_share):
        if not iy0 <= iy < iy1:
            xs = np.flatnonzero(span[iy])
            out[iy, ix0 + xs[0] : ix0 + xs[-1] + 1] = True
    span = walls[iy0:iy1, :]
    for ix in np.flatnonzero(span.mean(axis=0) >= config.wall_line_share):
        if not ix0 <= ix < ix1:
            ys = np.flatnonzero(span[:, ix])
            out[iy0 + ys[0] : iy0 + ys[-1] + 1, ix] = True
    return out


def _claim_hidden(
    labels: FreeSpaceLabels,
    regions: list[Vertex],
    hidden: np.ndarray,
    walls: np.ndarray,
    hidden_labels: np.ndarray,
    config: MapConfig,
) -> dict[int, np.ndarray]:
    """Region vertex id -> the hidden cells it claims: all regions grow at once, one cell a
    step, from their free cells through the hidden cells (``hidden``: neither free nor a wall)
    nearer to the region's box than to any other region's box (so never inside another's) and
    short of wall lines (:func:`_wall_lines`);
    a cell goes to the region that reaches it first, and the region keeps the cells it reached
    that the field labels as its own (the neighbour's unseen floor goes to the neighbour,
    also when the field's labels blur across an unseen wall)."""
    assert labels.vertex_of_cell is not None
    claimed = np.where(labels.free, labels.vertex_of_cell, -1)
    boxes = {v.id: _box_cells(labels, v) for v in regions}
    # distance of every cell to each box: a hidden cell nearer another region's box is not
    # this region's (two rooms of one type whose wall between them was not seen)
    dist = {k: ndimage.distance_transform_edt(~b) for k, b in boxes.items()}
    masks = {}
    for v in regions:
        if v.class_name in labels.region_labels:
            others = [d for k, d in dist.items() if k != v.id]
            nearest = dist[v.id] <= np.min(others, axis=0) if others else np.ones_like(hidden)
            masks[v.id] = hidden & ~_wall_lines(labels, v, walls, config) & nearest
    steps = max(1, round(config.hidden_extension / labels.resolution))
    out = {vid: np.zeros(labels.shape, dtype=bool) for vid in masks}
    front = {vid: claimed == vid for vid in masks}
    for _ in range(steps):
        step = {}
        counts = np.zeros(labels.shape, dtype=np.int64)
        for vid, mask in masks.items():
            if front[vid].any():
                step[vid] = ndimage.binary_dilation(front[vid], structure=_FOUR) & mask
                step[vid] &= claimed < 0
                counts += step[vid]
        grew = False
        for vid, new in step.items():
            new &= counts == 1  # a cell two regions reach in the same step goes to neither
            claimed[new] = vid
            out[vid] |= new
            front[vid] = new
            grew |= bool(new.any())
        if not grew:
            break
    for v in regions:
        if v.id in out:
            out[v.id] &= hidden_labels == labels.region_labels.index(v.class_name)
    return out


def extend_region_boxes(
    topomap: TopoMap,
    labels: FreeSpaceLabels,
    walls: np.ndarray,
    config: MapConfig,
    hidden_labels: np.ndarray | None = None,
) -> None:
    """Grow region boxes towards their rooms' walls across floor the camera never saw.

    A box covers the free floor that was observed; a low robot camera or a narrow handheld view
    leaves strips along the walls unseen (behind furniture, below the view).

    First, with ``hidden_labels`` (:func:`label_hidden_cells`), the box covers the hidden cells
    (neither free nor a wall) that the region claims (:func:`_claim_hidden`: reached first from
    its free cells, nearer its box than any other, short of wall lines, at most
    ``config.hidden_extension`` away, with the region's label), after an opening of radius
    ``config.extent_opening`` so that thin leaks do not count. Then, from each side of a box,
    every cell across it is followed outwards through cells that are unobserved, or
    furniture, or the region's own; the run ends on a wall cell (``walls``, on the label grid:
    occupied cells under no object, see :func:`wall_cells`), on another region vertex's observed free
    space, or after ``config.wall_extension`` metres. When at least
    ``config.wall_extension_share`` of the runs end on a wall, the side moves out by their
    median length, to the wall's face; otherwise it stays (an opening, another room, or no
    wall in sight). Never through a wall, never into another region's free space. Two rounds,
    so that a grown side widens the runs of the sides beside it.
    """
    if labels.vertex_of_cell is None:
        return
    res = labels.resolution
    h, w = labels.shape
    reach = max(1, round(config.wall_extension / res))
    vid = labels.vertex_of_cell
    ox, oy = labels.origin
    pad = res / 2 if config.region_box_pad is None else float(config.region_box_pad)
    regions = topomap.regions()
    hidden_of: dict[int, np.ndarray] = {}
    if hidden_labels is not None and config.hidden_extension > 0:
        hidden = ~labels.free & ~walls
        hidden_of = _claim_hidden(labels, regions, hidden, walls, hidden_labels, config)
    r_open = round(config.extent_opening / res)
    for v in regions:
        if v.id in hidden_of:
            added = hidden_of[v.id]
            if r_open > 0:
                added = ndimage.binary_opening(added, structure=_disk(r_open))
            if added.any():
                iy, ix = np.nonzero(added)
                xy = labels.cell_centers(iy, ix)
                lo = np.minimum(v.bbox_min[:2], xy.min(axis=0) - pad)
                hi = np.maximum(v.bbox_max[:2], xy.max(axis=0) + pad)
                v.set_box(np.array([*lo, v.bbox_min[2]]), np.array([*hi, v.bbox_max[2]]))
        if config.wall_extension <= 0:
            continue
        # 0: passable (unobserved, furniture, own free), 1: wall, 2: another region's floor
        state = np.zeros((h, w), dtype=np.int8)
        state[labels.free & (vid >= 0) & (vid != v.id)] = 2
        state[walls] = 1
        lo, hi = v.bbox_min[:2].copy(), v.bbox_max[:2].copy()
        for _ in range(2):
            ix0 = int(np.clip(np.floor((lo[0] - ox) / res + 1e-6), 0, w))
            ix1 = int(np.clip(np.ceil((hi[0] - ox) / res - 1e-6), 0, w))
            iy0 = int(np.clip(np.floor((lo[1] - oy) / res + 1e-6), 0, h))
            iy1 = int(np.clip(np.ceil((hi[1] - oy) / res - 1e-6), 0, h))
            if ix1 <= ix0 or iy1 <= iy0:
                break
            # (runs (K, N): K steps outwards, N cells across; side; cell edge the runs start at)
            sides = [
                (state[iy0:iy1, max(0, ix0 - reach) : ix0][:, ::-1].T, 0, -1, ix0),
                (state[iy0:iy1, ix1 : ix1 + reach].T, 0, 1, ix1),
                (state[max(0, iy0 - reach) : iy0, ix0:ix1][::-1], 1, -1, iy0),
                (state[iy1 : iy1 + reach, ix0:ix1], 1, 1, iy1),
            ]
            new_lo, new_hi = lo.copy(), hi.copy()
            for runs, axis, sign, edge in sides:
                if runs.shape[0] == 0 or runs.shape[1] == 0:
                    continue
                stop = runs != 0
                first = np.where(stop.any(axis=0), np.argmax(stop, axis=0), -1)
                hit = (first >= 0) & (runs[np.maximum(first, 0), np.arange(runs.shape[1])] == 1)
                if hit.sum() < config.wall_extension_share * runs.shape[1]:
                    continue
                steps = int(np.median(first[hit]))
                if steps <= 0:
                    continue
                at = (ox, oy)[axis] + (edge + sign * steps) * res
                if sign < 0:
                    new_lo[axis] = min(new_lo[axis], at)
                else:
                    new_hi[axis] = max(new_hi[axis], at)
            if np.allclose(new_lo, lo) and np.allclose(new_hi, hi):
                break
            lo, hi = new_lo, new_hi
        if not (np.allclose(lo, v.bbox_min[:2]) and np.allclose(hi, v.bbox_max[:2])):
            v.set_box(np.array([*lo, v.bbox_min[2]]), np.array([*hi, v.bbox_max[2]]))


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
            caption=f"Entrance connecting {a.class_name} and {b.class_name}.",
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
    return a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :]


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
    return EntranceCandidate(regions=pair, lo=lo, hi=hi, crossings=1)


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
    where the field's labels met. Two entrances of one pair moved into one doorway are one; a
    doorway no entrance came near (a door seen only in passing) gets one. Two region vertices
    of one room (pieces of one polygon) have no doorway between them.

    Args:
        candidates: the entrances found (from the labels and the camera's path).
        layout: the region layout the scene was built with; its rooms are the region vertices'
            (by label, the polygon holding the vertex's box centre when several share it).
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
        out.append(EntranceCandidate(c.regions, lo, hi, c.crossings))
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
                out.append(EntranceCandidate(pair, lo, hi, 1))
                taken.add((pair, k))
                moved += 1
    return out, moved
