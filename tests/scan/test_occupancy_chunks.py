"""The occupancy grid counts its points in chunks (issue 27 item 4): the same grid as at once."""

from __future__ import annotations

import numpy as np
import pytest

import topofield.scan.occupancy as occupancy
from topofield.scan.occupancy import FREE, OCCUPIED, OccupancyGrid


def test_chunks_make_the_grid_points_at_once_make(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(2)
    floor = np.c_[rng.random((20_000, 2)) * [6, 4], np.zeros(20_000)]
    wall = np.c_[np.full(3_000, 3.0), rng.random(3_000) * 4, rng.random(3_000) * 2.5]
    pts = np.concatenate([floor, wall]).astype(np.float32)
    pts[7] = np.nan  # a point that is not finite is left out, in whichever chunk it falls
    whole = OccupancyGrid.from_points(pts)
    monkeypatch.setattr(occupancy, "_CHUNK", 997)
    chunked = OccupancyGrid.from_points(pts)
    np.testing.assert_array_equal(whole.cells, chunked.cells)
    assert whole.origin == chunked.origin
    # one array per frame: the grid of their concatenation, without it
    frames = OccupancyGrid.from_points(np.array_split(pts, 13))
    np.testing.assert_array_equal(whole.cells, frames.cells)
    assert whole.origin == frames.origin
    assert (whole.cells == OCCUPIED).any() and (whole.cells == FREE).any()
    with pytest.raises(ValueError, match="no points"):
        OccupancyGrid.from_points(np.full((3, 3), np.nan, np.float32))
