"""The camera path: a depth-first tour of the door graph at robot height.

The tour starts in the hallway (or the living room), looks around at each room's hub with a
full turn, walks hub -> door -> next room's hub along shortest paths on the ground-truth
occupancy grid (inflated by the robot radius, then string-pulled), and backtracks through the
doors it came from; it ends in the last room it discovers. The path and heading are smoothed in
time and ``frames`` poses are sampled uniformly in time, so frames spread over the whole walk.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.ndimage import gaussian_filter1d
from scipy.sparse.csgraph import dijkstra

from topofield.scan.occupancy import OccupancyGrid
from topofield.scan.synthetic.apartment import Apartment, rng_stream
from topofield.scan.synthetic.config import SyntheticConfig
from topofield.scan.synthetic.floorplan import Door, Room

__all__ = ["camera_pose", "plan_path", "plan_trajectory"]

_DT = 0.05
"""Time step of the dense timeline, seconds."""
_MIN_SPIN = np.radians(300.0)
"""Least look-around turn at each newly visited room, radians."""


def camera_pose(x: float, y: float, z: float, yaw: float, pitch: float) -> np.ndarray:
    """(4, 4) camera-to-world pose (OpenCV axes) at world (x, y, z), heading ``yaw`` (radians,
    counter-clockwise from +x) and pitched down by ``pitch`` radians."""
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    forward = np.array([cp * cy, cp * sy, -sp])
    right = np.array([sy, -cy, 0.0])
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = right, down, forward
    pose[:3, 3] = (x, y, z)
    return pose


class _GridPlanner:
    """Shortest paths on the free cells of an occupancy grid (8-connected)."""

    def __init__(self, grid: OccupancyGrid) -> None:
        self.grid = grid
        free = grid.free
        self.free = free
        h, w = free.shape
        idx = np.arange(h * w).reshape(h, w)
        rows, cols, vals = [], [], []
        for dy, dx, cost in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, np.sqrt(2)), (1, -1, np.sqrt(2))):
            a = free[max(0, -dy) : h - max(0, dy), max(0, -dx) : w - max(0, dx)]
            b = free[max(0, dy) : h - max(0, -dy), max(0, dx) : w - max(0, -dx)]
            ia = idx[max(0, -dy) : h - max(0, dy), max(0, -dx) : w - max(0, dx)]
            ib = idx[max(0, dy) : h - max(0, -dy), max(0, dx) : w - max(0, -dx)]
            m = a & b
            rows.append(ia[m])
            cols.append(ib[m])
            vals.append(np.full(int(m.sum()), cost))
        self.graph = sparse.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(h * w, h * w),
        )
        self._pred: dict[int, np.ndarray] = {}

    def cell_index(self, xy: tuple[float, float]) -> int:
        c = self.grid.world_to_cell(np.array(xy))[0]
        h, w = self.free.shape
        if not (0 <= c[0] < w and 0 <= c[1] < h) or not self.free[c[1], c[0]]:
            near = self.grid.nearest_free(np.array(xy), max_distance=0.5)
            if near is None:
                raise RuntimeError(f"no free cell near {xy}")
            c = self.grid.world_to_cell(near)[0]
        return int(c[1] * w + c[0])

    def prepare(self, sources: list[int]) -> None:
        todo = sorted({s for s in sources if s not in self._pred})
        if todo:
            _, pred = dijkstra(self.graph, directed=False, indices=todo, return_predecessors=True)
            for k, s in enumerate(todo):
                self._pred[s] = pred[k]

    def path(self, src: int, dst: int) -> np.ndarray:
        """World (x, y) cell centres from ``src`` to ``dst`` (cell indices)."""
        self.prepare([src])
        pred = self._pred[src]
        cells = [dst]
        while cells[-1] != src:
            nxt = int(pred[cells[-1]])
            if nxt < 0:
                raise RuntimeError("trajectory: a door is unreachable from a room's hub")
            cells.append(nxt)
        cells.reverse()
        w = self.free.shape[1]
        ij = np.array([[c % w, c // w] for c in cells])
        return self.grid.cell_to_world(ij)

    def line_free(self, a: np.ndarray, b: np.ndarray) -> bool:
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / (self.grid.resolution * 0.5))) + 1)
        pts = a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :]
        return bool(self.grid.is_free(pts).all())

    def pull(self, pts: np.ndarray) -> np.ndarray:
        """String-pull a cell path: keep the fewest points whose straight segments stay free."""
        out = [pts[0]]
        i = 0
        while i < len(pts) - 1:
            j = len(pts) - 1
            while j > i + 1 and not self.line_free(pts[i], pts[j]):
                j -= 1
            out.append(pts[j])
            i = j
        return np.array(out)


def _spin_angle(yaw_in: float, yaw_out: float, min_spin: float = _MIN_SPIN) -> float:
    """A turn from ``yaw_in`` that ends at ``yaw_out`` (mod 2 pi), at least ``min_spin``
    radians (default 300 degrees)."""
    a0 = (yaw_out - yaw_in) % (2 * np.pi)
    options = [a0, a0 - 2 * np.pi, a0 + 2 * np.pi, a0 - 4 * np.pi]
    good = [a for a in options if abs(a) >= min_spin - 1e-9]
    return float(min(good, key=abs))


Leg = tuple[str, "int | np.ndarray"]
"""``("spin", room id)`` or ``("move", (K, 2) world polyline, metres)``."""


def _hub(room: Room) -> tuple[float, float]:
    if room.hub is None:
        raise ValueError(f"room {room.id} has no hub")
    return room.hub


def plan_path(
    apartment: Apartment, config: SyntheticConfig, floor: int | None = None
) -> tuple[list[Leg], OccupancyGrid]:
    """The tour as legs: ``("spin", room_id)`` and ``("move", (K, 2) world polyline)``; also the
    planning grid (ground-truth occupancy inflated by the robot radius). ``floor``: the tour
    of one storey of a building (its rooms, its grid), from its hallway."""
    rng = rng_stream(config.seed, 2 if floor is None else 20 + floor)
    grid = apartment.occupancy(floor=floor or 0).inflated(config.walk_radius)
    planner = _GridPlanner(grid)
    storey = [r for r in apartment.rooms if floor is None or r.floor == floor]
    rooms = {r.id: r for r in storey}
    labels = {r.label: r.id for r in storey}
    start = labels.get("hallway", labels.get("living room", storey[0].id))
    hub_cell = {r.id: planner.cell_index(_hub(r)) for r in storey}
    planner.prepare(list(hub_cell.values()))
    approach_dist = config.wall_thickness / 2 + config.door_clearance / 2

    def leg(r: int, q: int, door: Door) -> np.ndarray:
        ar = np.array(door.approach(rooms[r], approach_dist))
        aq = np.array(door.approach(rooms[q], approach_dist))
        p1 = planner.pull(planner.path(hub_cell[r], planner.cell_index(tuple(ar))))
        p3 = planner.pull(planner.path(hub_cell[q], planner.cell_index(tuple(aq))))[::-1]
        return np.concatenate([p1, p3])

    legs: list[Leg] = [("spin", start)]
    visited = {start}
    stack: list[tuple[int, list[tuple[Door, int]]]] = []

    def order(room: int) -> list[tuple[Door, int]]:
        nb = apartment.neighbours(room)
        return [nb[k] for k in rng.permutation(len(nb))]

    stack.append((start, order(start)))
    while stack:
        room, todo = stack[-1]
        while todo and todo[0][1] in visited:
            todo.pop(0)
        if not todo:
            stack.pop()
            if stack:
                parent = stack[-1][0]
                door = next(d for d, q in apartment.neighbours(room) if q == parent)
                legs.append(("move", leg(room, parent, door)))
            continue
        door, nxt = todo.pop(0)
        legs.append(("move", leg(room, nxt, door)))
        legs.append(("spin", nxt))
        visited.add(nxt)
        stack.append((nxt, order(nxt)))
        if len(visited) == len(rooms):
            break
    return legs, grid


def _timeline(
    legs: list[Leg],
    apartment: Apartment,
    config: SyntheticConfig,
    start_yaw: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Dense positions (T, 2) and continuous yaw (T,) every ``_DT`` seconds; ``start_yaw``:
    the heading the walk arrives with (None: the first leg's)."""
    rooms = {r.id: r for r in apartment.rooms}
    glance = config.trajectory == "glance"
    step = config.speed * _DT * (config.glance_speedup if glance else 1.0)
    omega = np.radians(config.turn_rate_deg) * _DT
    min_spin = np.radians(config.glance_spin_deg if glance else config.spin_deg)

    def heading_of(poly: np.ndarray) -> float:
        for k in range(1, len(poly)):
            v = poly[k] - poly[0]
            if np.linalg.norm(v) > 1e-6:
                return float(np.arctan2(v[1], v[0]))
        return 0.0

    xy: list[np.ndarray] = []
    yaw: list[np.ndarray] = []
    cur_yaw = start_yaw
    for k, (kind, data) in enumerate(legs):
        if kind == "spin":
            hub = np.array(rooms[int(data)].hub)
            nxt = next((d for kd, d in legs[k + 1 :] if kd == "move"), None)
            out = (
                heading_of(np.asarray(nxt))
                if nxt is not None
                else (cur_yaw if cur_yaw is not None else 0.0)
            )
            if cur_yaw is None:
                cur_yaw = out
            angle = _spin_angle(cur_yaw, out, min_spin)
            n = max(2, int(np.ceil(abs(angle) / omega)))
            yaw.append(cur_yaw + np.linspace(0.0, angle, n))
            xy.append(np.repeat(hub[None], n, axis=0))
            cur_yaw = cur_yaw + angle
        else:
            poly = np.asarray(data, dtype=np.float64)
            seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
            keep = np.r_[True, seg > 1e-9]
            poly = poly[keep]
            if len(poly) < 2:
                continue
            cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))]
            s = np.linspace(0.0, cum[-1], max(2, int(np.ceil(cum[-1] / step)) + 1))
            pts = np.stack([np.interp(s, cum, poly[:, 0]), np.interp(s, cum, poly[:, 1])], axis=1)
            segi = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(poly) - 2)
            dirs = poly[segi + 1] - poly[segi]
            head = np.arctan2(dirs[:, 1], dirs[:, 0])
            head = np.unwrap(head)
            if cur_yaw is not None:  # continue from the current heading (whole turns apart)
                head = head + np.round((cur_yaw - head[0]) / (2 * np.pi)) * 2 * np.pi
            xy.append(pts)
            yaw.append(head)
            cur_yaw = float(head[-1])
    return np.concatenate(xy), np.concatenate(yaw)


def plan_trajectory(apartment: Apartment, config: SyntheticConfig) -> np.ndarray:
    """``config.frames`` camera-to-world poses (F, 4, 4), OpenCV axes, along the tour.

    Camera at ``config.camera_height`` metres, pitched down ``config.pitch_deg``; every position
    is on a free cell of the ground-truth occupancy grid, at least 0.1 m from any obstacle.
    """
    legs, _ = plan_path(apartment, config)
    xy, yaw = _timeline(legs, apartment, config)
    check = apartment.occupancy().inflated(0.1)
    sigma = config.smoothing_s / _DT
    while True:
        if sigma > 0.5:
            sxy = gaussian_filter1d(xy, sigma, axis=0, mode="nearest")
            syaw = gaussian_filter1d(yaw, sigma, mode="nearest")
        else:
            sxy, syaw = xy, yaw
        if sigma <= 0.5 or check.is_free(sxy).all():
            break
        sigma /= 2
    n = len(sxy)
    t = (np.arange(config.frames) + 0.5) * (n - 1) / config.frames
    fx = np.interp(t, np.arange(n), sxy[:, 0])
    fy = np.interp(t, np.arange(n), sxy[:, 1])
    fyaw = np.interp(t, np.arange(n), syaw)
    pitch = np.radians(config.pitch_deg)
    return np.stack(
        [
            camera_pose(x, y, config.camera_height, a, pitch)
            for x, y, a in zip(fx, fy, fyaw, strict=True)
        ]
    )
