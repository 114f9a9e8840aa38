"""Floor plans: recursive splits of a rectangle into axis-aligned rooms, doors, walls.

Coordinates are world metres, z up, snapped to a 5 cm lattice so that wall faces fall on the
edges of 5 cm occupancy cells. Rooms are rectangles at the wall centrelines; walls of
``wall_thickness`` are centred on the room boundaries; door openings cut them from the floor to
``door_height`` with wall above up to the ceiling. With ``SyntheticConfig.l_shaped_fraction``
some rooms are L-shaped: a corner of the rectangle, away from the room's doors, is a solid
block of wall from the floor to the ceiling (a shaft or a built-in), whose faces stand half a
wall thickness inside the notch's edges like every other wall.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import cast

import numpy as np

from topofield.scan.synthetic.config import SyntheticConfig
from topofield.scan.synthetic.plausibility import CORE_ROOMS, ROOM_SIZE_PREFERENCE, ROOM_TYPES

__all__ = ["GRID", "Door", "FloorPlan", "Room", "Stairs", "Wall", "make_floor_plan"]

GRID = 0.05
"""Lattice the floor plan snaps to, metres."""

_CORNER_MARGIN = 0.3
"""Default least wall between a door opening and the nearest wall junction, metres
(``SyntheticConfig.corner_margin``)."""


def _snap(x: float) -> float:
    return round(round(x / GRID) * GRID, 6)


@dataclass
class Room:
    """One room: a rectangle at the wall centrelines, world metres."""

    id: int
    """Room id == region id."""
    label: str
    """Room type, one of :data:`~topofield.scan.synthetic.plausibility.ROOM_TYPES`."""
    rect: tuple[float, float, float, float]
    """(x0, y0, x1, y1) at the wall centrelines."""
    hub: tuple[float, float] | None = None
    """Look-around point of the trajectory (x, y), set when the room is furnished."""
    notch: tuple[float, float, float, float] | None = None
    """(x0, y0, x1, y1) at the wall centrelines of the corner of :attr:`rect` that is not the
    room's (an L-shaped room; a solid block of wall stands there), or None."""
    floor: int = 0
    """Storey of the room (0: the ground floor; a building of ``SyntheticConfig.floors``)."""

    @property
    def area(self) -> float:
        x0, y0, x1, y1 = self.rect
        full = (x1 - x0) * (y1 - y0)
        if self.notch is None:
            return full
        nx0, ny0, nx1, ny1 = self.notch
        return full - (nx1 - nx0) * (ny1 - ny0)

    @property
    def center(self) -> tuple[float, float]:
        x0, y0, x1, y1 = self.rect
        return ((x0 + x1) / 2, (y0 + y1) / 2)

    def interior(self, wall_thickness: float) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of the floor inside the walls' faces."""
        h = wall_thickness / 2
        x0, y0, x1, y1 = self.rect
        return (round(x0 + h, 6), round(y0 + h, 6), round(x1 - h, 6), round(y1 - h, 6))

    def polygon(self) -> np.ndarray:
        """(4, 2) counter-clockwise corners of :attr:`rect`; (6, 2) of the L when the room has
        a :attr:`notch`."""
        x0, y0, x1, y1 = self.rect
        if self.notch is None:
            return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)
        nx0, ny0, nx1, ny1 = self.notch
        left, bottom = abs(nx0 - x0) < 1e-9, abs(ny0 - y0) < 1e-9
        if left and bottom:
            pts = [(nx1, y0), (x1, y0), (x1, y1), (x0, y1), (x0, ny1), (nx1, ny1)]
        elif bottom:
            pts = [(x0, y0), (nx0, y0), (nx0, ny1), (x1, ny1), (x1, y1), (x0, y1)]
        elif left:
            pts = [(x0, y0), (x1, y0), (x1, y1), (nx1, y1), (nx1, ny0), (x0, ny0)]
        else:
            pts = [(x0, y0), (x1, y0), (x1, ny0), (nx0, ny0), (nx0, y1), (x0, y1)]
        return np.array(pts, dtype=np.float64)

    def notch_box(self, wall_thickness: float, height: float) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) world corners of the solid block in :attr:`notch`: it reaches half a wall
        thickness into the room beyond the notch's inner edges."""
        if self.notch is None:
            raise ValueError(f"room {self.id} has no notch")
        h = wall_thickness / 2
        x0, y0, x1, y1 = self.rect
        nx0, ny0, nx1, ny1 = self.notch
        lo = [nx0 - h if nx0 > x0 + 1e-9 else nx0, ny0 - h if ny0 > y0 + 1e-9 else ny0, 0.0]
        hi = [nx1 + h if nx1 < x1 - 1e-9 else nx1, ny1 + h if ny1 < y1 - 1e-9 else ny1, height]
        return np.array(lo), np.array(hi)


@dataclass(frozen=True)
class Door:
    """A door opening in the wall between two rooms."""

    id: int
    """Entrance id."""
    rooms: tuple[int, int]
    """The two rooms it connects (lower id first)."""
    normal_axis: str
    """``"x"`` when the wall runs along y (walking through moves in x), else ``"y"``."""
    center: tuple[float, float]
    """Middle of the opening on the wall centreline, world (x, y) metres."""
    width: float
    """Opening width, metres."""
    height: float
    """Opening height, metres."""
    floor_z: float = 0.0
    """Height of the floor the door stands on, metres (0 on the ground floor)."""

    @property
    def along(self) -> tuple[float, float]:
        """Interval of the opening along the wall, metres."""
        c = self.center[1] if self.normal_axis == "x" else self.center[0]
        return (round(c - self.width / 2, 6), round(c + self.width / 2, 6))

    def opening_box(self, wall_thickness: float) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) world corners of the hole the door cuts through its wall."""
        a0, a1 = self.along
        h = wall_thickness / 2
        if self.normal_axis == "x":
            c = self.center[0]
            return np.array([c - h, a0, self.floor_z]), np.array(
                [c + h, a1, self.floor_z + self.height]
            )
        c = self.center[1]
        return np.array([a0, c - h, self.floor_z]), np.array(
            [a1, c + h, self.floor_z + self.height]
        )

    def approach(self, room: Room, distance: float) -> tuple[float, float]:
        """Point ``distance`` metres from the wall centreline into ``room``, opposite the door."""
        cx, cy = room.center
        x, y = self.center
        if self.normal_axis == "x":
            return (x + distance * (1.0 if cx > x else -1.0), y)
        return (x, y + distance * (1.0 if cy > y else -1.0))


@dataclass(frozen=True)
class Wall:
    """A box of wall, world metres."""

    lo: np.ndarray = field(compare=False)
    """(3,) minimum corner."""
    hi: np.ndarray = field(compare=False)
    """(3,) maximum corner."""
    rooms: tuple[int, ...]
    """Rooms whose faces this box bounds (for visibility culling)."""
    material: str = "wall"
    """``"wall"`` (every face looks like the wall of the room it faces) or ``"structure"``
    (a slab, a flight of stairs, a railing: the top face looks like the floor below it, the
    bottom face like the ceiling, the sides like walls)."""


@dataclass(frozen=True)
class Stairs:
    """A straight flight of stairs from one storey up to the next, through a hole in the slab.

    The flight runs along +y inside its :attr:`rect`; its treads are solid boxes from the lower
    floor up (the depth sees the steps), the last riser arrives on the upper floor at
    ``rect[3]``; the slab above the flight is open over the whole :attr:`rect`.
    """

    id: int
    """Stairs id (0 joins floors 0 and 1, 1 joins floors 1 and 2)."""
    floors: tuple[int, int]
    """(lower, upper) storey."""
    rooms: tuple[int, int]
    """(room the flight starts in, room it arrives in): region ids."""
    rect: tuple[float, float, float, float]
    """(x0, y0, x1, y1) of the flight's footprint and of the hole in the upper slab, metres."""
    z_low: float
    """Floor height of the lower storey, metres."""
    z_high: float
    """Floor height of the upper storey, metres."""
    risers: int
    """Number of risers (the treads are ``risers - 1`` boxes; the last riser is the slab)."""

    @property
    def rise(self) -> float:
        """Height of one riser, metres."""
        return (self.z_high - self.z_low) / self.risers

    @property
    def tread(self) -> float:
        """Depth of one tread along y, metres."""
        return (self.rect[3] - self.rect[1]) / (self.risers - 1)

    def tread_boxes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(lo, hi) world corners of each tread, solid from the lower floor up."""
        x0, y0, x1, _ = self.rect
        out = []
        for i in range(1, self.risers):
            lo = np.array([x0, y0 + (i - 1) * self.tread, self.z_low])
            hi = np.array([x1, y0 + i * self.tread, self.z_low + i * self.rise])
            out.append((lo, hi))
        return out

    def floor_height(self, y: np.ndarray) -> np.ndarray:
        """Height of the walking surface along the flight at world ``y`` (a linear ramp from
        ``rect[1]`` to ``rect[3]``, the lower and upper floors beyond), metres."""
        y0, y1 = self.rect[1], self.rect[3]
        s = np.clip((np.asarray(y, dtype=np.float64) - y0) / (y1 - y0), 0.0, 1.0)
        return cast(np.ndarray, self.z_low + s * (self.z_high - self.z_low))


@dataclass
class FloorPlan:
    """Rooms, doors and wall boxes of one apartment."""

    rooms: list[Room]
    doors: list[Door]
    walls: list[Wall]
    outer: tuple[float, float, float, float]
    """(x0, y0, x1, y1) of the apartment at the outer wall centrelines."""


_Rect = tuple[float, float, float, float]
"""(x0, y0, x1, y1), metres."""
_Edge = tuple[str, float, float, float]
"""(normal axis, line coordinate, lo, hi) of a boundary two rectangles share, metres."""


def _split(
    rng: np.random.Generator, n: int, width: float, depth: float, min_side: float
) -> list[_Rect] | None:
    rects: list[_Rect] = [(0.0, 0.0, width, depth)]
    while len(rects) < n:
        splittable = [
            i
            for i, (x0, y0, x1, y1) in enumerate(rects)
            if max(x1 - x0, y1 - y0) >= 2 * min_side + GRID
        ]
        if not splittable:
            return None
        areas = np.array(
            [(rects[i][2] - rects[i][0]) * (rects[i][3] - rects[i][1]) for i in splittable]
        )
        weights = areas**2 / np.sum(areas**2)
        i = splittable[int(rng.choice(len(splittable), p=weights))]
        x0, y0, x1, y1 = rects.pop(i)
        along_x = (x1 - x0) >= (y1 - y0)
        lo, hi = (x0, x1) if along_x else (y0, y1)
        length = hi - lo
        frac = float(rng.uniform(0.35, 0.65))
        cut = _snap(lo + np.clip(frac * length, min_side, length - min_side))
        if cut - lo < min_side - 1e-9:
            cut = _snap(lo + min_side + GRID / 2)
        if hi - cut < min_side - 1e-9:
            cut = _snap(hi - min_side - GRID / 2)
        if cut - lo < min_side - 1e-9 or hi - cut < min_side - 1e-9:
            return None
        if along_x:
            rects += [(x0, y0, cut, y1), (cut, y0, x1, y1)]
        else:
            rects += [(x0, y0, x1, cut), (x0, cut, x1, y1)]
    return rects


def _rounded(rect: _Rect) -> _Rect:
    """``rect`` with its coordinates rounded to micrometres."""
    x0, y0, x1, y1 = rect
    return (round(x0, 6), round(y0, 6), round(x1, 6), round(y1, 6))


def _shared_edge(a: _Rect, b: _Rect) -> _Edge | None:
    """(normal_axis, line coordinate, lo, hi) of the boundary two rectangles share, if any."""
    ax0, ay0, ax1, ay1 = a
    bx0, by0, bx1, by1 = b
    for c_a, c_b, axis in ((ax1, bx0, "x"), (bx1, ax0, "x"), (ay1, by0, "y"), (by1, ay0, "y")):
        if abs(c_a - c_b) < 1e-6:
            lo, hi = (
                (max(ay0, by0), min(ay1, by1)) if axis == "x" else (max(ax0, bx0), min(ax1, bx1))
            )
            if hi - lo > 1e-6:
                return axis, c_a, lo, hi
    return None


def _door_walls(rects: list[_Rect], min_overlap: float) -> dict[tuple[int, int], _Edge]:
    """(i, j) -> the wall rooms i < j share, where it is long enough for a door."""
    edges: dict[tuple[int, int], _Edge] = {}
    for i in range(len(rects)):
        for j in range(i + 1, len(rects)):
            e = _shared_edge(rects[i], rects[j])
            if e is not None and e[3] - e[2] >= min_overlap - 1e-9:
                edges[(i, j)] = e
    return edges


def _connected(n: int, edges: dict[tuple[int, int], _Edge]) -> bool:
    """Whether the ``n`` rooms are one piece through ``edges``."""
    seen, stack = {0}, [0]
    while stack:
        k = stack.pop()
        for i, j in edges:
            for a, b in ((i, j), (j, i)):
                if a == k and b not in seen:
                    seen.add(b)
                    stack.append(b)
    return len(seen) >= n


_DUPLICATES = ("bedroom", "bathroom", "office", "kitchen")
"""Room types repeated, in this order, when ``SyntheticConfig.duplicate_rooms`` asks for it."""


def _assign_types(rng: np.random.Generator, rects: list[_Rect], duplicates: int = 0) -> list[str]:
    n = len(rects)
    extra = [t for t in ROOM_TYPES if t not in CORE_ROOMS]
    offices = max(0, n - len(ROOM_TYPES) - duplicates)  # beyond 8 rooms: an office floor
    chosen = list(CORE_ROOMS[:n]) + [
        extra[i]
        for i in rng.permutation(len(extra))[: max(0, n - len(CORE_ROOMS) - duplicates - offices)]
    ]
    chosen += [_DUPLICATES[k % len(_DUPLICATES)] for k in range(duplicates)]
    chosen += ["office"] * offices
    score = {t: ROOM_SIZE_PREFERENCE.get(t, 0.5) + float(rng.uniform(-0.2, 0.2)) for t in chosen}
    by_size = sorted(
        range(n), key=lambda i: -(rects[i][2] - rects[i][0]) * (rects[i][3] - rects[i][1])
    )
    types = sorted(chosen, key=lambda t: -score[t])
    out = [""] * n
    for i, t in zip(by_size, types, strict=True):
        out[i] = t
    return out


def _spanning_doors(
    rng: np.random.Generator,
    n: int,
    edges: dict[tuple[int, int], _Edge],
    labels: list[str],
    extra: int,
) -> list[tuple[int, int]]:
    """Random spanning tree over the adjacency (Kruskal), plus up to ``extra`` more edges.

    Edge weights make wet rooms and bedrooms / offices leaves where the plan allows, and the
    hallway and living room the hubs; extra doors never open into those quiet rooms."""
    private = {"bathroom", "laundry room"}
    quiet = {"bedroom", "office"}
    hubs = {"hallway", "living room"}
    weights = {}
    for i, j in edges:
        w = float(rng.uniform(0, 1))
        if labels[i] in private or labels[j] in private:
            w += 1.0
        if labels[i] in quiet or labels[j] in quiet:
            w += 0.5
        if labels[i] in hubs or labels[j] in hubs:
            w -= 0.4
        weights[(i, j)] = w
    parent = list(range(n))

    def find(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    tree = []
    for e in sorted(edges, key=lambda e: weights[e]):
        ri, rj = find(e[0]), find(e[1])
        if ri != rj:
            parent[ri] = rj
            tree.append(e)
    rest = [
        e
        for e in sorted(edges)
        if e not in tree and not ({labels[e[0]], labels[e[1]]} & (private | quiet))
    ]
    order: list[int] = rng.permutation(len(rest)).tolist() if rest else []
    return tree + [rest[k] for k in order[:extra]]


def _build_walls(rooms: list[Room], doors: list[Door], t: float, height: float) -> list[Wall]:
    lines: dict[tuple[str, float], list[tuple[float, float, int]]] = {}
    for r in rooms:
        x0, y0, x1, y1 = r.rect
        for axis, c, lo, hi in (
            ("x", x0, y0, y1),
            ("x", x1, y0, y1),
            ("y", y0, x0, x1),
            ("y", y1, x0, x1),
        ):
            lines.setdefault((axis, round(c, 6)), []).append((lo, hi, r.id))
    walls: list[Wall] = []
    h = t / 2

    def box(
        axis: str, c: float, a0: float, a1: float, z0: float, z1: float, owners: set[int]
    ) -> Wall:
        if axis == "x":  # wall runs along y at x = c
            lo, hi = np.array([c - h, a0, z0]), np.array([c + h, a1, z1])
        else:
            lo, hi = np.array([a0, c - h, z0]), np.array([a1, c + h, z1])
        return Wall(lo, hi, tuple(sorted(owners)))

    for (axis, c), intervals in sorted(lines.items()):
        intervals.sort()
        merged: list[list[float]] = []
        for lo, hi, _ in intervals:
            if merged and lo <= merged[-1][1] + 1e-6:
                merged[-1][1] = max(merged[-1][1], hi)
            else:
                merged.append([lo, hi])
        line_doors = sorted(
            (
                d
                for d in doors
                if d.normal_axis == axis
                and abs((d.center[0] if axis == "x" else d.center[1]) - c) < 1e-6
            ),
            key=lambda d: d.along[0],
        )
        for s0, s1 in merged:
            cuts = [d.along for d in line_doors if d.along[0] > s0 and d.along[1] < s1]
            pieces = []
            start, start_ext = s0, -h
            for a0, a1 in cuts:
                pieces.append((start + start_ext, a0))
                start, start_ext = a1, 0.0
            pieces.append((start + start_ext, s1 + h))
            for p0, p1 in pieces:
                owners = {rid for lo, hi, rid in intervals if min(hi, p1) - max(lo, p0) > 1e-6}
                walls.append(box(axis, c, p0, p1, 0.0, height, owners))
        for d in line_doors:
            a0, a1 = d.along
            walls.append(box(axis, c, a0, a1, d.height, height, set(d.rooms)))
    return walls


def _draw_notch(
    rng: np.random.Generator, room: Room, doors: list[Door], config: SyntheticConfig
) -> tuple[float, float, float, float] | None:
    """A corner of ``room`` to cut off (an L), 30-45 % of each side, leaving arms of at least
    1.5 m, with no door of the room within 0.3 m of the two walls it takes; None when no
    corner is free of doors."""
    x0, y0, x1, y1 = room.rect
    w, d = x1 - x0, y1 - y0
    nw = _snap(float(rng.uniform(0.3, 0.45)) * w)
    nd = _snap(float(rng.uniform(0.3, 0.45)) * d)
    first = int(rng.integers(4))
    if nw < 0.6 or nd < 0.6 or w - nw < 1.5 or d - nd < 1.5:
        return None
    h = config.wall_thickness / 2
    keep = 0.3 + h
    for k in range(4):
        corner = (first + k) % 4  # 0 bottom-left, 1 bottom-right, 2 top-right, 3 top-left
        qx0, qx1 = (x0, x0 + nw) if corner in (0, 3) else (x1 - nw, x1)
        qy0, qy1 = (y0, y0 + nd) if corner in (0, 1) else (y1 - nd, y1)
        notch = (round(qx0, 6), round(qy0, 6), round(qx1, 6), round(qy1, 6))
        side_x = x0 if corner in (0, 3) else x1  # the wall along y the notch takes
        side_y = y0 if corner in (0, 1) else y1  # the wall along x
        clash = False
        for door in doors:
            if room.id not in door.rooms:
                continue
            a0, a1 = door.along
            if door.normal_axis == "x" and abs(door.center[0] - side_x) < 1e-6:
                clash |= a1 > qy0 - keep and a0 < qy1 + keep
            if door.normal_axis == "y" and abs(door.center[1] - side_y) < 1e-6:
                clash |= a1 > qx0 - keep and a0 < qx1 + keep
        if not clash:
            return notch
    return None


def make_floor_plan(config: SyntheticConfig, rng: np.random.Generator) -> FloorPlan:
    """Draw a connected floor plan of ``config.rooms`` rooms.

    Raises ``RuntimeError`` when no valid plan turns up in 200 tries (only for configs whose
    area cannot hold the rooms).
    """
    n = config.rooms
    t = config.wall_thickness
    corner = config.corner_margin
    min_overlap = config.door_width + 2 * (corner + t / 2)
    # the hard options draw from their own stream: the default apartments stay as they were
    hard_rng = np.random.default_rng(np.random.SeedSequence([int(config.seed), 3]))
    for _ in range(200):
        area = float(np.clip(n * rng.uniform(*config.area_per_room), *config.area_range()))
        aspect = float(rng.uniform(1.0, 1.6))
        width = _snap(np.sqrt(area * aspect))
        depth = _snap(area / width)
        rects = _split(rng, n, width, depth, config.min_room_side)
        if rects is None:
            continue
        rects.sort(key=lambda r: (r[1], r[0]))
        edges = _door_walls(rects, min_overlap)
        if not _connected(len(rects), edges):
            continue
        labels = _assign_types(rng, rects, config.duplicate_rooms)
        rooms = [Room(i, labels[i], _rounded(rects[i])) for i in range(n)]
        pairs = _spanning_doors(rng, n, edges, labels, config.extra_doors)
        open_pair = None
        if config.open_plan:
            kl = [
                e
                for e in sorted(edges)
                if {labels[e[0]], labels[e[1]]} == {"kitchen", "living room"}
            ]
            if kl:
                open_pair = kl[0]
                if open_pair not in pairs:
                    pairs.append(open_pair)
        doors = []
        for k, (i, j) in enumerate(sorted(pairs)):
            axis, c, lo, hi = edges[(i, j)]
            door_w = config.door_width
            if (i, j) == open_pair:  # most of the shared wall, centred on it
                door_w = _snap(min(hi - lo - 2 * (corner + t / 2), 3.5))
            elif (
                config.double_door_fraction > 0 and hard_rng.random() < config.double_door_fraction
            ):
                door_w = _snap(min(config.double_door_width, hi - lo - 2 * (corner + t / 2)))
                door_w = max(door_w, config.door_width)
            m = corner + t / 2 + door_w / 2
            if (i, j) == open_pair:
                along = _snap((lo + hi) / 2)
            elif corner < _CORNER_MARGIN and hard_rng.random() < 0.5:
                along = lo + m if hard_rng.random() < 0.5 else hi - m  # by a corner
                along = _snap(along)
            elif hi - m > lo + m:
                along = _snap(float(rng.uniform(lo + m, hi - m)))
            else:  # the door fills the wall to its margins (equal up to rounding)
                rng.uniform()  # the draw the other branch takes: the stream stays the same
                along = _snap((lo + hi) / 2)
            along = min(max(along, _snap(lo + m + GRID / 2)), _snap(hi - m - GRID / 2))
            center = (c, along) if axis == "x" else (along, c)
            doors.append(
                Door(
                    k,
                    (i, j),
                    axis,
                    (round(center[0], 6), round(center[1], 6)),
                    door_w,
                    config.door_height,
                )
            )
        walls = _build_walls(rooms, doors, t, config.wall_height)
        if config.l_shaped_fraction > 0:
            for room in rooms:
                if hard_rng.random() < config.l_shaped_fraction:
                    room.notch = _draw_notch(hard_rng, room, doors, config)
                    if room.notch is not None:
                        box_lo, box_hi = room.notch_box(t, config.wall_height)
                        walls.append(Wall(box_lo, box_hi, (room.id,)))
        return FloorPlan(rooms, doors, walls, (0.0, 0.0, width, depth))
    raise RuntimeError(
        f"could not draw a floor plan of {n} rooms with sides >= {config.min_room_side} m "
        f"within {config.area_range()} m²; raise total_area or lower min_room_side"
    )
