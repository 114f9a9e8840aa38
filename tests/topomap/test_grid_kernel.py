"""The compiled grid search and shortcut (numba) against their Python references: the same
path, cell for cell, on random grids with walls, costly cells, goal masks with slack, and
unreachable goals. (Both do the same float64 operations in the same order; numba does not
fuse multiply-adds without fastmath, so the answers are identical on every CPU.)"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from topofield.topomap import grid_kernel, pathfinding
from topofield.topomap.pathfinding import (
    grid_astar,
    grid_astar_python,
    path_length,
    shortcut,
    shortcut_python,
)

pytestmark = pytest.mark.skipif(not grid_kernel.available(), reason="numba is not installed")


def _case(rng: np.random.Generator, k: int) -> tuple:
    h, w = (int(v) for v in rng.integers(4, 70, 2))
    free = rng.random((h, w)) > rng.uniform(0.0, 0.45)
    start = (int(rng.integers(h)), int(rng.integers(w)))
    goal = (int(rng.integers(h)), int(rng.integers(w)))
    free[start] = True
    mask, slack, cost = None, 0.0, None
    if k % 3 == 1:  # a goal box: the search ends at its nearest free cell
        mask = np.zeros((h, w), dtype=bool)
        mask[max(0, goal[0] - 2) : goal[0] + 3, max(0, goal[1] - 2) : goal[1] + 3] = True
        slack = 2.0 * 1.5
    if k % 2 == 0:  # unobserved cells at four times the cost
        cost = np.where(rng.random((h, w)) < 0.3, 4.0, 1.0)
    return free, start, goal, mask, slack, cost


def test_the_compiled_search_is_the_python_search() -> None:
    rng = np.random.default_rng(11)
    found = unreachable = 0
    for k in range(240):
        free, start, goal, mask, slack, cost = _case(rng, k)
        want = grid_astar_python(free, start, goal, mask, slack, cost)
        got = grid_kernel.grid_astar_compiled(free, start, goal, mask, slack, cost)
        assert got == want, k
        found += want is not None
        unreachable += want is None
    assert found > 100 and unreachable > 10  # both kinds of answer were compared
    # refusals before any search: a start or goal on an occupied cell, an empty goal mask
    free = np.ones((5, 5), dtype=bool)
    free[0, 0] = free[4, 4] = False
    assert grid_kernel.grid_astar_compiled(free, (0, 0), (2, 2)) is None
    assert grid_kernel.grid_astar_compiled(free, (2, 2), (4, 4)) is None
    empty = np.zeros_like(free)
    assert grid_kernel.grid_astar_compiled(free, (2, 2), (2, 2), empty, 1.0) is None
    assert grid_kernel.grid_astar_compiled(free, (2, 2), (2, 2)) == [(2, 2)]


def test_the_compiled_shortcut_is_the_python_shortcut() -> None:
    rng = np.random.default_rng(12)
    compared = 0
    for _ in range(240):
        h, w = (int(v) for v in rng.integers(4, 90, 2))
        free = rng.random((h, w)) > rng.uniform(0.0, 0.3)
        a, b = (
            (int(rng.integers(h)), int(rng.integers(w))),
            (int(rng.integers(h)), int(rng.integers(w))),
        )
        free[a] = free[b] = True
        path = grid_astar_python(free, a, b)
        if path is None:
            continue
        cells = np.array(path)
        want = shortcut_python(cells, free)
        got = grid_kernel.shortcut_compiled(cells, free)
        assert got.shape == want.shape and (got == want).all()
        compared += 1
        # the shortcut keeps the ends and never lengthens the path
        assert (got[0] == cells[0]).all() and (got[-1] == cells[-1]).all()
        assert path_length(got.astype(float)) <= path_length(cells.astype(float)) + 1e-9
    assert compared > 150
    assert len(grid_kernel.shortcut_compiled(np.zeros((0, 2), dtype=np.int64), free)) == 0
    one = np.array([[1, 1]])
    assert (grid_kernel.shortcut_compiled(one, np.ones((3, 3), bool)) == one).all()


def test_the_planner_uses_the_compiled_search_unless_switched_off(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """grid_astar and shortcut run compiled where numba is installed; ``TOPOFIELD_KERNELS=off``
    (the switch of every compiled kernel) runs the Python ones."""
    calls: list[str] = []
    search, cut = grid_kernel.grid_astar_compiled, grid_kernel.shortcut_compiled

    def counted_search(*args: Any) -> Any:
        calls.append("search")
        return search(*args)

    def counted_cut(*args: Any) -> Any:
        calls.append("cut")
        return cut(*args)

    monkeypatch.setattr(grid_kernel, "grid_astar_compiled", counted_search)
    monkeypatch.setattr(grid_kernel, "shortcut_compiled", counted_cut)
    free = np.ones((6, 6), dtype=bool)
    path = grid_astar(free, (0, 0), (5, 5))
    assert path is not None and len(shortcut(np.array(path), free)) == 2
    assert calls == ["search", "cut"]
    monkeypatch.setenv("TOPOFIELD_KERNELS", "off")
    assert not grid_kernel.available() and not grid_kernel.warm_up()
    assert pathfinding.grid_astar(free, (0, 0), (5, 5)) == path
    assert len(shortcut(np.array(path), free)) == 2
    assert calls == ["search", "cut"]  # not called again
