"""Furniture shapes: every object class is a union of axis-aligned boxes.

Shapes are built in an object-local frame, metres: ``x`` runs along the object's width (along the
wall it stands against), ``y`` is its depth with ``y = 0`` at its back and the *front* facing
``+y``, ``z`` is up from the floor. :func:`place_parts` turns a shape by a multiple of 90 degrees
and moves it into the world frame, so world boxes stay axis-aligned.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "FACINGS",
    "OBJECT_SPECS",
    "LocalPart",
    "ObjectSpec",
    "build_shape",
    "footprint_size",
    "local_extent",
    "place_parts",
]

LocalPart = tuple[float, float, float, float, float, float, str]
"""(x0, y0, z0, x1, y1, z1, part_name) in the object-local frame, metres."""

FACINGS: tuple[str, ...] = ("+x", "-x", "+y", "-y")
"""World direction the object's front (local +y) points to."""


@dataclass(frozen=True)
class ObjectSpec:
    """How an object class is shaped and where it goes in a room."""

    placement: str
    """``wall`` (back against a wall), ``corner`` (against a wall at a corner), ``free``
    (anywhere), ``near`` (facing one of ``targets``: chairs at tables), ``beside`` (next to a
    target along the same wall: nightstands), ``front`` (in front of a target: coffee table),
    ``hang`` (on a wall at ``hang_z``), ``floor`` (flat on the floor: rugs)."""
    builder: Callable[[np.random.Generator, str, bool], list[LocalPart]]
    """(rng, room_type, compact) -> parts in the local frame; ``compact`` asks for the smallest
    plausible size (retries of required objects in small rooms)."""
    targets: tuple[str, ...] = ()
    """Classes that ``near`` / ``beside`` / ``front`` / ``hang`` placements prefer to go next to."""
    hang_z: float = 1.55
    """Height of the centre of hanging objects, metres."""
    priority: int = 50
    """Placement order within a room (lower first): big pieces before what goes beside them."""


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    """A length drawn uniformly in [lo, hi], rounded to 1 cm."""
    return round(float(rng.uniform(lo, hi)), 2)


def _legs(
    x0: float, y0: float, x1: float, y1: float, h: float, s: float, name: str = "leg"
) -> list[LocalPart]:
    """Four square legs of side ``s`` at the corners of a rectangle, from the floor to ``h``."""
    return [
        (x0, y0, 0.0, x0 + s, y0 + s, h, name),
        (x1 - s, y0, 0.0, x1, y0 + s, h, name),
        (x0, y1 - s, 0.0, x0 + s, y1, h, name),
        (x1 - s, y1 - s, 0.0, x1, y1, h, name),
    ]


def _table(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    if room == "living room":  # coffee table
        w, d, h = _u(rng, 0.9, 1.2), _u(rng, 0.5, 0.6), 0.42
    elif room == "kitchen" or compact:
        w, d, h = _u(rng, 0.8, 1.1), _u(rng, 0.65, 0.8), 0.75
    else:
        w, d, h = _u(rng, 1.2, 1.6), _u(rng, 0.8, 0.95), 0.75
    return [
        (0.0, 0.0, h - 0.04, w, d, h, "top"),
        *_legs(0.04, 0.04, w - 0.04, d - 0.04, h - 0.04, 0.05),
    ]


def _chair(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d = _u(rng, 0.42, 0.48), _u(rng, 0.44, 0.5)
    seat, back = 0.45, _u(rng, 0.85, 0.95)
    return [
        *_legs(0.0, 0.0, w, d, seat - 0.04, 0.035),
        (0.0, 0.0, seat - 0.04, w, d, seat, "seat"),
        (0.0, 0.0, seat, w, 0.05, back, "back"),
    ]


def _sofa(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d = (_u(rng, 1.5, 1.7), 0.85) if compact else (_u(rng, 1.8, 2.3), _u(rng, 0.85, 0.95))
    arm = 0.2
    n = 3 if w > 2.05 else 2
    cw = (w - 2 * arm) / n
    parts: list[LocalPart] = [
        *_legs(0.05, 0.05, w - 0.05, d - 0.05, 0.08, 0.05),
        (0.0, 0.0, 0.08, w, d, 0.4, "base"),
        (0.0, 0.0, 0.4, w, 0.25, 0.85, "back"),
        (0.0, 0.25, 0.4, arm, d, 0.62, "arm"),
        (w - arm, 0.25, 0.4, w, d, 0.62, "arm"),
    ]
    for i in range(n):
        x0 = arm + i * cw
        parts.append((x0 + 0.01, 0.25, 0.4, x0 + cw - 0.01, d - 0.02, 0.5, "cushion"))
    return parts


def _bed(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w = _u(rng, 1.4, 1.8) if rng.random() < 0.75 and not compact else _u(rng, 0.9, 1.0)
    d = _u(rng, 2.0, 2.1)
    parts: list[LocalPart] = [
        (0.0, 0.0, 0.0, w, 0.08, 1.05, "headboard"),
        *_legs(0.0, 0.08, w, d, 0.1, 0.06),
        (0.0, 0.08, 0.1, w, d, 0.3, "frame"),
        (0.03, 0.1, 0.3, w - 0.03, d - 0.03, 0.5, "mattress"),
        (0.0, 0.75, 0.28, w, d, 0.54, "blanket"),
    ]
    if w > 1.2:
        parts += [
            (0.1, 0.15, 0.5, w / 2 - 0.05, 0.55, 0.62, "pillow"),
            (w / 2 + 0.05, 0.15, 0.5, w - 0.1, 0.55, 0.62, "pillow"),
        ]
    else:
        parts.append((0.12, 0.15, 0.5, w - 0.12, 0.55, 0.62, "pillow"))
    return parts


def _nightstand(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d, h = _u(rng, 0.4, 0.5), 0.4, _u(rng, 0.5, 0.6)
    return [
        (0.02, 0.02, 0.0, w - 0.02, d - 0.02, 0.06, "plinth"),
        (0.0, 0.0, 0.06, w, d, h, "body"),
        (0.04, d, h * 0.5, w - 0.04, d + 0.015, h - 0.04, "drawer"),
        (w / 2 - 0.05, d + 0.015, h * 0.72, w / 2 + 0.05, d + 0.035, h * 0.78, "handle"),
    ]


def _wardrobe(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d, h = _u(rng, 0.8, 1.0) if compact else _u(rng, 1.0, 1.6), 0.6, _u(rng, 1.95, 2.1)
    return [
        (0.0, 0.0, 0.0, w, d, h, "body"),
        (0.02, d, 0.05, w / 2 - 0.01, d + 0.02, h - 0.05, "door"),
        (w / 2 + 0.01, d, 0.05, w - 0.02, d + 0.02, h - 0.05, "door"),
        (w / 2 - 0.07, d + 0.02, h * 0.45, w / 2 - 0.04, d + 0.05, h * 0.58, "handle"),
        (w / 2 + 0.04, d + 0.02, h * 0.45, w / 2 + 0.07, d + 0.05, h * 0.58, "handle"),
    ]


def _shelf(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d, h = _u(rng, 0.8, 1.2), 0.32, _u(rng, 1.6, 1.9)
    parts: list[LocalPart] = [
        (0.0, 0.0, 0.0, w, 0.02, h, "frame"),
        (0.0, 0.02, 0.0, 0.03, d, h, "frame"),
        (w - 0.03, 0.02, 0.0, w, d, h, "frame"),
    ]
    levels = 5
    step = (h - 0.03) / levels
    for i in range(levels + 1):
        z = i * step
        parts.append((0.03, 0.02, z, w - 0.03, d, z + 0.03, "frame"))
        if i < levels:
            fill = float(rng.uniform(0.45, 0.95))
            bh = min(step - 0.06, float(rng.uniform(0.2, 0.28)))
            parts.append(
                (0.05, 0.04, z + 0.03, 0.05 + fill * (w - 0.1), d - 0.05, z + 0.03 + bh, "books")
            )
    return parts


def _cabinet(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d, h = _u(rng, 0.8, 1.2), _u(rng, 0.4, 0.5), _u(rng, 0.8, 0.9)
    return [
        (0.03, 0.03, 0.0, w - 0.03, d - 0.03, 0.06, "plinth"),
        (0.0, 0.0, 0.06, w, d, h, "body"),
        (0.0, 0.0, h, w, d + 0.02, h + 0.03, "top"),
        (0.02, d, 0.09, w / 2 - 0.01, d + 0.02, h - 0.03, "door"),
        (w / 2 + 0.01, d, 0.09, w - 0.02, d + 0.02, h - 0.03, "door"),
        (w / 2 - 0.12, d + 0.02, h - 0.14, w / 2 - 0.04, d + 0.04, h - 0.11, "handle"),
        (w / 2 + 0.04, d + 0.02, h - 0.14, w / 2 + 0.12, d + 0.04, h - 0.11, "handle"),
    ]


def _sink(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    """A basin on a vanity unit; the same shape in the kitchen and the bathroom on purpose."""
    w, d = _u(rng, 0.6, 0.8), 0.5
    top, rim = 0.8, 0.9
    return [
        (0.0, 0.0, 0.0, w, d, top, "body"),
        (0.02, d, 0.08, w - 0.02, d + 0.02, top - 0.04, "door"),
        (w / 2 - 0.08, d + 0.02, top - 0.14, w / 2 + 0.08, d + 0.04, top - 0.11, "handle"),
        (0.0, 0.0, top, w, 0.14, rim, "basin"),
        (0.0, d - 0.06, top, w, d, rim, "basin"),
        (0.0, 0.14, top, 0.06, d - 0.06, rim, "basin"),
        (w - 0.06, 0.14, top, w, d - 0.06, rim, "basin"),
        (0.06, 0.14, top, w - 0.06, d - 0.06, top + 0.02, "bowl"),
        (w / 2 - 0.02, 0.03, rim, w / 2 + 0.02, 0.07, rim + 0.22, "faucet"),
        (w / 2 - 0.015, 0.07, rim + 0.17, w / 2 + 0.015, 0.2, rim + 0.2, "faucet"),
    ]


def _toilet(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d = _u(rng, 0.38, 0.42), _u(rng, 0.62, 0.68)
    return [
        (0.0, 0.0, 0.38, w, 0.2, 0.8, "tank"),
        (0.05, 0.12, 0.0, w - 0.05, d - 0.05, 0.38, "bowl"),
        (0.02, 0.2, 0.38, w - 0.02, d, 0.42, "seat"),
        (w / 2 - 0.04, 0.06, 0.8, w / 2 + 0.04, 0.14, 0.81, "button"),
    ]


def _bathtub(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d, h, t = (
        (1.4, 0.7, 0.55, 0.07) if compact else (_u(rng, 1.6, 1.75), _u(rng, 0.7, 0.78), 0.55, 0.07)
    )
    return [
        (0.0, 0.0, 0.0, w, d, 0.15, "tub"),
        (0.0, 0.0, 0.15, w, t, h, "tub"),
        (0.0, d - t, 0.15, w, d, h, "tub"),
        (0.0, t, 0.15, t, d - t, h, "tub"),
        (w - t, t, 0.15, w, d - t, h, "tub"),
        (0.15, t, 0.15, w - 0.15, d - t, 0.16, "water"),
        (0.02, d / 2 - 0.02, h, 0.06, d / 2 + 0.02, h + 0.2, "faucet"),
        (0.06, d / 2 - 0.015, h + 0.15, 0.18, d / 2 + 0.015, h + 0.18, "faucet"),
    ]


def _stove(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d = 0.6, 0.6
    parts: list[LocalPart] = [
        (0.0, 0.0, 0.0, w, d, 0.88, "body"),
        (0.0, 0.0, 0.88, w, d, 0.9, "cooktop"),
        (0.0, 0.0, 0.9, w, 0.06, 1.0, "panel"),
        (0.04, d, 0.08, w - 0.04, d + 0.02, 0.66, "oven door"),
        (0.08, d + 0.02, 0.6, w - 0.08, d + 0.05, 0.63, "handle"),
    ]
    for cx in (0.17, 0.43):
        for cy in (0.2, 0.44):
            parts.append((cx - 0.08, cy - 0.08, 0.9, cx + 0.08, cy + 0.08, 0.91, "burner"))
    return parts


def _fridge(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d, h = _u(rng, 0.6, 0.75), 0.65, _u(rng, 1.8, 1.9)
    split = round(h * 0.38, 2)
    return [
        (0.0, 0.0, 0.0, w, d, h, "body"),
        (0.01, d, split + 0.01, w - 0.01, d + 0.03, h - 0.01, "door"),
        (0.01, d, 0.05, w - 0.01, d + 0.03, split - 0.01, "door"),
        (w - 0.08, d + 0.03, split + 0.1, w - 0.05, d + 0.06, split + 0.5, "handle"),
        (w - 0.08, d + 0.03, split - 0.35, w - 0.05, d + 0.06, split - 0.08, "handle"),
    ]


def _tv(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d = _u(rng, 1.2, 1.6), 0.4
    sw = round(w * 0.8, 2)
    sh = round(sw * 9 / 16, 2)
    return [
        (0.0, 0.0, 0.0, w, d, 0.45, "stand"),
        (w / 2 - 0.12, 0.1, 0.45, w / 2 + 0.12, 0.25, 0.48, "foot"),
        (w / 2 - 0.03, 0.16, 0.48, w / 2 + 0.03, 0.2, 0.58, "foot"),
        (w / 2 - sw / 2, 0.12, 0.56, w / 2 + sw / 2, 0.16, 0.56 + sh, "bezel"),
        (w / 2 - sw / 2 + 0.02, 0.16, 0.58, w / 2 + sw / 2 - 0.02, 0.165, 0.54 + sh, "screen"),
    ]


def _desk(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d, h = (1.0, 0.6, 0.75) if compact else (_u(rng, 1.2, 1.6), _u(rng, 0.65, 0.75), 0.75)
    mw = 0.5
    return [
        (0.0, 0.0, h - 0.03, w, d, h, "top"),
        (0.0, 0.0, 0.0, 0.42, d, h - 0.03, "body"),
        (0.03, d, 0.05, 0.39, d + 0.015, h - 0.35, "drawer"),
        (0.03, d, h - 0.33, 0.39, d + 0.015, h - 0.07, "drawer"),
        (w - 0.05, 0.03, 0.0, w - 0.02, d - 0.03, h - 0.03, "leg"),
        (w / 2 - mw / 2 + 0.1, 0.05, h, w / 2 + mw / 2 + 0.1, 0.1, h + 0.33, "monitor"),
        (w / 2 + 0.06, 0.1, h, w / 2 + 0.14, 0.2, h + 0.02, "monitor"),
    ]


def _lamp(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    h = _u(rng, 1.45, 1.65)
    return [
        (0.03, 0.03, 0.0, 0.31, 0.31, 0.03, "base"),
        (0.155, 0.155, 0.03, 0.185, 0.185, h - 0.3, "pole"),
        (0.0, 0.0, h - 0.32, 0.34, 0.34, h, "shade"),
    ]


def _plant(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    s = _u(rng, 0.8, 1.2)
    pot, leaves = 0.3 * s, 0.44 * s
    off = (leaves - pot) / 2
    return [
        (off, off, 0.0, off + pot, off + pot, 0.32 * s, "pot"),
        (0.0, 0.0, 0.32 * s, leaves, leaves, 0.72 * s, "leaves"),
        (0.07 * s, 0.07 * s, 0.72 * s, leaves - 0.07 * s, leaves - 0.07 * s, 0.98 * s, "leaves"),
    ]


def _picture(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, h = _u(rng, 0.4, 1.0), _u(rng, 0.3, 0.6)
    return [
        (0.0, 0.0, 0.0, w, 0.03, h, "frame"),
        (0.04, 0.03, 0.04, w - 0.04, 0.035, h - 0.04, "canvas"),
    ]


def _mirror(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, h = _u(rng, 0.5, 0.7), _u(rng, 0.6, 0.8)
    return [
        (0.0, 0.0, 0.0, w, 0.025, h, "frame"),
        (0.03, 0.025, 0.03, w - 0.03, 0.03, h - 0.03, "glass"),
    ]


def _rug(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    if room == "bathroom":
        w, d = _u(rng, 0.7, 0.9), _u(rng, 0.5, 0.6)
    elif room == "hallway":
        w, d = _u(rng, 1.2, 1.8), _u(rng, 0.6, 0.8)
    else:
        w, d = _u(rng, 1.4, 2.2), _u(rng, 0.9, 1.5)
    return [(0.0, 0.0, 0.0, w, d, 0.012, "rug")]


def _coat_rack(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    return [
        (0.0, 0.0, 0.0, 0.4, 0.4, 0.04, "base"),
        (0.18, 0.18, 0.04, 0.22, 0.22, 1.75, "pole"),
        (0.04, 0.18, 1.6, 0.36, 0.22, 1.63, "pole"),
        (0.18, 0.04, 1.66, 0.22, 0.36, 1.69, "pole"),
        (0.06, 0.22, 0.85, 0.3, 0.36, 1.6, "coat"),
    ]


def _washing_machine(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d, h = 0.6, 0.6, 0.85
    return [
        (0.0, 0.0, 0.0, w, d, h, "body"),
        (0.1, d, 0.16, 0.5, d + 0.01, 0.56, "ring"),
        (0.14, d + 0.01, 0.2, 0.46, d + 0.03, 0.52, "door"),
        (0.02, d, 0.68, w - 0.02, d + 0.01, 0.8, "panel"),
    ]


def _basket(rng: np.random.Generator, room: str, compact: bool = False) -> list[LocalPart]:
    w, d, h = _u(rng, 0.4, 0.5), _u(rng, 0.32, 0.38), _u(rng, 0.45, 0.55)
    return [
        (0.0, 0.0, 0.0, w, d, h, "basket"),
        (0.04, 0.04, h, w - 0.04, d - 0.04, h + 0.06, "clothes"),
    ]


OBJECT_SPECS: dict[str, ObjectSpec] = {
    "bed": ObjectSpec("wall", _bed, priority=10),
    "sofa": ObjectSpec("wall", _sofa, priority=10),
    "bathtub": ObjectSpec("corner", _bathtub, priority=10),
    "wardrobe": ObjectSpec("wall", _wardrobe, priority=15),
    "fridge": ObjectSpec("corner", _fridge, priority=15),
    "stove": ObjectSpec("wall", _stove, priority=16),
    "sink": ObjectSpec("wall", _sink, priority=16),
    "toilet": ObjectSpec("wall", _toilet, priority=18),
    "desk": ObjectSpec("wall", _desk, priority=15),
    "washing machine": ObjectSpec("wall", _washing_machine, priority=15),
    "tv": ObjectSpec("wall", _tv, priority=20),
    "shelf": ObjectSpec("wall", _shelf, priority=25),
    "cabinet": ObjectSpec("wall", _cabinet, priority=25),
    "table": ObjectSpec("front", _table, targets=("sofa",), priority=30),
    "nightstand": ObjectSpec("beside", _nightstand, targets=("bed",), priority=35),
    "chair": ObjectSpec("near", _chair, targets=("table", "desk"), priority=40),
    "lamp": ObjectSpec("corner", _lamp, priority=45),
    "plant": ObjectSpec("corner", _plant, priority=46),
    "coat rack": ObjectSpec("corner", _coat_rack, priority=45),
    "basket": ObjectSpec("wall", _basket, priority=45),
    "mirror": ObjectSpec("hang", _mirror, targets=("sink",), hang_z=1.55, priority=60),
    "picture": ObjectSpec("hang", _picture, targets=("sofa", "bed"), hang_z=1.6, priority=61),
    "rug": ObjectSpec("floor", _rug, priority=70),
}
"""Object class -> shape and placement rule. Every class in the plausibility table needs one."""


def build_shape(
    label: str, rng: np.random.Generator, room: str, compact: bool = False
) -> list[LocalPart]:
    """Parts of a new ``label`` instance, shifted so the shape's local box starts at 0."""
    parts = OBJECT_SPECS[label].builder(rng, room, compact)
    lo = np.array([p[:3] for p in parts], dtype=np.float64).min(axis=0)
    return [
        (x0 - lo[0], y0 - lo[1], z0, x1 - lo[0], y1 - lo[1], z1, name)  # heights kept as built
        for (x0, y0, z0, x1, y1, z1, name) in parts
    ]


def local_extent(parts: list[LocalPart]) -> tuple[float, float, float]:
    """(width along local x, depth along local y, height) of a shape, metres."""
    arr = np.array([p[:6] for p in parts], dtype=np.float64)
    return float(arr[:, 3].max()), float(arr[:, 4].max()), float(arr[:, 5].max())


def footprint_size(parts: list[LocalPart], facing: str) -> tuple[float, float]:
    """World (size_x, size_y) of the shape's footprint when its front points to ``facing``."""
    w, d, _ = local_extent(parts)
    return (w, d) if facing in ("+y", "-y") else (d, w)


def place_parts(
    parts: list[LocalPart], facing: str, origin: tuple[float, float, float]
) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """World boxes ``(lo (3,), hi (3,), part_name)`` of a shape turned to ``facing`` whose
    footprint's minimum corner is at ``origin`` (x, y) and whose base is at height origin z."""
    if facing not in FACINGS:
        raise ValueError(f"facing must be one of {FACINGS}, got {facing!r}")
    w, d, _ = local_extent(parts)
    ox, oy, oz = origin
    out = []
    for x0, y0, z0, x1, y1, z1, name in parts:
        if facing == "+y":
            xs, ys = (x0, x1), (y0, y1)
        elif facing == "-y":
            xs, ys = (w - x1, w - x0), (d - y1, d - y0)
        elif facing == "+x":  # local +y -> world +x, local +x -> world -y
            xs, ys = (y0, y1), (w - x1, w - x0)
        else:  # "-x": local +y -> world -x, local +x -> world +y
            xs, ys = (d - y1, d - y0), (x0, x1)
        lo = np.array([ox + xs[0], oy + ys[0], oz + z0])
        hi = np.array([ox + xs[1], oy + ys[1], oz + z1])
        out.append((lo, hi, name))
    return out
