"""Region vertices from the labelled free space: one vertex per room.

Split every label into connected pieces of walkable space (two bedrooms share a label but not a
floor); drop small pieces (noise). The cores of the pieces (their cells deep inside) regrow
through free space, so that every free cell belongs to the region whose core reaches it first;
same-label pieces whose cells then touch are one room (or, with walls known, pieces that no wall
or door parts). Each region's box is the extent of its cells that agree with its label, floor to
ceiling.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
from scipy import ndimage
from scipy.cluster.hierarchy import DisjointSet

from topofield.topomap.config import MapConfig
from topofield.topomap.free_space import _FOUR, FreeSpaceLabels, _disk
from topofield.topomap.schema import TopoMap, Vertex

__all__ = [
    "RegionPiece",
    "add_region_vertices",
    "find_region_pieces",
    "grow_regions",
    "same_room_pairs",
]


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
    group = DisjointSet(range(len(pieces)))
    if by_walls:
        # by_walls: walls is not None
        merge = same_room_pairs(labels, pieces, grown, cast(np.ndarray, walls), config)
    else:
        merge = {
            (i, j)
            for i, j in _touching_pairs(grown)
            if pieces[i].label_index == pieces[j].label_index
        }
    for i, j in sorted(merge):
        group.merge(i, j)
    vertex_of_cell = np.full(labels.shape, -1, dtype=np.int64)
    out = []
    # one vertex per group of pieces, in the order of each group's first piece
    for members in sorted((sorted(s) for s in group.subsets()), key=lambda m: m[0]):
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
