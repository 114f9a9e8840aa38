"""The camera's floor track is free space, whatever the depth says (issue 29).

The camera (a robot, or a person carrying it) physically passed along its path, so every cell of
its floor track at robot height is free. Poses with residual drift draw a wall seen twice a few
centimetres to a decimetre apart; where that doubled wall runs across a doorway the camera walked
through, the occupancy closes the doorway and the map loses the door (and the rooms merge or
split). :func:`clear_track` opens a corridor of ``radius`` along the track through such cells.

A segment between consecutive poses longer than ``max_step`` is a gap in the recording (frames
dropped, a relocalisation jump), not a walk, and is left alone; so is a segment whose occupied
run is longer than ``max_blocked``: a real wall the poses jump through, not a thickened one.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from topofield.scan.occupancy import FREE, OCCUPIED, OccupancyGrid

__all__ = ["clear_track"]


def clear_track(
    grid: OccupancyGrid,
    path_xy: np.ndarray,
    radius: float = 0.15,
    max_step: float = 0.75,
    max_blocked: float = 0.35,
) -> tuple[OccupancyGrid, int]:
    """A copy of ``grid`` with the cells within ``radius`` metres of the camera's floor track free.

    Args:
        grid: occupancy at robot height.
        path_xy: (N, 2) world x-y camera positions in time order, metres.
        radius: half-width of the corridor opened, metres (a body, narrower than any door).
        max_step: longest segment between consecutive positions taken as walked, metres.
        max_blocked: longest run of occupied cells along a segment that is opened, metres.

    Returns:
        (the new grid, the number of occupied cells it made free).
    """
    pts = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    cells = grid.cells.copy()
    if len(pts) < 2 or radius <= 0:
        return OccupancyGrid(cells, grid.resolution, grid.origin), 0
    step = grid.resolution / 2
    walked = np.zeros(grid.shape, dtype=bool)
    # sample the walked track in order (segment by segment), then look at its occupied runs
    # across segments: a run longer than max_blocked is a jump through a wall, and every
    # segment it touches is left alone
    samples, seg_of = [], []
    for k, d in enumerate(np.linalg.norm(np.diff(pts, axis=0), axis=1)):
        if d > max_step:
            samples.append(np.full((1, 2), -1, np.int64))  # a gap breaks the run
            seg_of.append(np.array([-1]))
            continue
        t = np.linspace(0.0, 1.0, max(2, int(np.ceil(d / step)) + 1))[:, None]
        c = grid.world_to_cell(pts[k][None] + t * (pts[k + 1] - pts[k])[None])
        samples.append(c)
        seg_of.append(np.full(len(c), k))
    c = np.concatenate(samples)
    seg = np.concatenate(seg_of)
    ok = grid.inside(c) & (seg >= 0)
    occ = np.zeros(len(c), bool)
    occ[ok] = cells[c[ok, 1], c[ok, 0]] == OCCUPIED
    bad_segments: set[int] = set()
    for lo, hi in _runs(occ):
        if (hi - lo) * step > max_blocked:
            bad_segments.update(int(x) for x in np.unique(seg[lo:hi]))
    keep = ok & ~np.isin(seg, sorted(bad_segments))
    walked[c[keep, 1], c[keep, 0]] = True
    r = int(np.ceil(radius / grid.resolution))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    swept = ndimage.binary_dilation(walked, structure=(xx**2 + yy**2) <= r * r)
    opened = swept & (cells == OCCUPIED)
    cells[swept] = FREE
    return OccupancyGrid(cells, grid.resolution, grid.origin), int(opened.sum())


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True in ``mask``."""
    if not mask.any():
        return []
    padded = np.concatenate([[0], mask.astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))
