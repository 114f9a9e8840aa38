"""Looks of the synthetic apartment: a base colour plus a procedural pattern per surface.

Patterns are functions of the world position of a surface point (and of which axis the face's
normal runs along), so a surface looks the same from every view. Face coordinates ``(u, v)`` in
metres: on horizontal faces ``u = x, v = y``; on faces whose normal runs along x, ``u = y,
v = z``; along y, ``u = x, v = z``.

Edit :data:`OBJECT_LOOKS`, :data:`FLOOR_LOOKS` and :data:`WALL_LOOKS` to restyle the scene.
Instances of one class get a small hue / brightness jitter (:func:`jitter`), so the kitchen sink
and the bathroom sink look alike, as in real homes.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, replace
from typing import cast

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CEILING_LOOK",
    "FLOOR_LOOKS",
    "OBJECT_LOOKS",
    "PATTERNS",
    "WALL_LOOKS",
    "Look",
    "WallLook",
    "albedo",
    "jitter",
    "wall_albedo",
]

RGB = tuple[float, float, float]

PATTERNS: tuple[str, ...] = (
    "plain",
    "noise",
    "stripes",
    "hstripes",
    "checker",
    "tiles",
    "planks",
    "wood",
    "dots",
    "books",
    "painting",
    "screen",
    "weave",
    "glass",
)
"""Known procedural patterns."""


@dataclass(frozen=True)
class Look:
    """Appearance of one surface: ``color`` modulated by ``pattern``."""

    color: RGB
    """Base colour, sRGB in [0, 1]."""
    pattern: str = "plain"
    """One of :data:`PATTERNS`."""
    color2: RGB | None = None
    """Second colour of two-colour patterns (stripes, checker, dots, grout of tiles...)."""
    scale: float = 0.1
    """Period of the pattern, metres (tile size, stripe period, plank width, ...)."""
    strength: float = 0.08
    """Amplitude of the brightness modulation (noise, grain, tile tone), 0..1."""
    hue_jitter: float = 0.02
    """Largest hue shift between instances of one class (fraction of the colour circle)."""
    seed: int = 0
    """Offsets the noise of this look (set per instance)."""

    def __post_init__(self) -> None:
        if self.pattern not in PATTERNS:
            raise ValueError(f"unknown pattern {self.pattern!r}; known: {PATTERNS}")


@dataclass(frozen=True)
class WallLook:
    """A wall: paint above, optionally tiles below ``lower_height``, a baseboard at the floor."""

    upper: Look
    """Look above ``lower_height``."""
    lower: Look | None = None
    """Look from the baseboard to ``lower_height`` (tiles in wet rooms), or None."""
    lower_height: float = 1.2
    """Top of the lower look, metres."""
    baseboard: Look = Look((0.92, 0.91, 0.88))
    """Look of the baseboard below ``baseboard_height``."""
    baseboard_height: float = 0.08
    """Baseboard height, metres."""


_OAK: RGB = (0.70, 0.52, 0.33)
_WALNUT: RGB = (0.42, 0.28, 0.18)
_CHROME: RGB = (0.74, 0.76, 0.80)
_BLACK: RGB = (0.10, 0.10, 0.11)
_WHITE: RGB = (0.94, 0.94, 0.93)

OBJECT_LOOKS: dict[str, dict[str, Look]] = {
    "table": {
        "top": Look(_OAK, "wood", scale=0.04, strength=0.12),
        "leg": Look((0.55, 0.40, 0.25), "wood", scale=0.04, strength=0.1),
    },
    "chair": {
        "seat": Look((0.66, 0.24, 0.20), "noise", scale=0.02, strength=0.15),
        "back": Look((0.66, 0.24, 0.20), "noise", scale=0.02, strength=0.15),
        "leg": Look((0.22, 0.22, 0.24)),
    },
    "sofa": {
        "base": Look((0.30, 0.38, 0.52), "noise", scale=0.025, strength=0.15),
        "back": Look((0.30, 0.38, 0.52), "noise", scale=0.025, strength=0.15),
        "arm": Look((0.28, 0.35, 0.49), "noise", scale=0.025, strength=0.15),
        "cushion": Look((0.37, 0.45, 0.60), "noise", scale=0.025, strength=0.15),
        "leg": Look(_WALNUT),
    },
    "bed": {
        "headboard": Look(_WALNUT, "wood", scale=0.05, strength=0.12),
        "frame": Look(_WALNUT, "wood", scale=0.05, strength=0.12),
        "leg": Look(_WALNUT),
        "mattress": Look((0.92, 0.90, 0.84), "noise", scale=0.05, strength=0.05),
        "blanket": Look(
            (0.24, 0.44, 0.60), "stripes", (0.86, 0.85, 0.80), scale=0.2, strength=0.08
        ),
        "pillow": Look((0.97, 0.97, 0.95), "noise", scale=0.05, strength=0.04),
    },
    "nightstand": {
        "plinth": Look((0.30, 0.22, 0.15)),
        "body": Look(_OAK, "wood", scale=0.04, strength=0.12),
        "drawer": Look((0.78, 0.60, 0.40), "wood", scale=0.04, strength=0.1),
        "handle": Look(_CHROME),
    },
    "wardrobe": {
        "body": Look((0.84, 0.83, 0.79)),
        "door": Look((0.88, 0.87, 0.82), "hstripes", (0.84, 0.83, 0.78), scale=0.3, strength=0.03),
        "handle": Look(_CHROME),
    },
    "shelf": {
        "frame": Look(_WALNUT, "wood", scale=0.04, strength=0.12),
        "books": Look((0.55, 0.35, 0.30), "books", scale=0.035, strength=0.2, hue_jitter=0.0),
    },
    "cabinet": {
        "plinth": Look((0.25, 0.25, 0.26)),
        "body": Look((0.52, 0.62, 0.57)),
        "top": Look(_OAK, "wood", scale=0.04, strength=0.12),
        "door": Look((0.57, 0.67, 0.62), "noise", scale=0.1, strength=0.04),
        "handle": Look(_CHROME),
    },
    "sink": {
        "body": Look((0.90, 0.90, 0.88)),
        "door": Look((0.93, 0.93, 0.91)),
        "handle": Look(_CHROME),
        "basin": Look((0.97, 0.97, 0.97), "noise", scale=0.05, strength=0.03),
        "bowl": Look((0.66, 0.69, 0.73), "dots", (0.45, 0.47, 0.5), scale=0.05),
        "faucet": Look(_CHROME, "hstripes", (0.55, 0.57, 0.62), scale=0.02),
    },
    "toilet": {
        "tank": Look(_WHITE, "noise", scale=0.05, strength=0.03),
        "bowl": Look(_WHITE, "noise", scale=0.05, strength=0.03),
        "seat": Look((0.98, 0.98, 0.98)),
        "button": Look(_CHROME),
    },
    "bathtub": {
        "tub": Look((0.95, 0.95, 0.96), "noise", scale=0.08, strength=0.03),
        "water": Look((0.55, 0.74, 0.86), "noise", scale=0.1, strength=0.1),
        "faucet": Look(_CHROME),
    },
    "stove": {
        "body": Look((0.78, 0.78, 0.80), "hstripes", (0.72, 0.72, 0.75), scale=0.01),
        "cooktop": Look(_BLACK),
        "burner": Look((0.32, 0.30, 0.30), "dots", (0.6, 0.2, 0.1), scale=0.08),
        "panel": Look((0.30, 0.30, 0.32)),
        "oven door": Look((0.14, 0.14, 0.17), "glass", scale=0.2, strength=0.15),
        "handle": Look(_CHROME),
    },
    "fridge": {
        "body": Look((0.86, 0.87, 0.89)),
        "door": Look((0.90, 0.91, 0.93), "noise", scale=0.2, strength=0.03),
        "handle": Look((0.45, 0.46, 0.50)),
    },
    "tv": {
        "stand": Look(_WALNUT, "wood", scale=0.05, strength=0.12),
        "foot": Look(_BLACK),
        "bezel": Look((0.07, 0.07, 0.08)),
        "screen": Look((0.05, 0.07, 0.13), "screen", strength=0.5),
    },
    "desk": {
        "top": Look((0.88, 0.88, 0.85)),
        "body": Look((0.84, 0.84, 0.81)),
        "drawer": Look((0.80, 0.80, 0.77)),
        "leg": Look((0.35, 0.35, 0.38)),
        "monitor": Look((0.08, 0.08, 0.09), "screen", strength=0.3),
    },
    "lamp": {
        "base": Look((0.15, 0.15, 0.16)),
        "pole": Look((0.15, 0.15, 0.16)),
        "shade": Look((0.96, 0.88, 0.68), "noise", scale=0.03, strength=0.06),
    },
    "plant": {
        "pot": Look((0.74, 0.40, 0.25), "hstripes", (0.66, 0.34, 0.21), scale=0.1),
        "leaves": Look((0.20, 0.50, 0.22), "noise", scale=0.03, strength=0.45),
    },
    "picture": {
        "frame": Look((0.55, 0.44, 0.24), "wood", scale=0.02, strength=0.1),
        "canvas": Look(
            (0.28, 0.48, 0.70), "painting", (0.92, 0.72, 0.40), scale=0.12, hue_jitter=0.3
        ),
    },
    "mirror": {
        "frame": Look(_CHROME),
        "glass": Look((0.74, 0.81, 0.86), "glass", scale=0.3, strength=0.12),
    },
    "rug": {
        "rug": Look((0.62, 0.24, 0.24), "checker", (0.86, 0.76, 0.56), scale=0.25, hue_jitter=0.08),
    },
    "coat rack": {
        "base": Look(_WALNUT),
        "pole": Look(_WALNUT, "wood", scale=0.03),
        "coat": Look((0.32, 0.36, 0.26), "noise", scale=0.03, strength=0.2, hue_jitter=0.1),
    },
    "washing machine": {
        "body": Look((0.95, 0.95, 0.95)),
        "ring": Look(_CHROME),
        "door": Look((0.20, 0.26, 0.32), "glass", scale=0.15, strength=0.2),
        "panel": Look((0.84, 0.84, 0.87), "dots", (0.3, 0.3, 0.35), scale=0.06),
    },
    "basket": {
        "basket": Look((0.70, 0.55, 0.35), "weave", (0.58, 0.44, 0.27), scale=0.02, strength=0.1),
        "clothes": Look((0.40, 0.50, 0.70), "noise", scale=0.03, strength=0.25, hue_jitter=0.2),
    },
}
"""Object class -> part name -> look."""

FLOOR_LOOKS: dict[str, Look] = {
    "living room": Look((0.66, 0.49, 0.32), "planks", scale=0.18, strength=0.12),
    "bedroom": Look((0.56, 0.40, 0.27), "planks", scale=0.14, strength=0.12),
    "office": Look((0.44, 0.47, 0.52), "noise", scale=0.03, strength=0.18),
    "dining room": Look((0.46, 0.31, 0.21), "planks", scale=0.2, strength=0.12),
    "hallway": Look((0.82, 0.81, 0.78), "checker", (0.28, 0.28, 0.30), scale=0.4),
    "kitchen": Look((0.84, 0.80, 0.72), "tiles", (0.50, 0.48, 0.45), scale=0.4, strength=0.06),
    "bathroom": Look((0.74, 0.84, 0.90), "tiles", (0.95, 0.95, 0.95), scale=0.2, strength=0.06),
    "laundry room": Look((0.58, 0.58, 0.60), "tiles", (0.40, 0.40, 0.42), scale=0.3, strength=0.08),
}
"""Room type -> floor look."""

WALL_LOOKS: dict[str, WallLook] = {
    "living room": WallLook(Look((0.88, 0.84, 0.76), "noise", scale=0.3, strength=0.04)),
    "bedroom": WallLook(Look((0.70, 0.78, 0.86), "stripes", (0.76, 0.82, 0.89), scale=0.16)),
    "office": WallLook(Look((0.74, 0.82, 0.72), "noise", scale=0.3, strength=0.04)),
    "dining room": WallLook(
        Look((0.86, 0.70, 0.58), "noise", scale=0.3, strength=0.04),
        lower=Look((0.55, 0.38, 0.26), "wood", scale=0.05, strength=0.1),
        lower_height=0.9,
    ),
    "hallway": WallLook(Look((0.80, 0.80, 0.79), "noise", scale=0.3, strength=0.04)),
    "kitchen": WallLook(
        Look((0.90, 0.90, 0.84), "noise", scale=0.3, strength=0.04),
        lower=Look((0.93, 0.93, 0.91), "tiles", (0.7, 0.7, 0.7), scale=0.15, strength=0.04),
        lower_height=1.4,
    ),
    "bathroom": WallLook(
        Look((0.94, 0.94, 0.94), "noise", scale=0.3, strength=0.03),
        lower=Look((0.82, 0.90, 0.94), "tiles", (0.96, 0.96, 0.96), scale=0.2, strength=0.05),
        lower_height=1.8,
    ),
    "laundry room": WallLook(
        Look((0.90, 0.88, 0.70), "noise", scale=0.3, strength=0.04),
        lower=Look((0.62, 0.62, 0.64), "tiles", (0.45, 0.45, 0.47), scale=0.3, strength=0.05),
        lower_height=1.2,
    ),
}
"""Room type -> wall look (the side of a wall facing a room takes that room's look)."""

CEILING_LOOK = Look((0.95, 0.95, 0.94), "noise", scale=0.5, strength=0.03)
"""Ceiling of every room."""

DEFAULT_LOOK = Look((0.7, 0.7, 0.7))
"""For surfaces no table covers (e.g. an unknown part name)."""


def jitter(look: Look, brightness: float, hue: float, seed: int) -> Look:
    """``look`` for one instance: brightness scaled by ``1 + brightness``, hue shifted by
    ``hue * look.hue_jitter`` (``hue`` in [-1, 1]), noise offset by ``seed``."""

    def shift(c: RGB) -> RGB:
        h, s, v = colorsys.rgb_to_hsv(*c)
        r, g, b = colorsys.hsv_to_rgb(
            (h + hue * look.hue_jitter) % 1.0, s, min(1.0, v * (1 + brightness))
        )
        return (round(r, 4), round(g, 4), round(b, 4))

    color2 = None if look.color2 is None else shift(look.color2)
    return replace(look, color=shift(look.color), color2=color2, seed=int(seed))


# --- pattern evaluation ---------------------------------------------------------------------
def _hash2(ix: np.ndarray, iy: np.ndarray, seed: int) -> NDArray[np.float32]:
    """Deterministic hash of integer lattice points -> float32 in [0, 1)."""
    h = (
        ix.astype(np.int64) * 374761393
        + iy.astype(np.int64) * 668265263
        + seed * 144665
        + 1013904223
    ) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    scaled = (h & 0xFFFFFF).astype(np.float32) * np.float32(1.0 / 16777216.0)
    return cast(NDArray[np.float32], scaled)


def _noise2(u: np.ndarray, v: np.ndarray, seed: int) -> NDArray[np.float32]:
    """Smooth value noise in [0, 1] with unit lattice spacing."""
    fu = np.floor(u)
    fv = np.floor(v)
    iu = fu.astype(np.int64)
    iv = fv.astype(np.int64)
    su = u - fu
    sv = v - fv
    su = su * su * (3.0 - 2.0 * su)
    sv = sv * sv * (3.0 - 2.0 * sv)
    a = _hash2(iu, iv, seed)
    b = _hash2(iu + 1, iv, seed)
    c = _hash2(iu, iv + 1, seed)
    d = _hash2(iu + 1, iv + 1, seed)
    top = a + (b - a) * su
    bot = c + (d - c) * su
    return cast(NDArray[np.float32], (top + (bot - top) * sv).astype(np.float32))


def _mix(c1: np.ndarray, c2: np.ndarray, t: np.ndarray) -> np.ndarray:
    return cast(np.ndarray, c1[None, :] + (c2 - c1)[None, :] * t[:, None])


_BOOK_COLOURS = np.array(
    [
        (0.62, 0.16, 0.14),
        (0.16, 0.30, 0.55),
        (0.85, 0.78, 0.55),
        (0.20, 0.45, 0.30),
        (0.15, 0.15, 0.18),
        (0.80, 0.45, 0.15),
        (0.55, 0.50, 0.62),
        (0.90, 0.90, 0.86),
    ],
    dtype=np.float32,
)


def face_uv(points: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Face coordinates (u, v) of world ``points`` (N, 3) on faces whose normal runs along
    ``axis`` (N,) (0 = x, 1 = y, 2 = z)."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    u = np.where(axis == 0, y, x)
    v = np.where(axis == 2, y, z)
    return u, v


def albedo(look: Look, points: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Surface colour (N, 3) float32 in [0, 1] of ``look`` at world ``points`` (N, 3)."""
    u, v = face_uv(points, axis)
    c1 = np.asarray(look.color, dtype=np.float32)
    c2 = np.asarray(look.color2 if look.color2 is not None else look.color, dtype=np.float32)
    s = np.float32(look.scale)
    k = np.float32(look.strength)
    seed = look.seed
    p = look.pattern
    n = len(u)
    if p == "plain":
        tone = 1.0 + 0.06 * (_noise2(u / 0.4, v / 0.4, seed) - 0.5)
        return c1[None, :] * tone[:, None]
    if p == "noise":
        nz = 0.6 * _noise2(u / s, v / s, seed) + 0.4 * _noise2(u / (s / 3), v / (s / 3), seed + 1)
        return c1[None, :] * (1.0 + 2.0 * k * (nz - 0.5))[:, None]
    if p in ("stripes", "hstripes"):
        coord = u if p == "stripes" else v
        t = ((coord / s) % 1.0 < 0.5).astype(np.float32)
        tone = 1.0 + 0.04 * (_noise2(u / 0.3, v / 0.3, seed) - 0.5)
        return cast(np.ndarray, _mix(c1, c2, t) * tone[:, None])
    if p == "checker":
        t = ((np.floor(u / s) + np.floor(v / s)) % 2 == 1).astype(np.float32)
        tone = 1.0 + 0.06 * (_noise2(u / 0.05, v / 0.05, seed) - 0.5)
        return cast(np.ndarray, _mix(c1, c2, t) * tone[:, None])
    if p == "tiles":
        fu, fv = (u / s) % 1.0, (v / s) % 1.0
        g = 0.006 / s
        grout = (np.minimum(fu, 1 - fu) < g) | (np.minimum(fv, 1 - fv) < g)
        tone = 1.0 + 2.0 * k * (_hash2(np.floor(u / s), np.floor(v / s), seed) - 0.5)
        out = c1[None, :] * tone[:, None]
        out[grout] = c2
        return out
    if p == "planks":
        row = np.floor(v / s)
        length = np.float32(1.3)
        off = _hash2(row, np.zeros_like(row), seed) * length
        along = (u + off) / length
        col = np.floor(along)
        tone = 1.0 + 2.0 * k * (_hash2(row, col, seed + 3) - 0.5)
        grain = np.sin(v * 90.0 + 4.0 * _noise2(u * 2.0, v * 12.0, seed + 5))
        out = c1[None, :] * (tone * (1.0 + 0.04 * grain))[:, None]
        fv = (v / s) % 1.0
        gap = (np.minimum(fv, 1 - fv) * s < 0.003) | ((along % 1.0) * length < 0.004)
        out[gap] *= 0.55
        return cast(np.ndarray, out)
    if p == "wood":
        warp = _noise2(u / 0.25, v / 0.05, seed)
        grain = np.sin(2 * np.pi * (v / s + 1.5 * warp))
        return cast(np.ndarray, c1[None, :] * (1.0 + k * grain)[:, None])
    if p == "dots":
        du, dv = (u / s) % 1.0 - 0.5, (v / s) % 1.0 - 0.5
        t = ((du * du + dv * dv) < 0.09).astype(np.float32)
        return _mix(c1, c2, t)
    if p == "books":
        idx = np.floor(u / s + 0.5 * _hash2(np.floor(v / 0.3), np.zeros(n), seed))
        h = _hash2(idx, np.floor(v / 0.3), seed)
        col = _BOOK_COLOURS[(h * len(_BOOK_COLOURS)).astype(np.int64) % len(_BOOK_COLOURS)]
        tone = 1.0 + k * (_hash2(idx, idx, seed + 9) - 0.5)
        edge = ((u / s) % 1.0) < 0.08
        out = col * tone[:, None]
        out[edge] *= 0.5
        return out
    if p == "painting":
        nz = _noise2(u / s + seed % 97, v / s, seed)
        t = np.clip((nz - 0.3) / 0.4, 0.0, 1.0)
        fine = 1.0 + 0.1 * (_noise2(u / 0.01, v / 0.01, seed + 1) - 0.5)
        return cast(np.ndarray, _mix(c1, c2, t) * fine[:, None])
    if p == "screen":
        tone = 1.0 + k * np.clip((v % 1.0), 0.0, 1.0)
        return cast(np.ndarray, c1[None, :] * tone[:, None])
    if p == "weave":
        t = ((np.floor(u / s) + np.floor(v / s)) % 2 == 1).astype(np.float32)
        tone = 1.0 + 2.0 * k * (_noise2(u / 0.05, v / 0.05, seed) - 0.5)
        return cast(np.ndarray, _mix(c1, c2, t) * tone[:, None])
    if p == "glass":
        streak = 0.5 + 0.5 * np.sin((u + v) / s * 2 * np.pi)
        return cast(np.ndarray, c1[None, :] * (1.0 + k * streak)[:, None])
    raise ValueError(f"unknown pattern {p!r}")


def wall_albedo(look: WallLook, points: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Colour (N, 3) of a wall look at world ``points``: baseboard, lower and upper bands."""
    z = points[:, 2]
    out = albedo(look.upper, points, axis)
    if look.lower is not None:
        m = z < look.lower_height
        if m.any():
            out[m] = albedo(look.lower, points[m], axis[m])
    m = z < look.baseboard_height
    if m.any():
        out[m] = albedo(look.baseboard, points[m], axis[m])
    return out
