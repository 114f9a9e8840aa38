"""The camera's floor track is free: a doubled wall does not close a doorway walked through."""

from __future__ import annotations

import numpy as np

from topofield.scan.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from topofield.topomap.traversed import clear_track

RES = 0.05


def _grid_with_wall(door: tuple[float, float] | None, offset: float) -> OccupancyGrid:
    """A 4 x 4 m free room split at x = 2 m by a wall 0.1 m thick with a door at y in ``door``,
    the wall seen a second time ``offset`` metres along y (drift): the jambs narrow the door."""
    cells = np.full((80, 80), FREE, np.uint8)
    ys = (np.arange(80) + 0.5) * RES
    for shift in (0.0, offset):
        col = slice(40, 42)
        wall = np.ones(80, bool)
        if door is not None:
            wall &= ~((ys >= door[0] + shift) & (ys < door[1] + shift))
        cells[wall, col] = OCCUPIED
    cells[:, :2] = UNKNOWN
    return OccupancyGrid(cells, RES, (0.0, 0.0))


def _walk(x0: float, x1: float, y: float, n: int = 12) -> np.ndarray:
    return np.stack([np.linspace(x0, x1, n), np.full(n, y)], axis=1)


def test_doubled_jambs_that_closed_a_doorway_open_along_the_track() -> None:
    # a 0.9 m door seen twice 0.9 m apart along the wall: no gap is left in the occupancy
    grid = _grid_with_wall((1.0, 1.9), 0.9)
    track = _walk(1.0, 3.0, 1.85)
    cell = grid.world_to_cell(np.array([[2.05, 1.85]]))[0]
    assert grid.cells[cell[1], cell[0]] == OCCUPIED
    opened, count = clear_track(grid, track, radius=0.15)
    assert count > 0
    assert opened.cells[cell[1], cell[0]] == FREE
    # only a corridor of the radius opened: the wall 0.5 m beside the track stays
    far = grid.world_to_cell(np.array([[2.05, 1.85 + 0.5]]))[0]
    assert opened.cells[far[1], far[0]] == OCCUPIED


def test_a_jump_through_a_solid_wall_is_no_walk() -> None:
    # a wall without a door, 0.4 m thick (doubled 0.3 m apart across): a track through it is a
    # pose jump (the occupied run exceeds max_blocked), and a step longer than max_step is a gap
    cells = np.full((80, 80), FREE, np.uint8)
    cells[:, 40:48] = OCCUPIED
    grid = OccupancyGrid(cells, RES, (0.0, 0.0))
    opened, _ = clear_track(grid, _walk(1.0, 3.0, 2.0), radius=0.15, max_blocked=0.35)
    row = grid.world_to_cell(np.array([[2.0, 2.0]]))[0][1]
    # the track's corridor may wear the wall's faces but never opens it
    assert ((opened.cells[row - 3 : row + 4, 40:48] == OCCUPIED).sum(axis=1) >= 4).all()
    _, count = clear_track(grid, _walk(1.0, 3.0, 2.0, n=2), radius=0.15, max_step=0.75)
    assert count == 0


def test_exact_track_changes_nothing_occupied() -> None:
    # a track through an open door, away from the jambs by more than the radius
    grid = _grid_with_wall((1.0, 1.9), 0.0)
    opened, count = clear_track(grid, _walk(1.0, 3.0, 1.45), radius=0.15)
    assert count == 0
    assert np.array_equal(opened.cells, grid.cells)
