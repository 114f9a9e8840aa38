"""Floors found from geometry against a building's ground truth (issue 27).

Storeys are matched to the truth by floor height (one to one, nearest first, within a
tolerance); a surface point's storey is right when the storey it is given is the one matched to
the storey whose height band holds it (points on a flight of stairs, which belong to no single
storey, are left out and counted apart); a flight is found when a connector joins the two
matched storeys and covers at least half of the flight's footprint.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from topofield.floors import FloorLayout, Stairs, SurfaceSample
from topofield.scan.camera import backproject, pixel_grid
from topofield.scan.ground_truth import BuildingTruth, StairsTruth
from topofield.scan.scan import Scan

__all__ = ["FloorsEvaluation", "evaluate_floors", "match_floors", "surface_points"]


def surface_points(
    scan: Scan, stride: int = 8, frame_step: int = 1, poses: np.ndarray | None = None
) -> np.ndarray:
    """(N, 3) world points of every ``stride``-th pixel (each direction) of every
    ``frame_step``-th frame, where the depth is valid: what a storey is judged on.

    ``poses``: (F, 4, 4) camera-to-world poses to place the points with instead of the scan's
    (the exact poses of a scan recorded with drift, for the points' true storeys); the same
    pixels either way, so the two arrays pair up row by row."""
    out = []
    lo, hi = scan.depth_range
    for frame in scan.frames(range(0, len(scan), frame_step)):
        h, w = frame.depth.shape
        pix = pixel_grid(w, h)
        pix = pix[(pix[:, 0] % stride == stride // 2) & (pix[:, 1] % stride == stride // 2)]
        pose = frame.pose if poses is None else poses[frame.index]
        pts, valid = backproject(frame.depth, frame.intrinsics, pose, pix, lo, hi)
        out.append(pts[valid].astype(np.float64))
    return np.concatenate(out) if out else np.zeros((0, 3))


@dataclass
class FloorsEvaluation:
    """How well a :class:`~topofield.floors.FloorLayout` matches a building."""

    floors: int
    """Storeys in the truth."""
    floors_found: int
    """Storeys found."""
    floors_matched: int
    """Storeys of the truth matched by a found one."""
    height_error: float
    """Largest |found - true| floor height over the matched storeys, metres (nan: none)."""
    points: int
    """Surface points judged (off the stairs)."""
    points_right: float
    """Share of them given their true storey."""
    points_right_per_floor: dict[int, float] = field(default_factory=dict)
    """The same per true storey."""
    stair_points: int = 0
    """Surface points on flights of stairs (left out)."""
    stairs: int = 0
    """Flights in the truth."""
    stairs_found: int = 0
    """Connectors found."""
    stairs_matched: int = 0
    """Flights of the truth a found connector matches."""

    @property
    def floors_recall(self) -> float:
        return self.floors_matched / self.floors if self.floors else 1.0

    @property
    def stairs_recall(self) -> float:
        return self.stairs_matched / self.stairs if self.stairs else 1.0

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["floors_recall"] = self.floors_recall
        out["stairs_recall"] = self.stairs_recall
        return out


def match_floors(
    layout: FloorLayout, truth: BuildingTruth, tolerance: float = 0.25
) -> dict[int, int]:
    """Found storey index -> true storey index, one to one, nearest floor heights first, each
    pair within ``tolerance`` metres."""
    pairs = sorted(
        (abs(f.floor_z - t.floor_z), f.index, t.index)
        for f in layout.floors
        for t in truth.floors
        if abs(f.floor_z - t.floor_z) <= tolerance
    )
    out: dict[int, int] = {}
    used: set[int] = set()
    for _, found, true in pairs:
        if found not in out and true not in used:
            out[found] = true
            used.add(true)
    return out


def _covers(found: Stairs, flight: StairsTruth) -> float:
    """Share of the flight's footprint the connector covers."""
    (fx0, fy0), (fx1, fy1) = found.xy_min, found.xy_max
    tx0, ty0, _ = flight.box_min
    tx1, ty1, _ = flight.box_max
    w = min(fx1, tx1) - max(fx0, tx0)
    h = min(fy1, ty1) - max(fy0, ty0)
    area = (tx1 - tx0) * (ty1 - ty0)
    return max(0.0, w) * max(0.0, h) / area if area > 0 else 0.0


def evaluate_floors(
    layout: FloorLayout,
    truth: BuildingTruth,
    surfaces: SurfaceSample | np.ndarray,
    tolerance: float = 0.25,
    true_points: np.ndarray | None = None,
) -> FloorsEvaluation:
    """Storeys, surface points' storeys and stairs of ``layout`` against ``truth``.

    Args:
        layout: what :func:`~topofield.floors.find_floors` found.
        truth: the building's ground truth (``floors.json``).
        surfaces: the surface points to judge, (N, 3) world metres (or a sample of them).
        tolerance: largest floor-height error of a matched storey, metres.
        true_points: the same points placed with the exact poses (a scan recorded with drift;
            :func:`surface_points` with ``poses``): their true storeys and the stairs come from
            these. Default: ``surfaces``.
    """
    pts = surfaces.points if isinstance(surfaces, SurfaceSample) else np.asarray(surfaces)
    exact = pts if true_points is None else np.asarray(true_points)
    if exact.shape != pts.shape:
        raise ValueError(f"true_points must pair with the points: {exact.shape} != {pts.shape}")
    match = match_floors(layout, truth, tolerance)
    errors = [abs(layout.floors[f].floor_z - truth.floors[t].floor_z) for f, t in match.items()]
    on_stairs = truth.on_stairs(exact) if len(pts) else np.zeros(0, dtype=bool)
    judged = pts[~on_stairs]
    true = truth.floor_of(exact[~on_stairs])
    lut = np.full(len(layout.floors), -1, dtype=np.int64)
    for f, t in match.items():
        lut[f] = t
    given = lut[layout.floor_of(judged)] if len(judged) else np.zeros(0, dtype=np.int64)
    right = given == true
    per_floor = {
        f.index: float(right[true == f.index].mean()) if (true == f.index).any() else float("nan")
        for f in truth.floors
    }
    inverse = {t: f for f, t in match.items()}
    matched = 0
    for flight in truth.stairs:
        lo, hi = (inverse.get(k) for k in flight.floors)
        if lo is None or hi is None:
            continue
        if any(set(s.floors) == {lo, hi} and _covers(s, flight) >= 0.5 for s in layout.stairs):
            matched += 1
    return FloorsEvaluation(
        floors=len(truth.floors),
        floors_found=len(layout.floors),
        floors_matched=len(match),
        height_error=float(max(errors)) if errors else float("nan"),
        points=len(judged),
        points_right=float(right.mean()) if len(right) else float("nan"),
        points_right_per_floor=per_floor,
        stair_points=int(on_stairs.sum()),
        stairs=len(truth.stairs),
        stairs_found=len(layout.stairs),
        stairs_matched=matched,
    )
