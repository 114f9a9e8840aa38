"""Region layouts: labelled 2D polygons in world (x, y) with an optional z range.

This is the only annotation Topo-Field needs (paper: "drawing lines from top-down view according
to walls"). ``region_of`` labels millions of points per second.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
from matplotlib.path import Path as MplPath

from topofield.errors import ScanFormatError
from topofield.scan._files import JsonFile

__all__ = ["HOME_ROOM_TYPES", "MIN_REGION_AREA", "Region", "RegionLayout", "polygon_problems"]

HOME_ROOM_TYPES: tuple[str, ...] = (
    "living room",
    "kitchen",
    "bedroom",
    "bathroom",
    "dining room",
    "office",
    "hallway",
    "laundry room",
)
"""The room types of a home that the project names regions with (the synthetic apartment draws
from them; the edge prior compares against them)."""

MIN_REGION_AREA = 1e-4
"""Smallest area of a region polygon that is not degenerate, square metres (1 cm x 1 cm)."""


def _orient(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Twice the signed area of the triangles (p, q, r), row-wise: > 0 counter-clockwise."""
    d = (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])
    return cast(np.ndarray, d)


def polygon_problems(polygon: np.ndarray, min_area: float = MIN_REGION_AREA) -> list[str]:
    """Why ``polygon`` is not a simple polygon (empty: it is one).

    Checks: (K >= 3, 2) finite vertices; no two consecutive vertices equal (the closing edge
    included); area >= ``min_area`` (square metres); no two edges that are not neighbours
    cross or touch (a vertex on another edge, collinear overlaps). Pairwise over the edges,
    vectorised: K = 1000 is about 0.5 M pairs.
    """
    poly = np.asarray(polygon, dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3:
        return [f"a polygon needs at least 3 (x, y) vertices, got shape {poly.shape}"]
    if not np.all(np.isfinite(poly)):
        return ["the polygon holds NaN or infinite coordinates"]
    k = len(poly)
    nxt = np.roll(poly, -1, axis=0)
    scale = max(float(np.ptp(poly, axis=0).max()), 1e-9)
    eps = 1e-12 * scale * scale  # orientation tolerance, m^2 (rounding of the products)
    out: list[str] = []
    same = np.flatnonzero(np.all(np.abs(nxt - poly) <= 1e-9 * scale, axis=1))
    if same.size:
        out.append(f"vertices {int(same[0])} and {int((same[0] + 1) % k)} coincide")
    if out:
        return out
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    degenerate = f"the polygon is degenerate (area {area:.3g} m^2 < {min_area:g})"
    if k == 3:
        return [degenerate] if area < min_area else []
    i, j = np.triu_indices(k, k=2)  # edges i (poly[i] -> poly[i+1]) and j, not neighbours
    keep = ~((i == 0) & (j == k - 1))
    i, j = i[keep], j[keep]
    p1, p2, q1, q2 = poly[i], nxt[i], poly[j], nxt[j]
    d1, d2 = _orient(q1, q2, p1), _orient(q1, q2, p2)
    d3, d4 = _orient(p1, p2, q1), _orient(p1, p2, q2)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0) & (np.abs(d1) > eps) & (np.abs(d2) > eps)
    proper &= (np.abs(d3) > eps) & (np.abs(d4) > eps)

    def on(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
        # c on the segment a-b: collinear (|d| <= eps) and inside its box
        lo, hi = np.minimum(a, b) - 1e-9 * scale, np.maximum(a, b) + 1e-9 * scale
        return cast(np.ndarray, (np.abs(d) <= eps) & np.all((c >= lo) & (c <= hi), axis=1))

    touch = on(q1, q2, p1, d1) | on(q1, q2, p2, d2) | on(p1, p2, q1, d3) | on(p1, p2, q2, d4)
    bad = np.flatnonzero(proper | touch)
    if bad.size:
        a, b = int(i[bad[0]]), int(j[bad[0]])
        out.append(
            f"the polygon intersects itself: edge {a}-{(a + 1) % k} meets edge {b}-{(b + 1) % k}"
        )
    if area < min_area:
        out.append(degenerate)
    return out


@dataclass(frozen=True)
class Region:
    """One labelled region: a simple polygon in world (x, y), metres."""

    id: int
    """Unique id within the layout (>= 0)."""
    label: str
    """Region class, e.g. ``"kitchen"``; several regions may share a label."""
    polygon: np.ndarray = field(compare=False)
    """(K, 2) float64 vertices in order (either winding), K >= 3."""
    z_min: float | None = None
    """Lower z bound (metres) or None for unbounded."""
    z_max: float | None = None
    """Upper z bound (metres) or None for unbounded."""
    name_method: str | None = None
    """How the label was decided when it was proposed (``clip``, ``objects``, ``none``, ...);
    None: drawn by hand. Written to ``regions.json`` only when set."""
    name_confidence: float | None = None
    """Confidence of a proposed label in [0, 1]; None: drawn by hand."""
    name: str | None = None
    """The room's own name ("Office 2.14"), where the layout gives one; None: the map names it
    from its label ("office 3" where several rooms share the label, see :meth:`RegionLayout.names`).
    Written to ``regions.json`` only when set."""

    def __post_init__(self) -> None:
        poly = np.asarray(self.polygon, dtype=np.float64)
        if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3:
            raise ValueError(
                f"region {self.id} ({self.label}): polygon must be (K>=3, 2), got {poly.shape}"
            )
        if not np.all(np.isfinite(poly)):
            raise ValueError(f"region {self.id} ({self.label}): polygon holds NaN/inf")
        if not self.label.strip():
            raise ValueError(f"region {self.id}: empty label")
        if self.name is not None and not self.name.strip():
            raise ValueError(f"region {self.id} ({self.label}): empty name")
        object.__setattr__(self, "polygon", poly)

    @property
    def area(self) -> float:
        """Polygon area in square metres (shoelace)."""
        x, y = self.polygon[:, 0], self.polygon[:, 1]
        return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min_xy, max_xy) of the polygon."""
        return self.polygon.min(axis=0), self.polygon.max(axis=0)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "id": self.id,
            "label": self.label,
            "polygon": self.polygon.tolist(),
            "z_min": self.z_min,
            "z_max": self.z_max,
        }
        if self.name_method is not None:
            out["name_method"] = self.name_method
        if self.name_confidence is not None:
            out["name_confidence"] = self.name_confidence
        if self.name is not None:
            out["name"] = self.name
        return out


class RegionLayout(JsonFile):
    """An ordered set of regions; the first region containing a point wins on overlaps."""

    missing_message = "region layout file not found"

    def __init__(self, regions: Iterable[Region], meta: dict[str, Any] | None = None) -> None:
        self.regions: list[Region] = list(regions)
        self.meta: dict[str, Any] = dict(meta or {})
        """Free-form notes written beside the regions (e.g. how a proposed layout was made)."""
        ids = [r.id for r in self.regions]
        if len(set(ids)) != len(ids):
            raise ValueError(f"region ids must be unique, got {ids}")
        if any(i < 0 for i in ids):
            raise ValueError("region ids must be >= 0 (-1 means outside every region)")
        self._paths = [MplPath(r.polygon) for r in self.regions]
        self._by_id = {r.id: r for r in self.regions}

    def __len__(self) -> int:
        return len(self.regions)

    def __iter__(self) -> Iterator[Region]:
        return iter(self.regions)

    def __getitem__(self, region_id: int) -> Region:
        return self._by_id[region_id]

    @property
    def ids(self) -> list[int]:
        return [r.id for r in self.regions]

    @property
    def labels(self) -> list[str]:
        """Distinct region labels in first-seen order (the region "vocabulary")."""
        return list(dict.fromkeys(r.label for r in self.regions))

    def names(self) -> dict[int, str]:
        """Region id -> the room's name: its own (:attr:`Region.name`) where it has one, else
        its label where no other room shares it, else the label numbered in layout order
        ("bedroom 1", "bedroom 2"). Names are unique: a clash gets " (id N)" appended."""
        count: dict[str, int] = {}
        for r in self.regions:
            count[r.label] = count.get(r.label, 0) + 1
        seen: dict[str, int] = {}
        out: dict[int, str] = {}
        for r in self.regions:
            if r.name is not None:
                name = r.name.strip()
            elif count[r.label] == 1:
                name = r.label
            else:
                seen[r.label] = seen.get(r.label, 0) + 1
                name = f"{r.label} {seen[r.label]}"
            out[r.id] = name
        taken: set[str] = set()
        for rid, name in out.items():
            if name.casefold() in taken:
                out[rid] = name = f"{name} (id {rid})"
            taken.add(name.casefold())
        return out

    def label_of_id(self, region_id: int) -> str | None:
        r = self._by_id.get(int(region_id))
        return r.label if r else None

    def region_of(self, points: np.ndarray) -> np.ndarray:
        """Region id of each point, -1 where no region contains it.

        Args:
            points: (N, 2) or (N, 3) world coordinates; z is checked against each region's
                z range when given.

        Returns:
            (N,) int64 region ids.
        """
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] not in (2, 3):
            raise ValueError(f"points must be (N, 2) or (N, 3), got {pts.shape}")
        out = np.full(len(pts), -1, dtype=np.int64)
        xy = pts[:, :2]
        for region, path in zip(self.regions, self._paths, strict=True):
            lo, hi = region.bounds
            todo = out == -1
            cand = todo & np.all(xy >= lo, axis=1) & np.all(xy <= hi, axis=1)
            if pts.shape[1] == 3:
                if region.z_min is not None:
                    cand &= pts[:, 2] >= region.z_min
                if region.z_max is not None:
                    cand &= pts[:, 2] <= region.z_max
            idx = np.flatnonzero(cand)
            if idx.size:
                inside = path.contains_points(xy[idx])
                out[idx[inside]] = region.id
        return out

    def label_index_of(self, points: np.ndarray) -> np.ndarray:
        """Index into :attr:`labels` of each point's region label, -1 outside."""
        ids = self.region_of(points)
        lut = {r.id: self.labels.index(r.label) for r in self.regions}
        out = np.full(len(ids), -1, dtype=np.int64)
        for rid, li in lut.items():
            out[ids == rid] = li
        return out

    def problems(self, min_area: float = MIN_REGION_AREA) -> list[str]:
        """What keeps this layout from being a set of simple, non-degenerate rooms (empty:
        none): each polygon's :func:`polygon_problems`, and z ranges with ``z_min >= z_max``.
        Overlapping rooms are allowed (the first one listed wins)."""
        out: list[str] = []
        for r in self.regions:
            where = f"region {r.id} ({r.label})"
            out += [f"{where}: {p}" for p in polygon_problems(r.polygon, min_area)]
            if r.z_min is not None and r.z_max is not None and r.z_min >= r.z_max:
                out.append(f"{where}: z_min {r.z_min} is not below z_max {r.z_max}")
        return out

    # --- io -----------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"regions": [r.to_dict() for r in self.regions]}
        if self.meta:
            out["meta"] = self.meta
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str | Path = "regions") -> RegionLayout:
        if not isinstance(data, dict) or not isinstance(data.get("regions"), list):
            raise ScanFormatError('expected {"regions": [...]}', where)
        regions = []
        for i, item in enumerate(data["regions"]):
            try:
                regions.append(
                    Region(
                        id=int(item["id"]),
                        label=str(item["label"]),
                        polygon=np.asarray(item["polygon"], dtype=np.float64),
                        z_min=None if item.get("z_min") is None else float(item["z_min"]),
                        z_max=None if item.get("z_max") is None else float(item["z_max"]),
                        name_method=(
                            None if item.get("name_method") is None else str(item["name_method"])
                        ),
                        name_confidence=(
                            None
                            if item.get("name_confidence") is None
                            else float(item["name_confidence"])
                        ),
                        name=None if item.get("name") is None else str(item["name"]),
                    )
                )
            except (KeyError, TypeError, ValueError) as exc:
                raise ScanFormatError(f"region #{i} is malformed: {exc}", where) from exc
        meta = data.get("meta")
        if meta is not None and not isinstance(meta, dict):
            raise ScanFormatError('"meta" must be an object', where)
        try:
            return cls(regions, meta)
        except ValueError as exc:
            raise ScanFormatError(str(exc), where) from exc

    @classmethod
    def from_boxes(cls, boxes: Sequence[tuple[str, float, float, float, float]]) -> RegionLayout:
        """Convenience: axis-aligned rectangles ``(label, x0, y0, x1, y1)``."""
        return cls(
            Region(i, lab, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64))
            for i, (lab, x0, y0, x1, y1) in enumerate(boxes)
        )
