"""Geometry of boxes and the words for it: overlaps, compass directions, template captions.

World frame: metres, z up; **x points east and y points north** (the convention of every
``position_relation`` and caption here). Boxes are axis-aligned, given as ``(lo, hi)`` corner
arrays of shape (3,) (or (2,) for the x-y footprint).

Position relations follow the supplement's listings: ``"b to the southeast of a"`` says where
the end node b lies seen from the start node a; ``"a in the center of b"`` / ``"a in the north
of b"`` says where a lies inside b.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
    "article",
    "box_distance",
    "box_iou",
    "box_overlap_xy",
    "compass",
    "join_words",
    "object_object_relation",
    "position_in",
    "position_relative",
    "region_caption",
]

_COMPASS = ("east", "northeast", "north", "northwest", "west", "southwest", "south", "southeast")


def box_iou(a_lo: np.ndarray, a_hi: np.ndarray, b_lo: np.ndarray, b_hi: np.ndarray) -> float:
    """Intersection over union of two axis-aligned boxes (any dimension: 2 for x-y, 3 for 3D)."""
    a_lo, a_hi, b_lo, b_hi = (np.asarray(x, dtype=np.float64) for x in (a_lo, a_hi, b_lo, b_hi))
    inter = np.prod(np.clip(np.minimum(a_hi, b_hi) - np.maximum(a_lo, b_lo), 0.0, None))
    va = np.prod(np.clip(a_hi - a_lo, 0.0, None))
    vb = np.prod(np.clip(b_hi - b_lo, 0.0, None))
    union = va + vb - inter
    return float(inter / union) if union > 0 else 0.0


def box_distance(a_lo: np.ndarray, a_hi: np.ndarray, b_lo: np.ndarray, b_hi: np.ndarray) -> float:
    """Euclidean gap between two boxes, metres (0 when they touch or overlap)."""
    a_lo, a_hi, b_lo, b_hi = (np.asarray(x, dtype=np.float64) for x in (a_lo, a_hi, b_lo, b_hi))
    gap = np.maximum(0.0, np.maximum(a_lo - b_hi, b_lo - a_hi))
    return float(np.linalg.norm(gap))


def box_overlap_xy(a_lo: np.ndarray, a_hi: np.ndarray, b_lo: np.ndarray, b_hi: np.ndarray) -> float:
    """Share of a's x-y footprint that lies over b's footprint, in [0, 1]."""
    a_lo, a_hi, b_lo, b_hi = (np.asarray(x, dtype=np.float64)[:2] for x in (a_lo, a_hi, b_lo, b_hi))
    inter = np.prod(np.clip(np.minimum(a_hi, b_hi) - np.maximum(a_lo, b_lo), 0.0, None))
    area = np.prod(np.clip(a_hi - a_lo, 0.0, None))
    return float(inter / area) if area > 0 else 0.0


def compass(dx: float, dy: float) -> str:
    """The compass word for a direction in the x (east) - y (north) plane."""
    angle = np.degrees(np.arctan2(dy, dx)) % 360.0
    return _COMPASS[int(((angle + 22.5) % 360.0) // 45.0)]


def position_relative(
    a_center: Sequence[float] | np.ndarray,
    b_center: Sequence[float] | np.ndarray,
    still: float = 0.2,
) -> str:
    """Where b lies seen from a: ``"b to the southeast of a"`` (``"b at a"`` when closer than
    ``still`` metres in x-y)."""
    dx, dy = float(b_center[0] - a_center[0]), float(b_center[1] - a_center[1])
    if np.hypot(dx, dy) < still:
        return "b at a"
    return f"b to the {compass(dx, dy)} of a"


def _zone(t: float) -> int:
    """Which third of [0, 1] holds t: 0, 1 or 2."""
    return 0 if t < 1 / 3 else (2 if t > 2 / 3 else 1)


_ZONE_WORDS = {
    (1, 1): "center",
    (2, 1): "east",
    (0, 1): "west",
    (1, 2): "north",
    (1, 0): "south",
    (2, 2): "northeast",
    (0, 2): "northwest",
    (2, 0): "southeast",
    (0, 0): "southwest",
}


def zone_word(point: Sequence[float] | np.ndarray, lo: np.ndarray, hi: np.ndarray) -> str:
    """``"center"``, ``"north"``, ``"southwest"``, ... : the 3x3 cell of the x-y box ``lo``-``hi``
    that holds ``point`` (clipped into the box)."""
    lo, hi = np.asarray(lo, dtype=np.float64)[:2], np.asarray(hi, dtype=np.float64)[:2]
    size = np.maximum(hi - lo, 1e-9)
    t = np.clip((np.asarray(point, dtype=np.float64)[:2] - lo) / size, 0.0, 1.0)
    return _ZONE_WORDS[(_zone(float(t[0])), _zone(float(t[1])))]


def position_in(a_center: Sequence[float], b_lo: np.ndarray, b_hi: np.ndarray) -> str:
    """Where a lies within (or next to) box b: ``"a in the center of b"``, ``"a in the north of
    b"``, or ``"a outside b, to the east"`` when a's centre is outside b's footprint."""
    lo, hi = np.asarray(b_lo, dtype=np.float64)[:2], np.asarray(b_hi, dtype=np.float64)[:2]
    p = np.asarray(a_center, dtype=np.float64)[:2]
    if np.all(p >= lo) and np.all(p <= hi):
        return f"a in the {zone_word(p, lo, hi)} of b"
    c = (lo + hi) / 2
    return f"a outside b, to the {compass(*(p - c))}"


def object_object_relation(
    a_lo: np.ndarray,
    a_hi: np.ndarray,
    b_lo: np.ndarray,
    b_hi: np.ndarray,
    next_to: float = 0.3,
    near: float = 1.0,
    on_gap: float = 0.1,
    on_overlap: float = 0.5,
) -> tuple[str, str] | None:
    """ConceptGraphs-style relation of object a to object b from their boxes.

    Returns ``(relationship, position_relation)`` with relationship ``"on"`` (a rests on b: a's
    bottom within ``on_gap`` of b's top and at least ``on_overlap`` of a's footprint over b),
    ``"under"`` (the reverse), ``"next to"`` (gap below ``next_to`` m, or overlapping boxes),
    ``"near"`` (gap below ``near`` m), or None when farther apart.
    """
    a_lo, a_hi, b_lo, b_hi = (np.asarray(x, dtype=np.float64) for x in (a_lo, a_hi, b_lo, b_hi))
    gap = box_distance(a_lo, a_hi, b_lo, b_hi)
    if gap > near:
        return None
    ac, bc = (a_lo + a_hi) / 2, (b_lo + b_hi) / 2
    if abs(a_lo[2] - b_hi[2]) <= on_gap and box_overlap_xy(a_lo, a_hi, b_lo, b_hi) >= on_overlap:
        return "on", "a above b"
    if abs(b_lo[2] - a_hi[2]) <= on_gap and box_overlap_xy(b_lo, b_hi, a_lo, a_hi) >= on_overlap:
        return "under", "a below b"
    rel = "next to" if gap <= next_to else "near"
    return rel, position_relative(ac, bc)


def article(noun: str) -> str:
    """``"a sink"`` / ``"an oven"``."""
    return f"{'an' if noun[:1].lower() in 'aeiou' else 'a'} {noun}"


def join_words(words: Sequence[str]) -> str:
    """``"a, b and c"``."""
    words = list(words)
    if not words:
        return ""
    if len(words) == 1:
        return words[0]
    return ", ".join(words[:-1]) + " and " + words[-1]


def region_caption(
    label: str,
    center: Sequence[float],
    scene_lo: np.ndarray,
    scene_hi: np.ndarray,
    objects: Sequence[str] = (),
    max_objects: int = 3,
) -> str:
    """``"A kitchen at the northwest of the apartment. Main objects include a stove, a sink and a
    fridge."`` — ``objects`` are class names, most important first."""
    where = zone_word(center, scene_lo, scene_hi)
    where_txt = (
        "in the center of the apartment"
        if where == "center"
        else f"at the {where} of the apartment"
    )
    text = f"{article(label).capitalize()} {where_txt}."
    names = list(dict.fromkeys(objects))[:max_objects]
    if names:
        text += f" Main objects include {join_words([article(n) for n in names])}."
    return text
