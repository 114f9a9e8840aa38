"""Region vertex boxes after the vertices are made: trimmed of protrusions, and grown towards
their rooms' walls across floor the camera never saw."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from topofield.topomap.config import MapConfig, RegionOracle, oracle_labels
from topofield.topomap.free_space import _FOUR, FreeSpaceLabels, _disk
from topofield.topomap.schema import TopoMap, Vertex

__all__ = [
    "extend_region_boxes",
    "label_hidden_cells",
    "refine_region_boxes",
]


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
