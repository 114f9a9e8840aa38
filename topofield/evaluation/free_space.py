"""Region accuracy where robots are (issue 25): in the free space of each room at four heights,
where the camera stood, on surfaces, outside every room, and the answer's calibration.

- Free space: a 5x5 grid per ground-truth room over its box inset :data:`INSET` (0.25 m) from
  its walls, the points inside the polygon at least :data:`INSET` from its edges (an L-shaped
  room keeps its L), at :data:`HEIGHTS` above the floor.
- Poses: every camera centre's floor projection (:data:`POSE_HEIGHT` above the floor), inside
  a ground-truth room.
- Outside: points that are in no room: beyond the layout's box, below the floor, above the
  ceiling; the share answered ``None``.
- Calibration: accuracy per confidence band, over the free-space and pose points.

Each figure for the scene's answer (:class:`~topofield.query.free_space.RegionLocator`, what
the service answers) and, beside it, the field alone (the paper's position inference).

A building is measured storey by storey (each storey's rooms above its own floor, its own
cameras: :func:`~topofield.evaluation.floor_map.evaluate_storeys`), and its scene-wide block is
those blocks pooled (:func:`pool_free_space`): one floor height for every room would measure
the upper storeys' rooms in the slab and the storey below.
"""

from __future__ import annotations

import itertools
from typing import Any, cast

import numpy as np

from topofield.query.free_space import RegionLocator
from topofield.scan.regions import RegionLayout

__all__ = [
    "BANDS",
    "HEIGHTS",
    "INSET",
    "evaluate_free_space",
    "free_space_points",
    "outside_points",
    "pool_free_space",
]

HEIGHTS: tuple[float, ...] = (0.1, 0.6, 1.2, 1.8)
"""Heights above the floor of the free-space grid, metres (a robot's base, a table's top, a
camera, a head)."""
INSET = 0.25
"""How far the grid keeps from a room's walls, metres."""
GRID = 5
"""Grid points per side of a room's box."""
POSE_HEIGHT = 0.05
"""Height above the floor of a camera pose's projection, metres."""
BANDS: tuple[float, ...] = (0.0, 0.5, 0.8, 0.95, 0.99, 1.0 + 1e-9)
"""Edges of the confidence bands of the calibration table."""


def _edge_distance(xy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(N,) distance (m) from each point to the polygon's boundary."""
    a = poly[None, :, :]
    b = np.roll(poly, -1, axis=0)[None, :, :]
    p = xy[:, None, :]
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=2), 1e-12), 0, 1)
    d = p - (a + t[..., None] * ab)
    return cast(np.ndarray, np.sqrt(np.min(np.sum(d * d, axis=2), axis=1)))


def free_space_points(layout: RegionLayout, inset: float = INSET, n: int = GRID) -> np.ndarray:
    """(M, 3) grid points (x, y, region id) of every room (module docstring)."""
    out = []
    for r in layout.regions:
        lo, hi = r.bounds
        lo, hi = lo + inset, hi - inset
        if np.any(hi <= lo):
            continue
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
        xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
        keep = layout.region_of(xy) == r.id
        keep &= _edge_distance(xy, r.polygon) >= inset - 1e-9
        xy = xy[keep]
        out.append(np.concatenate([xy, np.full((len(xy), 1), r.id)], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 3))


def outside_points(layout: RegionLayout, floor: float, ceiling: float) -> np.ndarray:
    """(M, 3) points in no room: 1 m beyond the layout's box on each side (a row along each
    side), and the rooms' centres 0.5 m below the floor and 0.5 m above the ceiling."""
    lo = np.min([r.polygon.min(axis=0) for r in layout.regions], axis=0)
    hi = np.max([r.polygon.max(axis=0) for r in layout.regions], axis=0)
    mid = (lo + hi) / 2
    t = np.linspace(0, 1, 7)
    rows = []
    z = floor + 1.0
    for s in t:
        x = lo[0] + s * (hi[0] - lo[0])
        y = lo[1] + s * (hi[1] - lo[1])
        rows += [[x, lo[1] - 1.0, z], [x, hi[1] + 1.0, z], [lo[0] - 1.0, y, z], [hi[0] + 1.0, y, z]]
    for r in layout.regions:
        c = r.polygon.mean(axis=0)
        if layout.region_of(c[None])[0] != r.id:
            c = mid
        rows += [[c[0], c[1], floor - 0.5], [c[0], c[1], ceiling + 0.5]]
    return np.asarray(rows, dtype=np.float64)


def _labels_of(layout: RegionLayout, rid: np.ndarray) -> np.ndarray:
    return np.array([layout[int(i)].label for i in rid], dtype=object)


def _calibration(conf: np.ndarray, ok: np.ndarray) -> list[dict[str, Any]]:
    """Accuracy, point count and mean confidence per confidence band (:data:`BANDS`)."""
    conf = np.asarray(conf, dtype=np.float64)  # float32 would round the last edge to 1
    rows = []
    for a, b in itertools.pairwise(BANDS):
        sel = (conf >= a) & (conf < b)
        rows.append(
            {
                "band": f"{a:g}-{min(b, 1.0):g}",
                "points": int(sel.sum()),
                "accuracy": float(ok[sel].mean()) if sel.any() else float("nan"),
                "confidence": float(conf[sel].mean()) if sel.any() else float("nan"),
            }
        )
    return rows


def _acc(pred: np.ndarray, gt: np.ndarray) -> float:
    return float(np.mean(pred == gt)) if len(gt) else float("nan")


def floor_height(layout: RegionLayout, points: np.ndarray | None = None) -> float:
    """The floor's z (m): the rooms' lowest ``z_min`` when the layout has one, else the 1st
    percentile of ``points``' z (surface points: the floor is the lowest surface), else 0."""
    zs = [r.z_min for r in layout.regions if r.z_min is not None]
    if zs:
        return float(min(zs))
    if points is not None and len(points):
        return float(np.percentile(points[:, 2], 1))
    return 0.0


def evaluate_free_space(
    locator: RegionLocator,
    layout: RegionLayout,
    camera_centers: np.ndarray | None = None,
    surface: tuple[np.ndarray, np.ndarray] | None = None,
    floor: float | None = None,
) -> dict[str, Any]:
    """The ``free_space`` block (module docstring) of a scene's answer against the ground-truth
    ``layout`` (its rooms, named as the scene names them).

    Args:
        locator: the scene's position -> region answer.
        layout: the ground-truth layout.
        camera_centers: (F, 3) camera positions, metres (the poses' floor projections are
            measured), or None.
        surface: held-out surface points and their ground-truth region ids, or None.
        floor: the floor's z, metres (default: :func:`floor_height`).
    """
    if floor is None:
        floor = floor_height(layout, surface[0] if surface is not None else None)
    query = locator.query
    grid = free_space_points(layout)
    gt_grid = _labels_of(layout, grid[:, 2])
    heights: dict[str, dict[str, Any]] = {}
    conf_all, ok_all, fconf_all, fok_all = [], [], [], []

    def field_answer(pts: np.ndarray, gt: np.ndarray) -> float:
        """The field alone at ``pts``: its accuracy; its confidences kept for calibration."""
        if not len(pts):
            return float("nan")
        pred = query.regions(pts)
        labels = np.array([pred.labels[i] for i in pred.index.tolist()], dtype=object)
        fconf_all.append(pred.probabilities[np.arange(len(pts)), pred.index])
        fok_all.append(labels == gt)
        return _acc(labels, gt)

    for h in HEIGHTS:
        pts = np.concatenate([grid[:, :2], np.full((len(grid), 1), floor + h)], axis=1)
        ans = locator.locate(pts) if len(pts) else None
        pred = np.array(ans.label, dtype=object) if ans is not None else np.zeros(0, object)
        heights[f"{h:g}"] = {
            "answer": _acc(pred, gt_grid),
            "field": field_answer(pts, gt_grid),
            "points": len(pts),
        }
        if ans is not None:
            conf_all.append(ans.confidence)
            ok_all.append(pred == gt_grid)
    out: dict[str, Any] = {"heights": heights, "floor": floor}
    if camera_centers is not None and len(camera_centers):
        xy = np.asarray(camera_centers, dtype=np.float64)[:, :2]
        rid = layout.region_of(xy)
        xy = xy[rid >= 0]
        gt = _labels_of(layout, rid[rid >= 0])
        pts = np.concatenate([xy, np.full((len(xy), 1), floor + POSE_HEIGHT)], axis=1)
        if len(pts):
            ans = locator.locate(pts)
            pred = np.array(ans.label, dtype=object)
            conf_all.append(ans.confidence)
            ok_all.append(pred == gt)
            out["poses"] = {
                "answer": _acc(pred, gt),
                "field": field_answer(pts, gt),
                "points": len(pts),
            }
    if surface is not None and len(surface[0]):
        pts, rid = surface
        gt = _labels_of(layout, rid)
        pred = np.concatenate(
            [
                np.array(locator.locate(pts[s : s + 50_000]).label, dtype=object)
                for s in range(0, len(pts), 50_000)
            ]
        )
        out["surface_answer"] = _acc(pred, gt)
    outside = outside_points(layout, floor, locator.ceiling)
    ans = locator.locate(outside)
    out["outside"] = {
        "none": float(np.mean(ans.index < 0)),
        "points": len(outside),
        "reasons": {k: ans.reason.count(k) for k in sorted(set(filter(None, ans.reason)))},
    }
    if conf_all:
        out["calibration"] = _calibration(np.concatenate(conf_all), np.concatenate(ok_all))
    if fconf_all:
        out["calibration_field"] = _calibration(np.concatenate(fconf_all), np.concatenate(fok_all))
    worst = [v["answer"] for v in heights.values() if v["points"]]
    out["worst_height"] = min(worst) if worst else float("nan")
    return out


def _pooled(parts: list[tuple[float, int]]) -> float:
    """The mean of figures weighted by their point counts (NaN: no points)."""
    n = sum(k for v, k in parts if k and v == v)
    return sum(v * k for v, k in parts if k and v == v) / n if n else float("nan")


def pool_free_space(
    blocks: list[dict[str, Any]], surface_points: list[int] | None = None
) -> dict[str, Any]:
    """One ``free_space`` block of several storeys' (:func:`evaluate_free_space` of each
    storey's rooms above its own floor): every figure the point-weighted mean of the storeys'
    (``surface_answer`` weighted by ``surface_points``, each storey's held-out surface points),
    the outside counts and the calibration bands summed, ``floor`` the storeys' floors
    (a list) and ``storeys`` their count."""
    if not blocks:
        raise ValueError("pool_free_space needs at least one storey's block")
    heights: dict[str, dict[str, Any]] = {}
    for h in blocks[0]["heights"]:
        rows = [b["heights"][h] for b in blocks if h in b["heights"]]
        heights[h] = {
            "answer": _pooled([(r["answer"], r["points"]) for r in rows]),
            "field": _pooled([(r["field"], r["points"]) for r in rows]),
            "points": sum(r["points"] for r in rows),
        }
    out: dict[str, Any] = {
        "heights": heights,
        "floor": [b["floor"] for b in blocks],
        "storeys": len(blocks),
    }
    poses = [b["poses"] for b in blocks if "poses" in b]
    if poses:
        out["poses"] = {
            "answer": _pooled([(r["answer"], r["points"]) for r in poses]),
            "field": _pooled([(r["field"], r["points"]) for r in poses]),
            "points": sum(r["points"] for r in poses),
        }
    weights = surface_points or [1] * len(blocks)
    surf = [
        (b["surface_answer"], n)
        for b, n in zip(blocks, weights, strict=True)
        if "surface_answer" in b
    ]
    if surf:
        out["surface_answer"] = _pooled(surf)
    outside = [b["outside"] for b in blocks]
    reasons: dict[str, int] = {}
    for o in outside:
        for k, n in o["reasons"].items():
            reasons[k] = reasons.get(k, 0) + n
    out["outside"] = {
        "none": _pooled([(o["none"], o["points"]) for o in outside]),
        "points": sum(o["points"] for o in outside),
        "reasons": dict(sorted(reasons.items())),
    }
    for key in ("calibration", "calibration_field"):
        tables = [b[key] for b in blocks if key in b]
        if not tables:
            continue
        rows = []
        for k, first in enumerate(tables[0]):
            band = [t[k] for t in tables]
            rows.append(
                {
                    "band": first["band"],
                    "points": sum(r["points"] for r in band),
                    "accuracy": _pooled([(r["accuracy"], r["points"]) for r in band]),
                    "confidence": _pooled([(r["confidence"], r["points"]) for r in band]),
                }
            )
        out[key] = rows
    worst = [v["answer"] for v in heights.values() if v["points"]]
    out["worst_height"] = min(worst) if worst else float("nan")
    return out
