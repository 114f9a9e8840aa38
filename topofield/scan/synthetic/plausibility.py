"""Which furniture belongs in which room: the plausibility table of the synthetic apartment.

Edit :data:`FURNITURE` to change what the generator puts in a room. Each entry maps an object
class to ``(probability, min_count, max_count)``: with ``probability`` the room receives between
``min_count`` and ``max_count`` instances of the class (uniformly). Classes with probability 1.0
are required. The generator then trims or tops up to ``SyntheticConfig.objects_per_room``,
dropping the least probable optional classes first.

Several classes occur in more than one room type on purpose (sink in the kitchen and the
bathroom, chairs in the office, dining room and kitchen, ...): telling those apart needs the
region context that Topo-Field learns.
"""

from __future__ import annotations

__all__ = ["CORE_ROOMS", "FURNITURE", "ROOM_SIZE_PREFERENCE", "ROOM_TYPES", "shared_classes"]

CORE_ROOMS: tuple[str, ...] = ("kitchen", "bathroom", "living room", "bedroom")
"""Room types every apartment has (4 rooms at least); the rest are drawn from :data:`ROOM_TYPES`.
Kitchen and bathroom together guarantee the sink-in-two-regions case."""

ROOM_SIZE_PREFERENCE: dict[str, float] = {
    "living room": 1.0,
    "bedroom": 0.75,
    "dining room": 0.7,
    "kitchen": 0.6,
    "office": 0.5,
    "hallway": 0.4,
    "bathroom": 0.25,
    "laundry room": 0.15,
}
"""Larger score -> the room type tends to get a larger rectangle of the floor plan."""

FURNITURE: dict[str, dict[str, tuple[float, int, int]]] = {
    "living room": {
        "sofa": (1.0, 1, 1),
        "tv": (0.9, 1, 1),
        "table": (0.8, 1, 1),
        "lamp": (0.6, 1, 1),
        "shelf": (0.5, 1, 1),
        "plant": (0.6, 1, 2),
        "picture": (0.7, 1, 2),
        "rug": (0.6, 1, 1),
        "cabinet": (0.3, 1, 1),
    },
    "kitchen": {
        "sink": (1.0, 1, 1),
        "stove": (1.0, 1, 1),
        "fridge": (1.0, 1, 1),
        "cabinet": (0.7, 1, 2),
        "table": (0.5, 1, 1),
        "chair": (0.5, 1, 2),
        "plant": (0.3, 1, 1),
        "picture": (0.3, 1, 1),
    },
    "bedroom": {
        "bed": (1.0, 1, 1),
        "nightstand": (0.9, 1, 2),
        "wardrobe": (0.8, 1, 1),
        "lamp": (0.5, 1, 1),
        "picture": (0.6, 1, 1),
        "rug": (0.4, 1, 1),
        "plant": (0.3, 1, 1),
        "shelf": (0.2, 1, 1),
    },
    "bathroom": {
        "sink": (1.0, 1, 1),
        "toilet": (1.0, 1, 1),
        "bathtub": (0.7, 1, 1),
        "mirror": (0.8, 1, 1),
        "cabinet": (0.4, 1, 1),
        "plant": (0.3, 1, 1),
        "rug": (0.3, 1, 1),
    },
    "dining room": {
        "table": (1.0, 1, 1),
        "chair": (1.0, 2, 4),
        "cabinet": (0.6, 1, 1),
        "lamp": (0.4, 1, 1),
        "plant": (0.5, 1, 1),
        "picture": (0.6, 1, 2),
        "rug": (0.3, 1, 1),
    },
    "office": {
        "desk": (1.0, 1, 1),
        "chair": (1.0, 1, 1),
        "shelf": (0.8, 1, 2),
        "lamp": (0.5, 1, 1),
        "cabinet": (0.5, 1, 1),
        "plant": (0.5, 1, 1),
        "picture": (0.4, 1, 1),
    },
    "hallway": {
        "coat rack": (0.9, 1, 1),
        "cabinet": (0.8, 1, 1),
        "mirror": (0.5, 1, 1),
        "picture": (0.6, 1, 2),
        "plant": (0.5, 1, 1),
        "rug": (0.5, 1, 1),
        "shelf": (0.3, 1, 1),
    },
    "laundry room": {
        "washing machine": (1.0, 1, 1),
        "basket": (0.8, 1, 1),
        "cabinet": (0.7, 1, 1),
        "shelf": (0.6, 1, 1),
        "plant": (0.2, 1, 1),
    },
}
"""Room type -> object class -> (probability, min_count, max_count)."""

ROOM_TYPES: tuple[str, ...] = tuple(FURNITURE)
"""Region labels (exact strings) the generator draws room types from, without repetition: the
room types of :data:`FURNITURE`, in its order."""


def shared_classes(
    table: dict[str, dict[str, tuple[float, int, int]]] | None = None,
) -> dict[str, list[str]]:
    """Object classes that more than one room type may hold -> those room types."""
    table = FURNITURE if table is None else table
    where: dict[str, list[str]] = {}
    for room, entries in table.items():
        for cls in entries:
            where.setdefault(cls, []).append(room)
    return {cls: rooms for cls, rooms in sorted(where.items()) if len(rooms) > 1}
