"""Configuration of the synthetic apartment (floor plan, furniture, camera, renderer)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal

__all__ = ["APARTMENT_AREA", "MAX_ROOMS", "PRESETS", "SyntheticConfig"]

MAX_ROOMS = 40
"""Most rooms on one floor (issue 27: office floors of 12 / 20 / 40 rooms)."""
APARTMENT_AREA: tuple[float, float] = (60.0, 120.0)
"""The default ``total_area``: an apartment's (up to 8 rooms)."""


@dataclass
class SyntheticConfig:
    """Everything that decides a synthetic scan. Same config -> byte-identical scan."""

    seed: int = 0
    """Random seed of the floor plan, furniture, looks and trajectory."""
    rooms: int = 6
    """Number of rooms (4..40); each gets a distinct room type (unless ``duplicate_rooms``)
    up to the 8 types there are; beyond 8 the rooms not covered by ``duplicate_rooms`` are
    offices (an office floor)."""
    frames: int = 150
    """Number of frames rendered along the trajectory."""
    width: int = 320
    """Image width, pixels."""
    height: int = 240
    """Image height, pixels."""

    # --- floor plan -------------------------------------------------------------------------
    area_per_room: tuple[float, float] = (12.0, 16.0)
    """Range of the floor area drawn per room, square metres; the total is clipped to
    ``total_area``."""
    total_area: tuple[float, float] = APARTMENT_AREA
    """Allowed total floor area of the apartment, square metres. Left at the default with more
    than 8 rooms, the range is ``rooms`` x ``area_per_room`` (:meth:`area_range`)."""
    min_room_side: float = 2.5
    """Shortest side a room may have, metres (wall centreline to centreline)."""
    wall_thickness: float = 0.1
    """Wall thickness, metres (walls are centred on the room boundaries)."""
    wall_height: float = 2.6
    """Floor-to-ceiling height, metres; walls reach the ceiling."""
    door_width: float = 0.9
    """Width of a door opening, metres."""
    door_height: float = 2.1
    """Height of a door opening, metres (wall above it up to the ceiling)."""
    extra_doors: int = 1
    """Doors added beyond the spanning tree of adjacent rooms (creates loops), when possible."""
    corner_margin: float = 0.3
    """Least wall between a door opening and the nearest wall junction, metres (0.1: doors
    near corners)."""
    double_door_fraction: float = 0.0
    """Share of the doors (drawn per door) that are double doors of ``double_door_width``."""
    double_door_width: float = 1.5
    """Width of a double door, metres (narrowed to fit the shared wall)."""
    open_plan: bool = False
    """The kitchen and the living room, when they share a wall, are joined by a wide opening
    (most of the shared wall) instead of a door: one floor, two regions of the layout."""
    l_shaped_fraction: float = 0.0
    """Share of the rooms (drawn per room) that are L-shaped: a corner of the rectangle away
    from the room's doors, 30-45 % of each side, is a solid block of wall (the region polygon
    is the L)."""
    duplicate_rooms: int = 0
    """Rooms whose type repeats one already there (a second bedroom first, then offices):
    separate rooms of one type, told apart only by walls and doors."""

    # --- storeys (issue 27) -----------------------------------------------------------------
    floors: int = 1
    """Storeys (1..3). Above 1: a building, each storey its own layout of ``rooms`` rooms (one
    of them a hallway along one side that holds the stairs), a straight flight of stairs
    through a hole in the slab up to the next storey, the camera walking every room of a
    storey, then up the stairs (:mod:`~topofield.scan.synthetic.building`). The hard options
    of the floor plan (open plan, double doors, L-shaped rooms, repeated room types) apply to
    one floor only."""
    storey_height: float = 3.0
    """Floor-to-floor height of a building, metres (the slab is ``storey_height -
    wall_height`` thick)."""
    stair_width: float = 1.0
    """Width of a flight of stairs, metres."""

    # --- furniture --------------------------------------------------------------------------
    objects_per_room: tuple[int, int] = (3, 7)
    """Fewest and most objects per room."""
    door_clearance: float = 0.9
    """Depth of the keep-out zone in front of every door (inside each room), metres."""
    walk_radius: float = 0.25
    """Robot radius used to keep doors and the room centre reachable, metres."""
    hub_clearance: float = 0.6
    """Free radius kept around each room's look-around point, metres."""
    centre_furniture: float = 0.0
    """Probability that a sofa, a table (dining table or kitchen island) or a bed stands free in
    the middle of its room instead of against a wall (their free floor then splits)."""

    # --- camera -----------------------------------------------------------------------------
    hfov_deg: float = 70.0
    """Horizontal field of view, degrees."""
    camera_height: float = 1.3
    """Camera height above the floor, metres."""
    pitch_deg: float = 18.0
    """Downward pitch of the camera, degrees."""
    speed: float = 0.5
    """Walking speed along the path, metres per second (sets how frames spread over the path)."""
    turn_rate_deg: float = 45.0
    """Turning rate during look-around spins, degrees per second."""
    smoothing_s: float = 0.6
    """Gaussian smoothing of the path and heading over time, seconds (standard deviation)."""
    trajectory: Literal["tour", "glance"] = "tour"
    """``"tour"``: a look-around turn of at least ``spin_deg`` at each room's hub. ``"glance"``:
    the turn is only ``glance_spin_deg`` and the walk is ``glance_speedup`` times faster
    through the doors, so doorways are seen in few frames and corners are left unseen."""
    spin_deg: float = 300.0
    """Least look-around turn at each newly visited room in the ``"tour"`` style, degrees."""
    glance_spin_deg: float = 100.0
    """Least look-around turn in the ``"glance"`` style, degrees."""
    glance_speedup: float = 3.0
    """Speed factor of the walk in the ``"glance"`` style."""

    # --- rendering --------------------------------------------------------------------------
    max_depth: float = 10.0
    """Depth readings beyond this (metres) are stored as missing (0)."""
    workers: int = 2
    """Threads that render frames in parallel (results do not depend on it)."""

    # --- sensor and odometry errors (issue 29; ``perturb.py``) ------------------------------
    depth_noise: float = 0.0
    """Scale K of the range-dependent depth noise, sigma = K * (1.2 mm + 1.9 mm (z - 0.4)^2),
    which also drops 5-10 % of the depth pixels; 0: exact depth."""
    pose_drift: float = 0.0
    """Odometry drift of the recorded poses, as a fraction of the distance travelled (0.01:
    ~1 %, mean ~0.3 m over a ~40 m tour); the exact poses are kept as ground truth
    (``poses_exact.txt``). 0: exact poses."""

    def __post_init__(self) -> None:
        if not 4 <= self.rooms <= MAX_ROOMS:
            raise ValueError(f"rooms must be 4..{MAX_ROOMS}, got {self.rooms}")
        if self.frames < 1:
            raise ValueError(f"frames must be >= 1, got {self.frames}")
        if self.width < 8 or self.height < 8:
            raise ValueError(f"image must be at least 8x8, got {self.width}x{self.height}")
        if not 10.0 <= self.hfov_deg <= 150.0:
            raise ValueError(f"hfov_deg must be in [10, 150], got {self.hfov_deg}")
        if not 0.2 <= self.camera_height < self.wall_height:
            raise ValueError("camera_height must lie between 0.2 m and the ceiling")
        if not self.door_height < self.wall_height:
            raise ValueError("door_height must be below wall_height")
        if not self.door_width + 0.6 <= self.min_room_side:
            raise ValueError(
                "door_width must leave 0.3 m of wall either side on the shortest room side"
            )
        lo, hi = self.objects_per_room
        if not 0 <= lo <= hi:
            raise ValueError(
                f"objects_per_room must be (lo, hi) with 0 <= lo <= hi, got {self.objects_per_room}"
            )
        if self.workers < 1:
            raise ValueError("workers must be >= 1")
        if not all(
            0.0 <= v <= 1.0
            for v in (self.centre_furniture, self.double_door_fraction, self.l_shaped_fraction)
        ):
            raise ValueError(
                "centre_furniture, double_door_fraction and l_shaped_fraction must lie in [0, 1]"
            )
        if self.corner_margin < 0.05:
            raise ValueError("corner_margin must be >= 0.05 m")
        if not 0 <= self.duplicate_rooms <= self.rooms - 4:
            raise ValueError(f"duplicate_rooms must be 0..rooms-4, got {self.duplicate_rooms}")
        if not (0.0 <= self.depth_noise <= 10.0 and 0.0 <= self.pose_drift <= 0.2):
            raise ValueError("depth_noise must lie in [0, 10] and pose_drift in [0, 0.2]")
        if not 1 <= self.floors <= 3:
            raise ValueError(f"floors must be 1..3, got {self.floors}")
        if not self.wall_height + 0.1 <= self.storey_height <= 6.0:
            raise ValueError("storey_height must lie between wall_height + 0.1 m and 6 m")
        if not 0.6 <= self.stair_width <= 2.0:
            raise ValueError(f"stair_width must lie in [0.6, 2.0] m, got {self.stair_width}")
        if self.trajectory not in ("tour", "glance"):
            raise ValueError(f"trajectory must be 'tour' or 'glance', got {self.trajectory!r}")

    def area_range(self) -> tuple[float, float]:
        """The total floor area the plan is drawn within, square metres: ``total_area``, or,
        for more than 8 rooms and the apartment default, ``rooms`` x ``area_per_room``."""
        if self.rooms > 8 and tuple(self.total_area) == APARTMENT_AREA:
            lo, hi = self.area_per_room
            return (self.rooms * lo, self.rooms * hi)
        return (float(self.total_area[0]), float(self.total_area[1]))

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> SyntheticConfig:
        """A named config (:data:`PRESETS`), with fields overridden by keyword."""
        if name not in PRESETS:
            raise ValueError(f"unknown synthetic preset {name!r}; known: {sorted(PRESETS)}")
        return replace(cls(**PRESETS[name]), **overrides)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (tuples become lists). A one-floor config leaves the storey
        fields out: it writes what it wrote before buildings existed."""
        out = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}
        if self.floors == 1:
            for k in _BUILDING_FIELDS:
                out.pop(k)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SyntheticConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown synthetic config keys {sorted(unknown)}")
        kwargs: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in data.items()
        }
        return cls(**kwargs)


_BUILDING_FIELDS = ("floors", "storey_height", "stair_width")
"""The fields of a building; :meth:`SyntheticConfig.to_dict` leaves them out of one floor."""

_HARD: dict[str, Any] = {
    "centre_furniture": 1.0,
    "open_plan": True,
    "double_door_fraction": 0.35,
    "corner_margin": 0.1,
    "duplicate_rooms": 1,
    "l_shaped_fraction": 0.4,
    "trajectory": "glance",
}

PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "hard": {**_HARD},
    "hard-robot": {
        **_HARD,
        "camera_height": 0.3,
        "pitch_deg": 0.0,
        "hfov_deg": 90.0,
        "width": 256,
        "height": 192,
    },
    "hard-handheld": {
        **_HARD,
        "camera_height": 1.5,
        "pitch_deg": 25.0,
        "hfov_deg": 60.0,
        "width": 240,
        "height": 180,
    },
}
"""Named synthetic configs. ``hard``: free-standing furniture in the room middles, an open-plan
kitchen + living room, double doors and doors near corners, two rooms of one type, L-shaped
rooms and a trajectory that only glances at doorways. ``hard-robot``: the same seen from a 0.3 m robot
camera (90 degrees, 256x192); ``hard-handheld``: from a 1.5 m handheld camera (60 degrees,
240x180)."""
