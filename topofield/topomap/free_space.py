"""Free space sampled on a regular grid and labelled by the field (the first step of the
region and entrance vertices, see :mod:`topofield.topomap.mapping`).

Sample the free space of the occupancy grid on a regular grid (just above the floor, see
:attr:`~topofield.topomap.config.MapConfig.sample_height`) and ask the field (a
:class:`~topofield.topomap.config.RegionOracle`) for each sample's region (paper: "averagely
sample k points ... and infer their related regions"); smooth the labels with a majority filter.

Grid cell ``[iy, ix]`` of a :class:`FreeSpaceLabels` covers world
``origin + ([ix, ix+1), [iy, iy+1)) * resolution`` (x east, y north), like
:class:`~topofield.scan.occupancy.OccupancyGrid`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
from scipy import ndimage

from topofield.scan.occupancy import OccupancyGrid
from topofield.topomap.config import MapConfig, RegionOracle, oracle_labels

__all__ = [
    "FreeSpaceLabels",
    "label_free_space",
]


_FOUR = ndimage.generate_binary_structure(2, 1)


def _disk(radius_cells: int) -> np.ndarray:
    r = max(0, int(radius_cells))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return cast(np.ndarray, (xx**2 + yy**2) <= r * r)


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
        cells = np.floor((xy - np.asarray(self.origin)) / self.resolution)
        return cast(np.ndarray, cells.astype(np.int64))

    def extent_mask(self, vertex_id: int, label_index: int) -> np.ndarray:
        """(H, W) bool: the cells that span a region vertex's box — its cells whose label
        agrees with it or is unsure (cells the growth took across a door or from a wrongly
        labelled patch belong to it but do not stretch its box)."""
        if self.vertex_of_cell is None:
            raise ValueError("region vertices have not been assigned yet")
        mine = self.vertex_of_cell == vertex_id
        agree = mine & ((self.labels == label_index) | (self.labels < 0))
        return cast(np.ndarray, agree if agree.any() else mine)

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
