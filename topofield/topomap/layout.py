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

from topofield.scan.occupancy import OccupancyGrid
from topofield.topomap.config import MapConfig, RegionOracle, oracle_labels
from topofield.topomap.schema import TopoMap, Vertex

__all__ = [
    "FreeSpaceLabels",
    "RegionPiece",
    "add_entrance_vertices",
    "add_region_vertices",
    "find_entrances",
    "find_region_pieces",
    "grow_regions",
    "label_free_space",
    "refine_region_boxes",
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
) -> list[Vertex]:
    """Region vertices from the pieces.

    The cores of the pieces (their cells at least ``config.core_clearance`` inside the piece,
    or 60% of the piece's largest depth when it is narrow) grow through free space until every
    reachable free cell belongs to the core that reaches it first. Pieces of one label whose
    grown cells touch are one room (split by furniture or by wrong labels along a wall) and
    become one vertex; pieces of one label that only connect through other regions (two
    bedrooms off a hallway) stay apart. A vertex's box is the extent of its cells whose label
    agrees with it, padded; z from the floor up ``height``. Sets ``labels.vertex_of_cell``.
    """
    res = labels.resolution
    pad = res / 2 if config.region_box_pad is None else float(config.region_box_pad)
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

    for i, j in sorted(_touching_pairs(grown)):
        if pieces[i].label_index == pieces[j].label_index:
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
