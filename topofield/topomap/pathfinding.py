"""Path search: A* over a graph of positioned nodes (the supplement's Algorithm 1), 8-connected
A* on a grid, and what a grid path goes through after (coarsening the grid, line-of-sight
shortcuts, densifying to a waypoint spacing). Cells are (iy, ix); lengths in cells unless said.
"""

from __future__ import annotations

import heapq
import itertools
import math

import numpy as np

from topofield.topomap import grid_kernel

__all__ = [
    "SQRT2",
    "astar",
    "coarsen",
    "densify",
    "grid_astar",
    "grid_astar_python",
    "path_length",
    "shortcut",
    "shortcut_python",
]

SQRT2 = math.sqrt(2.0)
"""Length of a diagonal grid step, cells."""


def path_length(xy: np.ndarray) -> float:
    """Length of a polyline (N, 2), metres."""
    xy = np.asarray(xy, dtype=np.float64)
    if len(xy) < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))


def astar(
    neighbors: dict[int, list[int]],
    positions: dict[int, np.ndarray],
    start: int,
    goal: int,
) -> list[int] | None:
    """A* of the supplement (Algorithm 1): cost d and heuristic h are Euclidean distances
    between node positions. Returns the node path, or None ("No path found")."""

    def h(n: int) -> float:
        return float(np.linalg.norm(positions[n] - positions[goal]))

    g = {start: 0.0}
    came_from: dict[int, int] = {}
    open_heap = [(h(start), 0, start)]
    closed: set[int] = set()
    tie = 1
    while open_heap:
        _, _, current = heapq.heappop(open_heap)
        if current == goal:
            path = [current]
            while current in came_from:
                current = came_from[current]
                path.insert(0, current)
            return path
        if current in closed:
            continue
        closed.add(current)
        for n in neighbors.get(current, ()):
            tentative = g[current] + float(np.linalg.norm(positions[current] - positions[n]))
            if tentative < g.get(n, math.inf):
                came_from[n] = current
                g[n] = tentative
                heapq.heappush(open_heap, (tentative + h(n), tie, n))
                tie += 1
    return None


def grid_astar(
    free: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    goal_mask: np.ndarray | None = None,
    slack: float = 0.0,
    cost: np.ndarray | None = None,
) -> list[tuple[int, int]] | None:
    """Shortest 8-connected path on a grid (octile heuristic, no corner cutting).

    Args:
        free: (H, W) bool, True where the robot may be.
        start: (iy, ix) start cell (must be free).
        goal: (iy, ix) goal cell; with ``goal_mask``, the centre the heuristic aims at.
        goal_mask: optional (H, W) bool: the search ends at the first free cell of the mask it
            reaches (the geodesically nearest one), e.g. every cell beside an object.
        slack: with ``goal_mask``, the largest octile distance (cells) from ``goal`` to a cell of
            the mask; the heuristic subtracts it and stays admissible.
        cost: optional (H, W) float >= 1: a step into a cell costs this many times its length
            (the heuristic stays admissible).

    Returns:
        The cells from start to the goal, or None when unreachable. Step costs are 1 and
        sqrt(2) cells (times ``cost`` of the cell stepped into).

    The search runs compiled (:mod:`topofield.topomap.grid_kernel`, the same steps and the same
    answer) where numba is installed, else in Python (:func:`grid_astar_python`).
    """
    if grid_kernel.available():
        return grid_kernel.grid_astar_compiled(free, start, goal, goal_mask, slack, cost)
    return grid_astar_python(free, start, goal, goal_mask, slack, cost)


def grid_astar_python(
    free: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    goal_mask: np.ndarray | None = None,
    slack: float = 0.0,
    cost: np.ndarray | None = None,
) -> list[tuple[int, int]] | None:
    """:func:`grid_astar` in Python (without numba, and the reference the compiled search is
    tested against)."""
    h, w = free.shape
    if not free[start]:
        return None
    if goal_mask is None:
        if not free[goal]:
            return None
        targets = None
        t = goal[0] * w + goal[1]
    else:
        targets = (goal_mask & free).ravel().tolist()
        t = -1
        if not any(targets):
            return None
    flat = free.ravel().tolist()  # python lists index faster than numpy scalars
    weight = None if cost is None else np.maximum(np.asarray(cost, dtype=np.float64), 1.0)
    wflat = None if weight is None else weight.ravel().tolist()
    s = start[0] * w + start[1]
    gy, gx = goal
    g = [math.inf] * (h * w)
    parent = [-1] * (h * w)
    closed = [False] * (h * w)
    g[s] = 0.0
    steps = [
        (-1, 0, 1.0),
        (1, 0, 1.0),
        (0, -1, 1.0),
        (0, 1, 1.0),
        (-1, -1, SQRT2),
        (-1, 1, SQRT2),
        (1, -1, SQRT2),
        (1, 1, SQRT2),
    ]

    def octile(y: int, x: int) -> float:
        dy, dx = abs(y - gy), abs(x - gx)
        return max(0.0, (dx + dy) + (SQRT2 - 2.0) * min(dx, dy) - slack)

    heap = [(octile(*start), 0.0, s)]
    while heap:
        _, gc, c = heapq.heappop(heap)
        if closed[c]:
            continue
        if c == t or (targets is not None and targets[c]):
            out = []
            while c != -1:
                out.append((c // w, c % w))
                c = parent[c]
            return out[::-1]
        closed[c] = True
        cy, cx = divmod(c, w)
        for dy, dx, step in steps:
            ny, nx = cy + dy, cx + dx
            if ny < 0 or ny >= h or nx < 0 or nx >= w:
                continue
            n = ny * w + nx
            if not flat[n] or closed[n]:
                continue
            if dy and dx and not (flat[cy * w + nx] and flat[ny * w + cx]):
                continue  # no cutting corners
            ng = gc + (step if wflat is None else step * wflat[n])
            if ng < g[n]:
                g[n] = ng
                parent[n] = c
                heapq.heappush(heap, (ng + octile(ny, nx), ng, n))
    return None


def coarsen(free: np.ndarray, factor: int) -> np.ndarray:
    """Coarse cell free only when all its fine cells are."""
    if factor <= 1:
        return free.copy()
    h, w = free.shape
    H, W = -(-h // factor), -(-w // factor)
    pad = np.zeros((H * factor, W * factor), dtype=bool)
    pad[:h, :w] = free
    return np.asarray(pad.reshape(H, factor, W, factor).all(axis=(1, 3)))


def _line_free(free: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the straight segment between cells a and b (iy, ix) crosses only free cells
    (sampled every third of a cell, with the cells beside diagonal steps checked too)."""
    n = int(np.ceil(np.max(np.abs(b - a)) * 3)) + 1
    t = np.linspace(0.0, 1.0, n)[:, None]
    p = a[None, :] + t * (b - a)[None, :]
    cells = np.floor(p + 0.5).astype(int)
    lo = np.floor(p + 0.5 - 0.35).astype(int)
    hi = np.floor(p + 0.5 + 0.35).astype(int)
    h, w = free.shape
    for c in (cells, lo, hi, np.stack([lo[:, 0], hi[:, 1]], 1), np.stack([hi[:, 0], lo[:, 1]], 1)):
        if np.any(c < 0) or np.any(c[:, 0] >= h) or np.any(c[:, 1] >= w):
            return False
        if not free[c[:, 0], c[:, 1]].all():
            return False
    return True


def shortcut(cells: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Greedy line-of-sight shortcutting of a cell path: from each kept cell, the farthest
    later cell in sight (searched at doubling strides, then refined). Compiled
    (:mod:`topofield.topomap.grid_kernel`) where numba is installed, else
    :func:`shortcut_python`."""
    if grid_kernel.available():
        return grid_kernel.shortcut_compiled(cells, free)
    return shortcut_python(cells, free)


def shortcut_python(cells: np.ndarray, free: np.ndarray) -> np.ndarray:
    """:func:`shortcut` in Python (without numba, and the compiled one's reference)."""
    out = [cells[0]]
    i = 0
    n = len(cells)
    while i < n - 1:
        j = i + 1
        # advance while the straight line stays free (checked at growing strides, then refined)
        step = 1
        while j + step < n and _line_free(
            free, cells[i].astype(float), cells[j + step].astype(float)
        ):
            j += step
            step *= 2
        while step > 1:
            step //= 2
            if j + step < n and _line_free(
                free, cells[i].astype(float), cells[j + step].astype(float)
            ):
                j += step
        out.append(cells[j])
        i = j
    return np.array(out)


def densify(xy: np.ndarray, spacing: float) -> np.ndarray:
    """Insert points so that consecutive points are at most ``spacing`` apart (corners kept)."""
    if len(xy) < 2:
        return xy
    out = [xy[0]]
    for a, b in itertools.pairwise(xy):
        d = float(np.linalg.norm(b - a))
        k = max(1, int(np.ceil(d / spacing)))
        for s in range(1, k + 1):
            out.append(a + (b - a) * (s / k))
    return np.array(out)
