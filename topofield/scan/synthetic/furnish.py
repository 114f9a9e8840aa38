"""Furniture placement: per room, draw classes from the plausibility table and place them.

Every placement must keep, inside the room: (1) no overlap with other objects' 3D boxes (nor
with the solid corner of an L-shaped room),
(2) a keep-out zone in front of every door, (3) every door reachable from a free look-around
point ("hub") for a robot of ``walk_radius``, and the hub ``hub_clearance`` metres from
everything. Checks (3) run on a 5 cm grid of the room's floor aligned with the occupancy grid.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import cast

import numpy as np
from scipy import ndimage

from topofield.scan.synthetic.config import SyntheticConfig
from topofield.scan.synthetic.floorplan import GRID, Door, Room
from topofield.scan.synthetic.looks import DEFAULT_LOOK, OBJECT_LOOKS, Look, jitter
from topofield.scan.synthetic.objects import (
    OBJECT_SPECS,
    LocalPart,
    build_shape,
    footprint_size,
    local_extent,
    place_parts,
)
from topofield.scan.synthetic.plausibility import FURNITURE

__all__ = ["OBSTACLE_BAND", "SceneObject", "furnish_room"]

OBSTACLE_BAND = (0.05, 1.5)
"""Heights (metres) at which anything blocks the robot (and counts as occupied)."""

_GAP = 0.02
"""Least gap between the 3D boxes of two objects, metres."""

_FILLERS = (
    "plant",
    "picture",
    "lamp",
    "cabinet",
    "shelf",
    "rug",
    "mirror",
    "basket",
    "coat rack",
    "chair",
)
"""Classes tried (when the room's table has them) to reach the fewest objects per room."""


@dataclass
class SceneObject:
    """One placed object instance: a union of world boxes with looks per part."""

    instance_id: int
    """Unique id (> 0) in the instance masks."""
    label: str
    """Object class."""
    room_id: int
    """Room (region) that holds it."""
    facing: str
    """World direction its front points to (``+x``, ``-x``, ``+y``, ``-y``)."""
    parts: list[tuple[np.ndarray, np.ndarray, str]]
    """World boxes ``(lo (3,), hi (3,), part_name)``, metres."""
    looks: dict[str, Look] = field(default_factory=dict)
    """Part name -> look of this instance."""

    @property
    def bbox_min(self) -> np.ndarray:
        return cast(np.ndarray, np.min([p[0] for p in self.parts], axis=0))

    @property
    def bbox_max(self) -> np.ndarray:
        return cast(np.ndarray, np.max([p[1] for p in self.parts], axis=0))

    def look(self, part: str) -> Look:
        return self.looks.get(part, DEFAULT_LOOK)


_FALLBACK = {"near": "wall", "beside": "wall", "front": "free", "free": "wall"}
"""Placement tried for the last third of the attempts when the preferred one found no spot."""

_SIDES = ("xmin", "xmax", "ymin", "ymax")
_SIDE_FACING = {"xmin": "+x", "xmax": "-x", "ymin": "+y", "ymax": "-y"}
_OPPOSITE = {"+x": "-x", "-x": "+x", "+y": "-y", "-y": "+y"}
_TARGET_GAP = {"front": (0.35, 0.5), "beside": (0.03, 0.1)}
"""Range of the gap (metres) to the target of a "front" or "beside" placement."""


class _RoomState:
    """Interior, keep-outs, placed boxes and the walkability grid of one room being furnished."""

    def __init__(self, room: Room, doors: list[Door], config: SyntheticConfig) -> None:
        self.room = room
        self.config = config
        self.interior = room.interior(config.wall_thickness)
        x0, y0, x1, y1 = self.interior
        self.nx = round((x1 - x0) / GRID)
        self.ny = round((y1 - y0) / GRID)
        self.occ = np.zeros((self.ny, self.nx), dtype=bool)
        self.boxes: list[tuple[np.ndarray, np.ndarray]] = []
        self.keepouts: list[tuple[np.ndarray, np.ndarray]] = []
        self.approach_cells: list[tuple[int, int]] = []
        self.r_cells = int(np.ceil(config.walk_radius / GRID - 1e-9))
        self.hub_cells = config.hub_clearance / GRID
        h = config.wall_thickness / 2
        if room.notch is not None:  # the solid corner of an L-shaped room: nothing goes there
            box_lo, box_hi = room.notch_box(config.wall_thickness, config.wall_height)
            self.boxes.append((box_lo, box_hi))
            self.occ[self.raster(box_lo, box_hi)] = True
        for d in doors:
            a0, a1 = d.along
            a0, a1 = a0 - 0.15, a1 + 0.15
            depth = config.door_clearance
            if d.normal_axis == "x":
                c = d.center[0]
                if abs(c - x0) < abs(c - x1):
                    lo, hi = (x0, a0, 0.0), (x0 + depth, a1, config.wall_height)
                else:
                    lo, hi = (x1 - depth, a0, 0.0), (x1, a1, config.wall_height)
            else:
                c = d.center[1]
                if abs(c - y0) < abs(c - y1):
                    lo, hi = (a0, y0, 0.0), (a1, y0 + depth, config.wall_height)
                else:
                    lo, hi = (a0, y1 - depth, 0.0), (a1, y1, config.wall_height)
            self.keepouts.append((np.array(lo), np.array(hi)))
            ax, ay = d.approach(room, h + config.door_clearance / 2)
            self.approach_cells.append(self.cell(ax, ay))

    def cell(self, x: float, y: float) -> tuple[int, int]:
        x0, y0, _, _ = self.interior
        ix = int(np.clip(np.floor((x - x0) / GRID), 0, self.nx - 1))
        iy = int(np.clip(np.floor((y - y0) / GRID), 0, self.ny - 1))
        return iy, ix

    def side_interval(self, side: str) -> tuple[float, float]:
        x0, y0, x1, y1 = self.interior
        return (y0, y1) if side in ("xmin", "xmax") else (x0, x1)

    def wall_origin(self, side: str, s: float, size: tuple[float, float]) -> tuple[float, float]:
        """Footprint min corner of an object of world ``size`` with its back on ``side`` at
        position ``s`` along the wall."""
        x0, y0, x1, y1 = self.interior
        sx, sy = size
        if side == "xmin":
            return (x0, s)
        if side == "xmax":
            return (x1 - sx, s)
        if side == "ymin":
            return (s, y0)
        return (s, y1 - sy)

    def raster(self, lo: np.ndarray, hi: np.ndarray) -> tuple[slice, slice]:
        x0, y0, _, _ = self.interior
        ix0 = max(0, int(np.floor((lo[0] - x0) / GRID + 1e-6)))
        ix1 = min(self.nx, int(np.ceil((hi[0] - x0) / GRID - 1e-6)))
        iy0 = max(0, int(np.floor((lo[1] - y0) / GRID + 1e-6)))
        iy1 = min(self.ny, int(np.ceil((hi[1] - y0) / GRID - 1e-6)))
        return slice(iy0, iy1), slice(ix0, ix1)

    def fits(self, lo: np.ndarray, hi: np.ndarray) -> bool:
        """Inside the interior, no 3D overlap with placed objects or door keep-outs."""
        x0, y0, x1, y1 = self.interior
        if lo[0] < x0 - 1e-9 or lo[1] < y0 - 1e-9 or hi[0] > x1 + 1e-9 or hi[1] > y1 + 1e-9:
            return False
        if hi[2] > self.config.wall_height - 0.05:
            return False
        for blo, bhi in self.boxes + self.keepouts:
            if np.all(lo < bhi + _GAP) and np.all(hi > blo - _GAP):
                return False
        return True

    def walk_ok(self, occ: np.ndarray) -> np.ndarray | None:
        """Hub-candidate mask (cells) when every door is reachable from a free hub, else None."""
        free = np.pad(~occ, 1, constant_values=False)
        dist = ndimage.distance_transform_edt(free)[1:-1, 1:-1]
        walkable = dist > self.r_cells
        labels, _ = ndimage.label(walkable)
        ids = {int(labels[c]) for c in self.approach_cells}
        if len(ids) != 1 or 0 in ids:
            return None
        comp = labels == ids.pop()
        hubs = comp & (dist >= self.hub_cells)
        return hubs if hubs.any() else None

    def try_add(self, lo: np.ndarray, hi: np.ndarray, obstacle: bool) -> bool:
        if not self.fits(lo, hi):
            return False
        if obstacle:
            occ = self.occ.copy()
            occ[self.raster(lo, hi)] = True
            if self.walk_ok(occ) is None:
                return False
            self.occ = occ
        self.boxes.append((lo.copy(), hi.copy()))
        return True

    def hub(self) -> tuple[float, float]:
        hubs = self.walk_ok(self.occ)
        if hubs is None:  # cannot happen: every accepted placement kept a hub
            raise RuntimeError(f"room {self.room.id} lost its free hub")
        iy, ix = np.nonzero(hubs)
        x0, y0, _, _ = self.interior
        cx, cy = self.room.center
        px = x0 + (ix + 0.5) * GRID
        py = y0 + (iy + 0.5) * GRID
        k = int(np.argmin((px - cx) ** 2 + (py - cy) ** 2))
        return (round(float(px[k]), 6), round(float(py[k]), 6))


def _draw_classes(rng: np.random.Generator, room_type: str, lo: int, hi: int) -> list[str]:
    table = FURNITURE.get(room_type, {})
    items: list[tuple[float, float, str]] = []
    for cls, (p, cmin, cmax) in table.items():
        if p >= 1.0 or rng.random() < p:
            for _ in range(int(rng.integers(cmin, cmax + 1))):
                items.append((-p, float(rng.random()), cls))
    items.sort()
    chosen = [c for _, _, c in items[:hi]]
    optional = [c for c, (p, _, _) in table.items() if p < 1.0]
    while len(chosen) < lo and optional:
        probs = np.array([table[c][0] for c in optional])
        chosen.append(optional[int(rng.choice(len(optional), p=probs / probs.sum()))])
    return chosen


def _is_obstacle(lo: np.ndarray, hi: np.ndarray) -> bool:
    return bool(hi[2] > OBSTACLE_BAND[0] and lo[2] < OBSTACLE_BAND[1])


def _candidates(
    state: _RoomState,
    label: str,
    parts: list[LocalPart],
    placed: list[SceneObject],
    rng: np.random.Generator,
) -> Iterator[tuple[str, tuple[float, float, float]]]:
    """Yield candidate (facing, origin (x, y, z)) placements for one object, best kind first."""
    spec = OBJECT_SPECS[label]
    x0, y0, x1, y1 = state.interior
    _, _, height = local_extent(parts)
    targets = [o for o in placed if o.label in spec.targets]
    primary = spec.placement
    if not targets:
        if primary == "beside":
            return  # a nightstand without a bed: leave it out
        primary = {"front": "free", "near": "wall"}.get(primary, primary)
    fallback = _FALLBACK.get(primary, primary)
    lengths = np.array([b - a for a, b in (state.side_interval(s) for s in _SIDES)])

    def wall_spot(side: str, corner: bool) -> tuple[str, tuple[float, float, float]] | None:
        facing = _SIDE_FACING[side]
        size = footprint_size(parts, facing)
        w = size[1] if side in ("xmin", "xmax") else size[0]
        a, b = state.side_interval(side)
        if b - a < w:
            return None
        if corner:
            s = a if rng.random() < 0.5 else b - w
        else:
            s = float(rng.uniform(a, b - w))
        s = round(s, 3)
        ox, oy = state.wall_origin(side, s, size)
        return facing, (ox, oy, 0.0)

    for attempt in range(60):
        kind = primary if attempt < 40 else fallback
        if kind in ("wall", "corner"):
            side = _SIDES[int(rng.choice(4, p=lengths / lengths.sum()))]
            spot = wall_spot(side, corner=(kind == "corner") and attempt < 40)
            if spot is not None:
                yield spot
        elif kind == "hang":
            t = targets[int(rng.integers(len(targets)))] if targets and attempt < 20 else None
            if t is not None:
                side = {"+x": "xmin", "-x": "xmax", "+y": "ymin", "-y": "ymax"}[t.facing]
            else:
                side = _SIDES[int(rng.choice(4, p=lengths / lengths.sum()))]
            facing = _SIDE_FACING[side]
            size = footprint_size(parts, facing)
            w = size[1] if side in ("xmin", "xmax") else size[0]
            a, b = state.side_interval(side)
            if b - a < w:
                continue
            if t is not None:
                tc = (t.bbox_min + t.bbox_max) / 2
                s = (tc[1] if side in ("xmin", "xmax") else tc[0]) - w / 2
            else:
                s = float(rng.uniform(a, b - w))
            s = round(float(np.clip(s, a, b - w)), 3)
            ox, oy = state.wall_origin(side, s, size)
            z = spec.hang_z - height / 2
            if t is not None:
                z = max(z, float(t.bbox_max[2]) + 0.15)
            yield facing, (ox, oy, round(z, 3))
        elif kind == "free" or kind == "floor":
            facing = ("+x", "-x", "+y", "-y")[int(rng.integers(4))]
            sx, sy = footprint_size(parts, facing)
            m = 0.0 if kind == "floor" else 0.25
            if x1 - x0 - 2 * m < sx or y1 - y0 - 2 * m < sy:
                continue
            ox = round(float(rng.uniform(x0 + m, x1 - m - sx)), 3)
            oy = round(float(rng.uniform(y0 + m, y1 - m - sy)), 3)
            yield facing, (ox, oy, 0.0)
        elif kind in ("front", "beside"):
            # facing the way the target faces: centred in front of it, or beside it
            t = targets[int(rng.integers(len(targets)))]
            facing = t.facing
            sx, sy = footprint_size(parts, facing)
            tlo, thi = t.bbox_min, t.bbox_max
            g = float(rng.uniform(*_TARGET_GAP[kind]))
            if kind == "front":
                ox, oy = _in_front(facing, tlo, thi, sx, sy, g)
            else:
                ox, oy = _beside(facing, tlo, thi, sx, sy, g, left=rng.random() < 0.5)
            yield facing, (round(ox, 3), round(oy, 3), 0.0)
        elif kind == "near":
            t = targets[int(rng.integers(len(targets)))]
            tlo, thi = t.bbox_min, t.bbox_max
            # the chair's front faces the target; desks are used from their front only
            dirs = [t.facing] if t.label == "desk" else ["+x", "-x", "+y", "-y"]
            out_dir = dirs[int(rng.integers(len(dirs)))]
            facing = _OPPOSITE[out_dir]
            sx, sy = footprint_size(parts, facing)
            g = float(rng.uniform(0.03, 0.12))
            if out_dir in ("+y", "-y"):
                span = max(0.0, (thi[0] - tlo[0]) - sx)
                ox = (
                    tlo[0] + float(rng.uniform(0, span)) if span > 0 else (tlo[0] + thi[0] - sx) / 2
                )
                oy = thi[1] + g if out_dir == "+y" else tlo[1] - g - sy
            else:
                span = max(0.0, (thi[1] - tlo[1]) - sy)
                oy = (
                    tlo[1] + float(rng.uniform(0, span)) if span > 0 else (tlo[1] + thi[1] - sy) / 2
                )
                ox = thi[0] + g if out_dir == "+x" else tlo[0] - g - sx
            yield facing, (round(ox, 3), round(oy, 3), 0.0)
        else:
            raise ValueError(f"unknown placement {kind!r} for {label!r}")


def _in_front(
    facing: str, tlo: np.ndarray, thi: np.ndarray, sx: float, sy: float, g: float
) -> tuple[float, float]:
    """Origin of an ``sx`` x ``sy`` footprint centred ``g`` in front of the box ``tlo``-``thi``
    that faces ``facing``."""
    cx, cy = ((tlo + thi) / 2)[:2]
    if facing == "+y":
        return cx - sx / 2, thi[1] + g
    if facing == "-y":
        return cx - sx / 2, tlo[1] - g - sy
    if facing == "+x":
        return thi[0] + g, cy - sy / 2
    return tlo[0] - g - sx, cy - sy / 2


def _beside(
    facing: str, tlo: np.ndarray, thi: np.ndarray, sx: float, sy: float, g: float, left: bool
) -> tuple[float, float]:
    """Origin of an ``sx`` x ``sy`` footprint ``g`` to the left (or right) of the box
    ``tlo``-``thi`` that faces ``facing``, flush with its back."""
    if facing in ("+y", "-y"):
        ox = tlo[0] - g - sx if left else thi[0] + g
        oy = tlo[1] if facing == "+y" else thi[1] - sy
    else:
        oy = tlo[1] - g - sy if left else thi[1] + g
        ox = tlo[0] if facing == "+x" else thi[0] - sx
    return ox, oy


_CENTRE_CLASSES = {
    "sofa": ("living room",),
    "bed": ("bedroom",),
    "table": ("kitchen", "dining room"),
}
"""Classes that ``SyntheticConfig.centre_furniture`` stands free in the middle of these rooms
(a sofa, a bed away from the wall, a dining table or kitchen island)."""


def _centre_candidates(
    state: _RoomState, parts: list[LocalPart], rng: np.random.Generator
) -> Iterator[tuple[str, tuple[float, float, float]]]:
    """Placements with the footprint's centre within 0.4 m of the room's middle."""
    x0, y0, x1, y1 = state.interior
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    for _ in range(20):
        facing = ("+x", "-x", "+y", "-y")[int(rng.integers(4))]
        sx, sy = footprint_size(parts, facing)
        ox = cx - sx / 2 + float(rng.uniform(-0.4, 0.4))
        oy = cy - sy / 2 + float(rng.uniform(-0.4, 0.4))
        yield facing, (round(ox, 3), round(oy, 3), 0.0)


def _place_one(
    state: _RoomState,
    label: str,
    placed: list[SceneObject],
    rng: np.random.Generator,
    required: bool = False,
    centre: bool = False,
) -> tuple[str, list[tuple[np.ndarray, np.ndarray, str]]] | None:
    """Place one ``label``; required objects retry with compact shapes and, last, with the
    room's hub clearance relaxed to 75 %. ``centre``: try the room's middle first."""
    draws = 4 if required else 1
    for k in range(draws):
        if required and k == draws - 1:
            state.hub_cells = min(state.hub_cells, 0.75 * state.config.hub_clearance / GRID)
        parts = build_shape(label, rng, state.room.label, compact=k > 0)
        spots = _candidates(state, label, parts, placed, rng)
        if centre:
            spots = itertools.chain(_centre_candidates(state, parts, rng), spots)
        for facing, origin in spots:
            world = place_parts(parts, facing, origin)
            lo = np.min([p[0] for p in world], axis=0)
            hi = np.max([p[1] for p in world], axis=0)
            if state.try_add(lo, hi, _is_obstacle(lo, hi)):
                return facing, world
    return None


def _instance_looks(label: str, rng: np.random.Generator) -> dict[str, Look]:
    brightness = float(rng.uniform(-0.06, 0.06))
    hue = float(rng.uniform(-1.0, 1.0))
    return {
        part: jitter(look, brightness, hue, int(rng.integers(0, 2**20)))
        for part, look in OBJECT_LOOKS.get(label, {}).items()
    }


def furnish_room(
    room: Room, doors: list[Door], config: SyntheticConfig, rng: np.random.Generator, first_id: int
) -> tuple[list[SceneObject], tuple[float, float]]:
    """Place furniture in ``room``; returns the objects (ids from ``first_id``) and the hub."""
    lo, hi = config.objects_per_room
    state = _RoomState(room, doors, config)
    if state.walk_ok(state.occ) is None:
        raise RuntimeError(
            f"room {room.id} ({room.label}) is too small to keep its doors reachable"
        )
    wanted = _draw_classes(rng, room.label, lo, hi)
    wanted.sort(key=lambda c: OBJECT_SPECS[c].priority)
    placed: list[SceneObject] = []
    table = FURNITURE.get(room.label, {})
    for label in wanted:
        centre = (
            config.centre_furniture > 0
            and room.label in _CENTRE_CLASSES.get(label, ())
            and not any(o.label == label for o in placed)
            and rng.random() < config.centre_furniture
        )
        result = _place_one(
            state, label, placed, rng, required=table.get(label, (0.0,))[0] >= 1.0, centre=centre
        )
        if result is not None:
            facing, world = result
            placed.append(SceneObject(first_id + len(placed), label, room.id, facing, world))
    fillers = [c for c in _FILLERS if c in table]
    tries = 0
    while len(placed) < lo and fillers and tries < 30:
        tries += 1
        label = fillers[int(rng.integers(len(fillers)))]
        result = _place_one(state, label, placed, rng)
        if result is not None:
            facing, world = result
            placed.append(SceneObject(first_id + len(placed), label, room.id, facing, world))
    for obj in placed:
        obj.looks = _instance_looks(obj.label, rng)
    return placed, state.hub()
