"""Wall evidence on the label grid: occupied cells of the occupancy grid under no object,
less stray pieces (furniture edges) and furniture faces."""

from __future__ import annotations

from typing import cast

import numpy as np
from scipy import ndimage

from topofield.scan.occupancy import OCCUPIED, OccupancyGrid
from topofield.topomap.free_space import FreeSpaceLabels, _disk

__all__ = [
    "wall_cells",
]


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
    return cast(np.ndarray, stray[comp])  # scipy.ndimage is untyped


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
    return cast(np.ndarray, face[comp])  # scipy.ndimage is untyped
