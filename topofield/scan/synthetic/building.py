"""A synthetic building: two or three storeys stacked, each its own apartment, joined by stairs.

Every storey has the same footprint: a rectangle split into ``config.rooms - 1`` rooms
(:mod:`~topofield.scan.synthetic.floorplan`'s recursive splits, doors on a spanning tree) and,
along its +x side, a hallway that runs the whole depth and holds the stairs. Storey ``k``
stands at ``z = k * storey_height``; between storeys lies a slab (``storey_height -
wall_height`` thick). A straight flight of stairs (``risers`` solid treads, the depth sees the
steps) rises along +y in a lane of the hallway from storey ``k`` to ``k + 1`` through a hole
in the slab; on the upper storey a railing guards the hole. With three storeys the second
flight takes the lane beside the first. The camera tours storey 0 like an apartment, walks to
the foot of the stairs, climbs them (its height rising with the steps), tours storey 1 from its
hallway, and so on (:func:`plan_building_trajectory`).

The ground floor's rooms are the apartment's core rooms (kitchen, bathroom, living room,
bedroom, then others); upper storeys hold bedrooms, bathrooms, an office and so on.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.ndimage import gaussian_filter1d

from topofield.scan.synthetic.apartment import Apartment, rng_stream
from topofield.scan.synthetic.config import SyntheticConfig
from topofield.scan.synthetic.floorplan import (
    _DUPLICATES,
    GRID,
    Door,
    Room,
    Stairs,
    Wall,
    _build_walls,
    _connected,
    _door_walls,
    _rounded,
    _snap,
    _spanning_doors,
    _split,
)
from topofield.scan.synthetic.furnish import SceneObject, furnish_room
from topofield.scan.synthetic.plausibility import CORE_ROOMS, ROOM_SIZE_PREFERENCE, ROOM_TYPES
from topofield.scan.synthetic.trajectory import (
    _DT,
    Leg,
    _GridPlanner,
    _timeline,
    camera_pose,
    plan_path,
)

__all__ = ["BuildingWalk", "generate_building", "plan_building_trajectory"]

_RISER = 0.1875
"""Target riser height, metres (16 risers for a 3 m storey)."""
_TREAD = 0.25
"""Tread depth, metres."""
_FOOT = 1.0
"""Floor before the first tread (y from the hallway's inner face), metres."""
_ARRIVAL = 1.3
"""Least floor beyond the last riser, metres."""
_WALKWAY = 1.15
"""Width of the hallway's walkway beside the stairs, metres."""
_RAILING = (0.05, 1.0)
"""Thickness and height of the railing round a hole in a slab, metres."""
_STAIR_SPEED = 0.5
"""Walking speed on the stairs, as a share of ``SyntheticConfig.speed``."""
_UPPER_TYPES = (
    "bedroom",
    "bathroom",
    "office",
    "bedroom",
    "laundry room",
    "dining room",
    "living room",
)
"""Room types of an upper storey, in the order a storey of more rooms adds them."""


def _storey_types(
    rng: np.random.Generator, rects: list[tuple[float, float, float, float]], floor: int
) -> list[str]:
    """Room types of one storey's rooms (the hallway excluded), bigger types in bigger rooms."""
    n = len(rects)
    if floor == 0:
        extra = [t for t in ROOM_TYPES if t not in CORE_ROOMS and t != "hallway"]
        chosen = list(CORE_ROOMS[:n]) + [
            extra[i] for i in rng.permutation(len(extra))[: max(0, n - len(CORE_ROOMS))]
        ]
        chosen += [_DUPLICATES[k % len(_DUPLICATES)] for k in range(n - len(chosen))]
    else:
        chosen = [_UPPER_TYPES[k % len(_UPPER_TYPES)] for k in range(n)]
    score = [ROOM_SIZE_PREFERENCE.get(t, 0.5) + float(rng.uniform(-0.2, 0.2)) for t in chosen]
    by_size = sorted(
        range(n), key=lambda i: -(rects[i][2] - rects[i][0]) * (rects[i][3] - rects[i][1])
    )
    types = [chosen[k] for k in sorted(range(n), key=lambda k: -score[k])]
    out = [""] * n
    for i, t in zip(by_size, types, strict=True):
        out[i] = t
    return out


def _shifted(lo: np.ndarray, hi: np.ndarray, dz: float) -> tuple[np.ndarray, np.ndarray]:
    off = np.array([0.0, 0.0, dz])
    return lo + off, hi + off


def _storey(
    config: SyntheticConfig,
    rng: np.random.Generator,
    floor: int,
    size: tuple[float, float],
    hall_width: float,
    first_room: int,
    first_door: int,
) -> tuple[list[Room], list[Door]] | None:
    """Rooms (the hallway last) and doors of one storey; None when the split fails."""
    width, depth = size
    n = config.rooms - 1
    t = config.wall_thickness
    corner = config.corner_margin
    min_overlap = config.door_width + 2 * (corner + t / 2)
    split = _split(rng, n, width, depth, config.min_room_side)
    if split is None:
        return None
    split.sort(key=lambda r: (r[1], r[0]))
    rects = [*split, (width, 0.0, round(width + hall_width, 6), depth)]
    edges = _door_walls(rects, min_overlap)
    if not _connected(n + 1, edges):
        return None
    labels = [*_storey_types(rng, split, floor), "hallway"]
    z = float(floor * config.storey_height)
    rooms = [Room(first_room + i, labels[i], _rounded(rects[i]), floor=floor) for i in range(n + 1)]
    pairs = _spanning_doors(rng, n + 1, edges, labels, config.extra_doors)
    doors = []
    for k, (i, j) in enumerate(sorted(pairs)):
        axis, c, lo, hi = edges[(i, j)]
        m = corner + t / 2 + config.door_width / 2
        along = (
            _snap(float(rng.uniform(lo + m, hi - m))) if hi - m > lo + m else _snap((lo + hi) / 2)
        )
        along = min(max(along, _snap(lo + m + GRID / 2)), _snap(hi - m - GRID / 2))
        center = (c, along) if axis == "x" else (along, c)
        doors.append(
            Door(
                first_door + k,
                (first_room + i, first_room + j),
                axis,
                (round(center[0], 6), round(center[1], 6)),
                config.door_width,
                config.door_height,
                floor_z=z,
            )
        )
    return rooms, doors


def generate_building(config: SyntheticConfig) -> Apartment:
    """Draw a building of ``config.floors`` storeys (no rendering): rooms, doors, walls,
    furniture, slabs, stairs and railings, as one :class:`Apartment` whose rooms carry their
    storey. Deterministic per ``config.seed``.

    Raises ``RuntimeError`` when no layout turns up in 200 tries.
    """
    if config.floors < 2:
        raise ValueError("generate_building needs floors >= 2; generate_apartment draws one floor")
    t = config.wall_thickness
    h_storey = config.storey_height
    lanes = config.floors - 1
    hall_width = _snap(_WALKWAY + lanes * config.stair_width + t)
    risers = max(4, round(h_storey / _RISER))
    run = round((risers - 1) * _TREAD, 6)
    y_foot = round(t / 2 + _FOOT, 6)
    rng = rng_stream(config.seed, 0)
    frng = rng_stream(config.seed, 1)
    for _ in range(200):
        area = float(
            np.clip((config.rooms - 1) * rng.uniform(*config.area_per_room), *config.total_area)
        )
        aspect = float(rng.uniform(1.0, 1.6))
        width = _snap(np.sqrt(area * aspect))
        depth = _snap(area / width)
        need = y_foot + run + _ARRIVAL + t / 2
        if depth < need:
            depth = _snap(need + GRID / 2)
            width = _snap(max(area / depth, 2 * config.min_room_side))
        rooms: list[Room] = []
        doors: list[Door] = []
        for floor in range(config.floors):
            storey = None
            for _ in range(50):
                storey = _storey(
                    config, rng, floor, (width, depth), hall_width, len(rooms), len(doors)
                )
                if storey is not None:
                    break
            if storey is None:
                break
            rooms += storey[0]
            doors += storey[1]
        else:
            break
    else:
        raise RuntimeError(
            f"could not draw a building of {config.floors} storeys of {config.rooms} rooms"
        )
    outer = (0.0, 0.0, round(width + hall_width, 6), depth)
    halls = [
        next(r for r in rooms if r.floor == k and r.label == "hallway")
        for k in range(config.floors)
    ]
    walls: list[Wall] = []
    objects: list[SceneObject] = []
    for floor in range(config.floors):
        z = float(floor * h_storey)
        here = [r for r in rooms if r.floor == floor]
        storey_doors = [d for d in doors if d.floor_z == z]
        # the plan's walls stand on z = 0: lift them (door openings too) to the storey
        flat = [
            Door(d.id, d.rooms, d.normal_axis, d.center, d.width, d.height) for d in storey_doors
        ]
        for w in _build_walls(here, flat, t, config.wall_height):
            walls.append(Wall(*_shifted(w.lo, w.hi, z), w.rooms))
        for room in here:
            if room.label == "hallway":
                x0, y0, _, y1 = room.interior(t)
                room.hub = (round(x0 + _WALKWAY / 2, 6), round((y0 + y1) / 2, 6))
                continue
            mine = [d for d in flat if room.id in d.rooms]
            placed, hub = furnish_room(room, mine, config, frng, first_id=len(objects) + 1)
            room.hub = hub
            for o in placed:
                o.parts = [(*_shifted(lo, hi, z), part) for lo, hi, part in o.parts]
            objects += placed
    stairs = []
    for j in range(lanes):
        hall_lo, hall_hi = halls[j], halls[j + 1]
        x1 = round(hall_lo.rect[2] - t / 2 - j * config.stair_width, 6)
        x0 = round(x1 - config.stair_width, 6)
        rect = (x0, y_foot, x1, round(y_foot + run, 6))
        st = Stairs(
            j, (j, j + 1), (hall_lo.id, hall_hi.id), rect, j * h_storey, (j + 1) * h_storey, risers
        )
        stairs.append(st)
        for lo, hi in st.tread_boxes():
            walls.append(Wall(lo, hi, st.rooms, material="structure"))
        thick, tall = _RAILING
        zr = st.z_high
        rails = [((x0, rect[1]), (x0 + thick, rect[3])), ((x0, rect[1]), (x1, rect[1] + thick))]
        if j > 0:  # the lane beside it is floor on the upper storey
            rails.append(((x1 - thick, rect[1]), (x1, rect[3])))
        for (a0, b0), (a1, b1) in rails:
            walls.append(
                Wall(
                    np.array([a0, b0, zr]),
                    np.array([a1, b1, zr + tall]),
                    (hall_hi.id,),
                    "structure",
                )
            )
    # slabs between storeys, open over the flight that comes up through them
    X0, Y0, X1, Y1 = outer[0] - t / 2, outer[1] - t / 2, outer[2] + t / 2, outer[3] + t / 2
    for k in range(1, config.floors):
        st = stairs[k - 1]
        hx0, hy0, hx1, hy1 = st.rect
        z0, z1 = (k - 1) * h_storey + config.wall_height, k * h_storey
        owners = tuple(r.id for r in rooms if r.floor in (k - 1, k))
        for (a0, b0), (a1, b1) in (
            ((X0, Y0), (hx0, Y1)),
            ((hx1, Y0), (X1, Y1)),
            ((hx0, Y0), (hx1, hy0)),
            ((hx0, hy1), (hx1, Y1)),
        ):
            if a1 - a0 > 1e-9 and b1 - b0 > 1e-9:
                walls.append(
                    Wall(np.array([a0, b0, z0]), np.array([a1, b1, z1]), owners, "structure")
                )
    return Apartment(config, rooms, doors, walls, objects, outer, stairs)


@dataclass
class BuildingWalk:
    """The camera's walk through a building."""

    poses: np.ndarray
    """(F, 4, 4) camera-to-world poses, OpenCV axes."""
    floor: np.ndarray
    """(F,) storey the camera stands on (the band of the ground under it)."""
    stairs: np.ndarray
    """(F,) id of the flight the camera is on, -1 off the stairs."""


def plan_building_trajectory(apartment: Apartment, config: SyntheticConfig) -> BuildingWalk:
    """``config.frames`` poses along a tour of every storey, climbing the stairs between them.

    Each storey is toured like an apartment (:func:`~topofield.scan.synthetic.trajectory.
    plan_path`, from its hallway); the walk then goes to the foot of the flight, up its middle
    (the camera ``config.camera_height`` above the steps' ramp) and on from its head. Off the
    stairs every position lies on a free cell of its storey's occupancy grid, at least 0.1 m
    from any obstacle.
    """
    h_storey = config.storey_height
    xs, yaws, zs, floors, climbs = [], [], [], [], []
    cur_yaw: float | None = None
    head: np.ndarray | None = None
    for k in range(apartment.floors):
        legs, grid = plan_path(apartment, config, floor=k)
        planner = _GridPlanner(grid)

        def walk(a: np.ndarray, b: np.ndarray, planner: _GridPlanner = planner) -> np.ndarray:
            src = planner.cell_index((float(a[0]), float(a[1])))
            dst = planner.cell_index((float(b[0]), float(b[1])))
            return np.concatenate([[a], planner.pull(planner.path(src, dst))[1:-1], [b]])

        start = next(r for r in apartment.rooms if r.id == legs[0][1])
        tour: list[Leg] = []
        if head is not None:
            tour.append(("move", walk(head, np.array(start.hub))))
        tour += legs
        if k < apartment.floors - 1:
            st = apartment.stairs[k]
            cx = (st.rect[0] + st.rect[2]) / 2
            foot = np.array([cx, (st.rect[1] + config.wall_thickness / 2) / 2 + 0.1])
            tour.append(("move", walk(_end_of(tour, apartment), foot)))
        xy, yaw = _timeline(tour, apartment, config, start_yaw=cur_yaw)
        cur_yaw = float(yaw[-1])
        xs.append(xy)
        yaws.append(yaw)
        zs.append(np.full(len(xy), k * h_storey))
        floors.append(np.full(len(xy), k))
        climbs.append(np.full(len(xy), -1))
        if k < apartment.floors - 1:
            head = np.array([cx, st.rect[3] + 0.6])
            slower = replace(config, speed=config.speed * _STAIR_SPEED)
            xy, yaw = _timeline([("move", np.stack([foot, head]))], apartment, slower, cur_yaw)
            cur_yaw = float(yaw[-1])
            xs.append(xy)
            yaws.append(yaw)
            zs.append(st.floor_height(xy[:, 1]))
            floors.append(np.where(xy[:, 1] > st.rect[3], k + 1, k))
            climbs.append(np.full(len(xy), st.id))
    xy, yaw, z = np.concatenate(xs), np.concatenate(yaws), np.concatenate(zs)
    floor, climb = np.concatenate(floors), np.concatenate(climbs)
    checks = [apartment.occupancy(floor=k).inflated(0.1) for k in range(apartment.floors)]
    sigma = config.smoothing_s / _DT
    while True:
        if sigma > 0.5:
            sxy = gaussian_filter1d(xy, sigma, axis=0, mode="nearest")
            syaw = gaussian_filter1d(yaw, sigma, mode="nearest")
        else:
            sxy, syaw = xy, yaw
        ok = all(
            checks[k].is_free(sxy[(floor == k) & (climb < 0)]).all()
            for k in range(apartment.floors)
        )
        if sigma <= 0.5 or ok:
            break
        sigma /= 2
    # the ground under the camera: its storey's floor, and on a flight the steps' ramp where
    # the smoothed walk goes
    sz = z.copy()
    for st in apartment.stairs:
        on_flight = climb == st.id
        sz[on_flight] = st.floor_height(sxy[on_flight, 1])
    n = len(sxy)
    t = (np.arange(config.frames) + 0.5) * (n - 1) / config.frames
    fx = np.interp(t, np.arange(n), sxy[:, 0])
    fy = np.interp(t, np.arange(n), sxy[:, 1])
    fz = np.interp(t, np.arange(n), sz)
    fyaw = np.interp(t, np.arange(n), syaw)
    pitch = np.radians(config.pitch_deg)
    poses = np.stack(
        [
            camera_pose(x, y, zz + config.camera_height, a, pitch)
            for x, y, zz, a in zip(fx, fy, fz, fyaw, strict=True)
        ]
    )
    nearest = np.clip(np.round(t).astype(np.int64), 0, n - 1)
    on = np.full(config.frames, -1, dtype=np.int64)
    for st in apartment.stairs:
        x0, y0, x1, y1 = st.rect
        inside = (fx >= x0) & (fx <= x1) & (fy >= y0) & (fy <= y1) & (climb[nearest] == st.id)
        on[inside] = st.id
    bands = [apartment.floor_band(k)[1] for k in range(apartment.floors - 1)]
    return BuildingWalk(poses, np.searchsorted(np.array(bands), fz, side="right"), on)


def _end_of(legs: list[Leg], apartment: Apartment) -> np.ndarray:
    """Where a list of legs leaves the camera, world (x, y)."""
    kind, data = legs[-1]
    if kind == "spin":
        room = next(r for r in apartment.rooms if r.id == int(data))
        return np.array(room.hub)
    return np.asarray(np.asarray(data)[-1], dtype=np.float64)
