"""Compiled 8-connected grid A* (numba): :func:`~topofield.topomap.pathfinding.grid_astar`'s
search, step for step.

The planner's metric layer is one grid A* per plan (two or three when a route falls back to
the occupancy grid's own 5 cm cells, where a partial map's doorway is too narrow for the
coarse grid). In Python each expanded cell costs ~4 us (eight neighbours, the corner rule, a
heap push): a 14 m route on 5 cm cells expands ~11k cells, ~40 ms — measured as most of a live
scene's slowest plans (benchmarks live, hard-robot 7711: an intermediate map's plan 59 ms, the
final map's 13 ms). This kernel runs the same search compiled, with the GIL released.

It is the Python search exactly: the same steps in the same order, the same float64 costs and
octile heuristic, and a binary heap of ``(f, g, cell)`` tuples popped in the same order
(numba's ``heapq`` is CPython's algorithm), so it returns the same path (tested against the
Python search on random grids with costs, goal masks and slack).

numba is optional at run time (:func:`topofield.field.kernels.available`, the one switch
``TOPOFIELD_KERNELS=off`` for every compiled kernel): without it the Python search runs.
"""

from __future__ import annotations

import heapq
import importlib.util
import math
import os
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["available", "grid_astar_compiled", "shortcut_compiled", "warm_up"]

_compiled: tuple[Callable[..., np.ndarray], Callable[..., np.ndarray]] | None = None
_compile_lock = threading.Lock()


def available() -> bool:
    """Whether the compiled search is used: numba installed and ``TOPOFIELD_KERNELS`` not off
    (the switch of every compiled kernel, as in :func:`topofield.field.kernels.available`;
    numba is imported on first use, not with the map's modules)."""
    if os.environ.get("TOPOFIELD_KERNELS", "auto").strip().lower() in ("off", "0", "no"):
        return False
    return importlib.util.find_spec("numba") is not None


def _search(  # pragma: no cover - compiled
    free: np.ndarray,  # (H, W) bool
    s: int,
    t: int,  # the goal cell (flat), -1 with targets
    gy: int,
    gx: int,
    targets: np.ndarray,  # (H * W,) bool (goal_mask & free), or (0,) without
    slack: float,
    weight: np.ndarray,  # (H * W,) float64 >= 1, or (0,) without
) -> np.ndarray:
    """The search (compiled by :func:`_kernel`): flat cell indices from start to goal, empty
    when unreachable."""
    h, w = free.shape
    flat = free.ravel()
    use_targets = targets.shape[0] > 0
    use_weight = weight.shape[0] > 0
    n_cells = h * w
    g = np.full(n_cells, np.inf)
    parent = np.full(n_cells, -1, np.int64)
    closed = np.zeros(n_cells, np.bool_)
    g[s] = 0.0
    sq2 = math.sqrt(2.0)
    sdy = (-1, 1, 0, 0, -1, -1, 1, 1)
    sdx = (0, 0, -1, 1, -1, 1, -1, 1)
    sst = (1.0, 1.0, 1.0, 1.0, sq2, sq2, sq2, sq2)
    sy, sx = s // w, s % w
    dy0, dx0 = abs(sy - gy), abs(sx - gx)
    f0 = max(0.0, (dx0 + dy0) + (sq2 - 2.0) * min(dx0, dy0) - slack)
    heap = [(f0, 0.0, s)]
    end = -1
    while len(heap) > 0:
        _, gc, c = heapq.heappop(heap)
        if closed[c]:
            continue
        if c == t or (use_targets and targets[c]):
            end = c
            break
        closed[c] = True
        cy, cx = c // w, c % w
        for k in range(8):
            dy, dx = sdy[k], sdx[k]
            ny, nx = cy + dy, cx + dx
            if ny < 0 or ny >= h or nx < 0 or nx >= w:
                continue
            n = ny * w + nx
            if not flat[n] or closed[n]:
                continue
            if dy != 0 and dx != 0 and not (flat[cy * w + nx] and flat[ny * w + cx]):
                continue  # no cutting corners
            ng = gc + (sst[k] * weight[n] if use_weight else sst[k])
            if ng < g[n]:
                g[n] = ng
                parent[n] = c
                ady, adx = abs(ny - gy), abs(nx - gx)
                hn = max(0.0, (adx + ady) + (sq2 - 2.0) * min(adx, ady) - slack)
                heapq.heappush(heap, (ng + hn, ng, n))
    if end < 0:
        return np.empty(0, np.int64)
    count = 0
    c = end
    while c != -1:
        count += 1
        c = parent[c]
    out = np.empty(count, np.int64)
    c = end
    for i in range(count - 1, -1, -1):
        out[i] = c
        c = parent[c]
    return out


def _line_free(
    free: np.ndarray, ay: float, ax: float, by: float, bx: float
) -> bool:  # pragma: no cover - compiled
    """:func:`topofield.topomap.pathfinding._line_free`, point by point: the same samples
    (numpy's ``linspace(0, 1, n)``: ``i * (1 / (n - 1))``, the last one 1), the same five cells
    per sample, False at the first one outside the grid or not free."""
    h, w = free.shape
    n = math.ceil(max(abs(by - ay), abs(bx - ax)) * 3) + 1
    step = 1.0 / (n - 1) if n > 1 else 0.0
    dy, dx = by - ay, bx - ax
    for i in range(n):
        t = 1.0 if (i == n - 1 and n > 1) else i * step
        py, px = ay + t * dy, ax + t * dx
        cy, cx = math.floor(py + 0.5), math.floor(px + 0.5)
        ly, lx = math.floor(py + 0.5 - 0.35), math.floor(px + 0.5 - 0.35)
        hy, hx = math.floor(py + 0.5 + 0.35), math.floor(px + 0.5 + 0.35)
        for yy, xx in ((cy, cx), (ly, lx), (hy, hx), (ly, hx), (hy, lx)):
            if yy < 0 or xx < 0 or yy >= h or xx >= w:
                return False
            if not free[yy, xx]:
                return False
    return True


def _shortcut(cells: np.ndarray, free: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """:func:`topofield.topomap.pathfinding.shortcut`'s greedy line of sight (the same strides):
    the indices of the cells kept."""
    n = cells.shape[0]
    keep = np.empty(n, np.int64)
    keep[0] = 0
    k = 1
    i = 0
    while i < n - 1:
        j = i + 1
        ay, ax = float(cells[i, 0]), float(cells[i, 1])
        step = 1
        while j + step < n and _line_free_c(
            free, ay, ax, float(cells[j + step, 0]), float(cells[j + step, 1])
        ):
            j += step
            step *= 2
        while step > 1:
            step //= 2
            if j + step < n and _line_free_c(
                free, ay, ax, float(cells[j + step, 0]), float(cells[j + step, 1])
            ):
                j += step
        keep[k] = j
        k += 1
        i = j
    return keep[:k]


def _jit(fn: Callable[..., Any]) -> Any:
    """numba.njit (the GIL released), cached on disk where numba finds a writable place and
    compiled afresh per process where it finds none (as :mod:`topofield.field.kernels` does)."""
    import numba

    try:
        return numba.njit(nogil=True, cache=True)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return numba.njit(nogil=True, cache=False)(fn)


_line_free_c: Any = None  # the compiled _line_free (a global: _shortcut calls it)


def _kernel() -> tuple[Callable[..., np.ndarray], Callable[..., np.ndarray]]:
    """(the compiled search, the compiled shortcut), compiled (or loaded from numba's cache) on
    first use."""
    global _compiled, _line_free_c
    with _compile_lock:
        if _compiled is None:
            _line_free_c = _jit(_line_free)
            _compiled = (_jit(_search), _jit(_shortcut))
        return _compiled


def grid_astar_compiled(
    free: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    goal_mask: np.ndarray | None = None,
    slack: float = 0.0,
    cost: np.ndarray | None = None,
) -> list[tuple[int, int]] | None:
    """:func:`~topofield.topomap.pathfinding.grid_astar` compiled (same arguments, same
    answer); needs numba (:func:`available`)."""
    free = np.ascontiguousarray(free, dtype=np.bool_)
    w = free.shape[1]
    if not free[start]:
        return None
    if goal_mask is None:
        if not free[goal]:
            return None
        targets = np.zeros(0, np.bool_)
        t = goal[0] * w + goal[1]
    else:
        targets = np.ascontiguousarray((goal_mask & free).ravel())
        t = -1
        if not targets.any():
            return None
    weight = (
        np.zeros(0, np.float64)
        if cost is None
        else np.ascontiguousarray(np.maximum(np.asarray(cost, dtype=np.float64), 1.0).ravel())
    )
    cells = _kernel()[0](
        free,
        int(start[0] * w + start[1]),
        int(t),
        int(goal[0]),
        int(goal[1]),
        targets,
        float(slack),
        weight,
    )
    if len(cells) == 0:
        return None
    ys, xs = np.divmod(cells, w)
    return list(zip(ys.tolist(), xs.tolist(), strict=True))


def shortcut_compiled(cells: np.ndarray, free: np.ndarray) -> np.ndarray:
    """:func:`~topofield.topomap.pathfinding.shortcut` compiled (same arguments, same answer)."""
    cells = np.ascontiguousarray(cells, dtype=np.int64).reshape(-1, 2)
    if len(cells) == 0:
        return cells
    keep = _kernel()[1](cells, np.ascontiguousarray(free, dtype=np.bool_))
    return np.asarray(cells[keep])


def warm_up() -> bool:
    """Compile (or load from numba's cache) the search and the shortcut now, so the first plan
    does not pay for it; returns whether they are used."""
    if not available():
        return False
    free = np.ones((2, 2), dtype=np.bool_)
    grid_astar_compiled(free, (0, 0), (1, 1))
    grid_astar_compiled(free, (0, 0), (1, 1), free, 0.5, np.ones((2, 2)))
    shortcut_compiled(np.array([[0, 0], [0, 1], [1, 1]]), free)
    return True
