"""The synthetic apartment: floor plan + furniture + looks, and the ground truth derived from it.

World frame: metres, z up, floor at z = 0, ceiling at ``config.wall_height``. A building of
``config.floors`` storeys is one :class:`Apartment` too: storey ``k`` stands at
``z = k * config.storey_height``, its rooms, doors, walls and objects carry the storey, slabs,
stairs and railings are ``"structure"`` walls (:mod:`~topofield.scan.synthetic.building`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from topofield.scan.ground_truth import Entrance
from topofield.scan.instances import InstanceInfo, InstanceTable
from topofield.scan.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from topofield.scan.regions import Region, RegionLayout
from topofield.scan.synthetic.config import SyntheticConfig
from topofield.scan.synthetic.floorplan import GRID, Door, Room, Stairs, Wall, make_floor_plan
from topofield.scan.synthetic.furnish import OBSTACLE_BAND, SceneObject, furnish_room

__all__ = ["Apartment", "generate_apartment", "rng_stream"]


def rng_stream(seed: int, stream: int) -> np.random.Generator:
    """An independent random generator per generation stage (0 plan, 1 furniture, 2 path), so
    that changing e.g. the frame count leaves the floor plan alone."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(stream)]))


@dataclass
class Apartment:
    """Geometry and layout of one synthetic apartment (no images)."""

    config: SyntheticConfig
    """The config it was generated from."""
    rooms: list[Room]
    """Rooms; ``rooms[i].id == i`` is the region id."""
    doors: list[Door]
    """Door openings; ``doors[i].id == i`` is the entrance id."""
    walls: list[Wall]
    """Wall boxes (door openings cut out, wall above doors included)."""
    objects: list[SceneObject]
    """Furniture, instance ids 1..N in order."""
    outer: tuple[float, float, float, float]
    """(x0, y0, x1, y1) of the apartment at the outer wall centrelines, metres."""
    stairs: list[Stairs] = field(default_factory=list)
    """Flights of stairs between storeys (none in a one-floor apartment)."""

    # --- storeys ------------------------------------------------------------------------------
    @property
    def floors(self) -> int:
        """Number of storeys."""
        return 1 + max((r.floor for r in self.rooms), default=0)

    def floor_z(self, floor: int) -> float:
        """Height of the floor of storey ``floor``, metres."""
        return float(floor * self.config.storey_height) if floor else 0.0

    @property
    def ceiling_z(self) -> float:
        """Height of the top storey's ceiling, metres."""
        return self.floor_z(self.floors - 1) + float(self.config.wall_height)

    def floor_band(self, floor: int) -> tuple[float, float]:
        """(z_min, z_max) of storey ``floor``: from its floor to its ceiling, widened to the
        middle of the slabs between storeys, metres."""
        half_slab = (self.config.storey_height - self.config.wall_height) / 2
        z0 = self.floor_z(floor) - (half_slab if floor > 0 else 0.0)
        top = self.floor_z(floor) + float(self.config.wall_height)
        z1 = top + (half_slab if floor < self.floors - 1 else 0.0)
        return (round(z0, 6), round(z1, 6))

    # --- layout -------------------------------------------------------------------------------
    @property
    def regions(self) -> RegionLayout:
        """Room polygons (rectangles, or the L of a room with a notch) at the wall centrelines,
        z from the floor to the ceiling (in a building: the room's storey, :meth:`floor_band`)."""
        if self.floors == 1:
            return RegionLayout(
                Region(r.id, r.label, r.polygon(), 0.0, float(self.config.wall_height))
                for r in self.rooms
            )
        return RegionLayout(
            Region(r.id, r.label, r.polygon(), *self.floor_band(r.floor)) for r in self.rooms
        )

    def neighbours(self, room_id: int) -> list[tuple[Door, int]]:
        """(door, other room) for every door of ``room_id``, in door order."""
        out = []
        for d in self.doors:
            if room_id in d.rooms:
                out.append((d, d.rooms[1] if d.rooms[0] == room_id else d.rooms[0]))
        return out

    def room_of(self, xy: np.ndarray, floor: int = 0) -> np.ndarray:
        """(N,) room id of each world (x, y) on storey ``floor`` (-1 outside every room and in
        the notch of an L-shaped room; boundaries go to the lower id)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        out = np.full(len(xy), -1, dtype=np.int64)
        for r in reversed(self.rooms):
            if r.floor != floor:
                continue
            x0, y0, x1, y1 = r.rect
            m = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
            if r.notch is not None:
                nx0, ny0, nx1, ny1 = r.notch
                m &= ~((xy[:, 0] > nx0) & (xy[:, 0] < nx1) & (xy[:, 1] > ny0) & (xy[:, 1] < ny1))
            out[m] = r.id
        return out

    # --- ground truth -------------------------------------------------------------------------
    def instance_table(self) -> InstanceTable:
        """Instance id -> label, 3D box and region of every object."""
        return InstanceTable(
            {
                o.instance_id: InstanceInfo(
                    id=o.instance_id,
                    label=o.label,
                    bbox_min=_rounded_xyz(o.bbox_min),
                    bbox_max=_rounded_xyz(o.bbox_max),
                    region_id=o.room_id,
                )
                for o in self.objects
            }
        )

    def entrances(self) -> list[Entrance]:
        """Door openings as ground-truth entrances (centre at floor level)."""
        return [
            Entrance(
                id=d.id,
                center=(float(d.center[0]), float(d.center[1]), float(d.floor_z)),
                width=float(d.width),
                regions=d.rooms,
                normal_axis=d.normal_axis,
            )
            for d in self.doors
        ]

    def solid_boxes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Every wall box and furniture part as (lo, hi) world corners."""
        out = [(w.lo, w.hi) for w in self.walls]
        for o in self.objects:
            out += [(lo, hi) for lo, hi, _ in o.parts]
        return out

    def occupancy(
        self,
        resolution: float = GRID,
        band: tuple[float, float] = OBSTACLE_BAND,
        margin: float = 0.25,
        floor: int = 0,
    ) -> OccupancyGrid:
        """Exact occupancy at robot height from the geometry, on storey ``floor``.

        A cell is OCCUPIED when a wall or furniture box whose z range overlaps ``band`` (metres
        above the storey's floor) covers any part of it, or when it lies over the hole a flight
        of stairs from below cuts in the floor; FREE elsewhere inside the outer walls, UNKNOWN
        outside the apartment. The grid extends ``margin`` metres beyond the outer walls.
        """
        x0, y0, x1, y1 = self.outer
        ox = np.floor((x0 - margin) / resolution + 1e-9) * resolution
        oy = np.floor((y0 - margin) / resolution + 1e-9) * resolution
        w = int(np.ceil((x1 + margin - ox) / resolution - 1e-9))
        h = int(np.ceil((y1 + margin - oy) / resolution - 1e-9))
        cells = np.full((h, w), UNKNOWN, dtype=np.uint8)
        half = self.config.wall_thickness / 2

        def span(a: float, b: float, origin: float, n: int) -> slice:
            i0 = int(np.floor((a - origin) / resolution + 1e-6))
            i1 = int(np.ceil((b - origin) / resolution - 1e-6))
            return slice(max(0, i0), min(n, i1))

        cells[span(y0 - half, y1 + half, oy, h), span(x0 - half, x1 + half, ox, w)] = FREE
        z0 = self.floor_z(floor)
        for lo, hi in self.solid_boxes():
            if hi[2] > band[0] + z0 and lo[2] < band[1] + z0:
                cells[span(lo[1], hi[1], oy, h), span(lo[0], hi[0], ox, w)] = OCCUPIED
        for s in self.stairs:
            if s.floors[1] == floor:
                sx0, sy0, sx1, sy1 = s.rect
                cells[span(sy0, sy1, oy, h), span(sx0, sx1, ox, w)] = OCCUPIED
        return OccupancyGrid(cells, resolution, (round(float(ox), 6), round(float(oy), 6)))


def generate_apartment(config: SyntheticConfig) -> Apartment:
    """Draw the floor plan, doors, walls and furniture of a synthetic apartment (no rendering).

    Deterministic per ``config.seed`` (and the layout fields of the config). With
    ``config.floors > 1``: a building of that many storeys
    (:func:`~topofield.scan.synthetic.building.generate_building`).
    """
    if config.floors > 1:
        from topofield.scan.synthetic.building import generate_building

        return generate_building(config)
    rng = rng_stream(config.seed, 0)
    plan = make_floor_plan(config, rng)
    frng = rng_stream(config.seed, 1)
    objects: list[SceneObject] = []
    for room in plan.rooms:
        doors = [d for d in plan.doors if room.id in d.rooms]
        placed, hub = furnish_room(room, doors, config, frng, first_id=len(objects) + 1)
        room.hub = hub
        objects += placed
    return Apartment(config, plan.rooms, plan.doors, plan.walls, objects, plan.outer)


def _rounded_xyz(p: np.ndarray) -> tuple[float, float, float]:
    """(3,) point as a tuple of floats rounded to micrometres."""
    x, y, z = (round(float(v), 6) for v in p)
    return (x, y, z)
