"""Position -> region anywhere a robot can be, floor to ceiling, and "outside" as an answer
(issue 25).

The field is trained on surface points (paper: position attribute inference), so in the air of
a room it answers less well the farther a point is from any surface. A scene's region layout
(drawn, proposed from the depth or edited: the bundle's ``regions.json``) answers there
exactly: a point whose (x, y) lies inside a room's polygon, between the floor and the
ceiling, is in that room. :class:`RegionLocator` answers

- from the layout where a point lies inside a polygon (within the scene's height band);
- from the field where no layout holds it but a room is within :attr:`FreeSpaceConfig.reach`
  (a wall's surface drawn a few centimetres off; :attr:`~FreeSpaceConfig.proposed_reach` for
  proposed rooms, whose outlines cut corners) and everywhere in scenes without a layout;
- ``None`` with its reason elsewhere: below the floor, above the ceiling, in a wall (an
  occupied cell outside every room), beyond the scan (outside the scanned extent) or outside
  every room.

The layout is looked up in a raster of its polygons (:attr:`FreeSpaceConfig.cell`, 2 cm):
cells whose 8 neighbours all hold the same room answer by lookup, the cells along an edge by
the exact point-in-polygon test (:meth:`RegionLayout.region_of`, matplotlib), so the answer is
the polygon test's at any point. Confidence of a layout answer grows with the distance to the
room's edge, ``1 - 0.5 exp(-d / s)``: ``s`` is the layout's uncertainty (2 cm for drawn rooms,
6 cm for proposed ones); a field answer's is the field's probability.

A scene of several storeys (a :class:`~topofield.floors.FloorLayout` of more than one floor)
answers each point from its own storey: the storey whose height band holds it
(:meth:`FloorLayout.floor_of`), that storey's rooms (:func:`~topofield.floors.layout_of_floor`)
and its occupancy grid; every storey's locator answers in the scene's one label list.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from topofield.query.inference import check_points
from topofield.scan.occupancy import OCCUPIED, OccupancyGrid
from topofield.scan.regions import RegionLayout

if TYPE_CHECKING:
    from topofield.floors import FloorLayout
    from topofield.query.engine import SceneQuery

__all__ = [
    "BEYOND_SCAN",
    "SOURCE_FIELD",
    "SOURCE_LAYOUT",
    "SOURCE_NONE",
    "ABOVE_CEILING",
    "BELOW_FLOOR",
    "IN_WALL",
    "OUTSIDE_ROOMS",
    "FreeSpaceConfig",
    "RegionAnswer",
    "RegionLocator",
]

BELOW_FLOOR = "below the floor"
ABOVE_CEILING = "above the ceiling"
IN_WALL = "in a wall"
BEYOND_SCAN = "beyond the scan"
OUTSIDE_ROOMS = "outside every room"

SOURCE_NONE, SOURCE_LAYOUT, SOURCE_FIELD = 0, 1, 2
"""Where an answer came from (:attr:`RegionAnswer.source`)."""

_REASONS = (None, BELOW_FLOOR, ABOVE_CEILING, IN_WALL, BEYOND_SCAN, OUTSIDE_ROOMS)


@dataclass(frozen=True)
class FreeSpaceConfig:
    """How positions are answered."""

    cell: float = 0.02
    """Raster cell of the layout lookup, metres (cells along an edge take the exact test)."""
    max_cells: int = 16_000_000
    """Most raster cells; a larger layout gets coarser cells (the edges stay exact)."""
    below_floor: float = 0.2
    """How far below the floor a point is still in its room, metres (a base_link under the
    floor's surface, depth noise)."""
    above_ceiling: float = 0.2
    """How far above the ceiling (the top of the scene) a point is still in its room, metres."""
    min_room_height: float = 2.3
    """The ceiling is at least this far above the floor, metres, where no surface higher was
    scanned and the layout gives no ``z_max`` (a hand-held camera looking down sees no
    ceiling: its highest points are the walls' middles, 1.5 m)."""
    reach: float = 0.1
    """A point outside every drawn polygon but within this of one (metres) is answered by the
    field (the surface of a wall drawn a few centimetres off), not called outside."""
    proposed_reach: float = 0.35
    """The same for proposed rooms, whose outlines (traced on a 5 cm grid, simplified) cut
    corners a piece of furniture hid."""
    scan_margin: float = 0.25
    """How far beyond the scanned extent (the indexed points' box) the scene reaches, metres."""
    drawn_scale: float = 0.02
    """Uncertainty of a drawn room's edge, metres (confidence at distance d from the edge:
    ``1 - 0.5 exp(-d / scale)``)."""
    proposed_scale: float = 0.06
    """Uncertainty of a proposed room's edge, metres (rooms traced on a 5 cm structure grid)."""


@dataclass
class RegionAnswer:
    """Per point: the region label (or none) with its confidence and where it came from."""

    index: np.ndarray
    """(N,) int64 index into :attr:`labels`, -1 where the point is in no region."""
    labels: list[str]
    """The scene's region vocabulary, then layout labels it lacks (an edited layout's)."""
    confidence: np.ndarray
    """(N,) float32 probability of the label (0 where none)."""
    probabilities: np.ndarray
    """(N, R) float32 over :attr:`labels` (zeros where none)."""
    source: np.ndarray
    """(N,) int8: :data:`SOURCE_LAYOUT`, :data:`SOURCE_FIELD` or :data:`SOURCE_NONE`."""
    reason_code: np.ndarray = field(repr=False)
    """(N,) int8 index into the reasons (0: answered)."""
    region_id: np.ndarray | None = field(default=None, repr=False)
    """(N,) int64 id of the layout polygon holding the point (-1: none; answered from the
    field or outside), None without a layout."""

    @property
    def reason(self) -> list[str | None]:
        """Why a point has no region (None where it has one)."""
        return [_REASONS[c] for c in self.reason_code.tolist()]

    @property
    def label(self) -> list[str | None]:
        return [self.labels[i] if i >= 0 else None for i in self.index.tolist()]


class _Raster:
    """The layout's region id per cell, the edge cells, and distances (metres) to the nearest
    edge (inside) or room (outside)."""

    def __init__(self, layout: RegionLayout, cfg: FreeSpaceConfig) -> None:
        lo = np.min([r.polygon.min(axis=0) for r in layout.regions], axis=0)
        hi = np.max([r.polygon.max(axis=0) for r in layout.regions], axis=0)
        pad = max(cfg.reach, cfg.proposed_reach) + 4 * cfg.cell
        lo, hi = lo - pad, hi + pad
        cell = cfg.cell
        span = hi - lo
        if span[0] * span[1] / (cell * cell) > cfg.max_cells:
            cell = float(np.sqrt(span[0] * span[1] / cfg.max_cells))
        self.cell = cell
        self.origin = lo
        self.w, self.h = (int(np.ceil(s / cell)) for s in span)
        xs = lo[0] + (np.arange(self.w) + 0.5) * cell
        ys = lo[1] + (np.arange(self.h) + 0.5) * cell
        gx, gy = np.meshgrid(xs, ys)  # [iy, ix]
        ids = layout.region_of(np.stack([gx.ravel(), gy.ravel()], axis=1)).reshape(self.h, self.w)
        self.ids = ids.astype(np.int32)
        p = np.pad(self.ids, 1, mode="edge")
        edge = np.zeros(self.ids.shape, bool)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dx or dy:
                    edge |= p[1 + dy : 1 + dy + self.h, 1 + dx : 1 + dx + self.w] != self.ids
        self.edge = edge
        # distance from each cell centre to the nearest edge cell (inside: how deep in the room)
        self.depth = (ndimage.distance_transform_edt(~edge) * cell).astype(np.float32)
        # distance from each outside cell to the nearest inside cell
        self.gap = (ndimage.distance_transform_edt(self.ids < 0) * cell).astype(np.float32)

    def cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ix, iy, within the raster) of (N, 2) points."""
        c = np.floor((xy - self.origin) / self.cell).astype(np.int64)
        ok = (c[:, 0] >= 0) & (c[:, 0] < self.w) & (c[:, 1] >= 0) & (c[:, 1] < self.h)
        return np.where(ok, c[:, 0], 0), np.where(ok, c[:, 1], 0), ok


class RegionLocator:
    """Region of any position of a scene: the layout where it holds the point, the field near
    it or where there is no layout, none (with a reason) outside (module docstring).

    Thread-safe; the raster is built on first use (tens of milliseconds for an apartment).
    """

    def __init__(
        self,
        query: SceneQuery,
        layout: RegionLayout | None,
        occupancy: OccupancyGrid | None = None,
        bounds: tuple[np.ndarray, np.ndarray] | None = None,
        config: FreeSpaceConfig | None = None,
        floors: FloorLayout | None = None,
        occupancies: list[OccupancyGrid] | None = None,
    ) -> None:
        """Args:
        query: the scene's :class:`~topofield.query.engine.SceneQuery` (field answers).
        layout: the region layout the scene was built with (None: the field everywhere).
        occupancy: the scene's occupancy grid (for "in a wall"), or None.
        bounds: the scanned extent ``(lo (3,), hi (3,))``, metres; default: the indexed
            points' box.
        config: how positions are answered.
        floors: the scene's storeys; with more than one, each point is answered by its
            storey's rooms and grid (module docstring).
        occupancies: one occupancy grid per storey of ``floors`` (default: ``occupancy`` for
            the lowest, none above).
        """
        self.query = query
        self.config = config or FreeSpaceConfig()
        self.layout = layout if layout is not None and len(layout) else None
        self.occupancy = occupancy
        if bounds is None:
            pts = query.index.points
            bounds = (pts.min(axis=0), pts.max(axis=0))
        self.lo = np.asarray(bounds[0], dtype=np.float64)
        self.hi = np.asarray(bounds[1], dtype=np.float64)
        vocab = list(query.region_labels)
        extra = [] if self.layout is None else [x for x in self.layout.labels if x not in vocab]
        self.labels = vocab + extra
        self._field_columns = len(vocab)
        self._raster: _Raster | None = None
        self._reach = self.config.reach
        self._lock = threading.Lock()
        floor, ceiling = float(self.lo[2]), float(self.hi[2])
        if self.layout is not None:
            self._rid = np.array(self.layout.ids, dtype=np.int64)
            lut = np.full(int(self._rid.max()) + 1, -1, dtype=np.int64)
            scale = np.zeros(int(self._rid.max()) + 1, dtype=np.float64)
            proposed = bool(self.layout.meta.get("proposed"))
            if proposed or any(r.name_method is not None for r in self.layout.regions):
                self._reach = self.config.proposed_reach
            for r in self.layout.regions:
                lut[r.id] = self.labels.index(r.label)
                drawn = r.name_method is None and not proposed
                scale[r.id] = self.config.drawn_scale if drawn else self.config.proposed_scale
                if r.z_min is not None:
                    floor = min(floor, r.z_min)
                if r.z_max is not None:
                    ceiling = max(ceiling, r.z_max)
            self._label_of_id, self._scale_of_id = lut, scale
            zs = [(r.z_min, r.z_max) for r in self.layout.regions]
            # storeys: rooms whose z ranges do not all overlap are told apart by z (exact test)
            lows = [a for a, _ in zs if a is not None]
            highs = [b for _, b in zs if b is not None]
            self._storeys = bool(lows and highs and max(lows) >= min(highs))
        self.floor, self.ceiling = floor, max(ceiling, floor + self.config.min_room_height)
        self.floors = floors if floors is not None and len(floors.floors) > 1 else None
        self._per_floor: list[RegionLocator] = []
        if self.floors is not None:
            self._per_floor = self._storey_locators(self.floors, occupancies)

    def _storey_locators(
        self, floors: FloorLayout, occupancies: list[OccupancyGrid] | None
    ) -> list[RegionLocator]:
        """One locator per storey: its rooms, its grid, the scene's extent cut to its band."""
        from topofield.floors import layout_of_floor

        out = []
        n = len(floors.floors)
        for f in floors.floors:
            k = f.index
            lo, hi = self.lo.copy(), self.hi.copy()
            if k > 0:
                lo[2] = f.z_min
            if k < n - 1:
                hi[2] = f.z_max
            hi[2] = max(hi[2], lo[2])
            grid = (
                occupancies[k]
                if occupancies is not None and k < len(occupancies)
                else (self.occupancy if k == 0 else None)
            )
            sub = None if self.layout is None else layout_of_floor(self.layout, floors.floors, k)
            loc = RegionLocator(self.query, sub, grid, (lo, hi), self.config)
            if k > 0:  # the band's bottom is the slab's middle, not a floor to fall below
                loc.floor = min(loc.floor, f.z_min)
            out.append(loc)
        return out

    def raster(self) -> _Raster:
        """The layout's lookup raster (built once)."""
        assert self.layout is not None
        with self._lock:
            if self._raster is None:
                self._raster = _Raster(self.layout, self.config)
            return self._raster

    def _layout_ids(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(region id or -1, depth in the room (m), gap to the nearest room (m)) per point."""
        assert self.layout is not None
        if self._storeys:  # the exact test with z, per storey; distances from the raster
            ids = self.layout.region_of(pts)
        r = self.raster()
        ix, iy, ok = r.cells(pts[:, :2])
        depth = np.where(ok, r.depth[iy, ix], 0.0).astype(np.float64)
        gap = np.where(ok, r.gap[iy, ix], np.inf).astype(np.float64)
        if not self._storeys:
            ids = np.where(ok, r.ids[iy, ix], -1).astype(np.int64)
            exact = np.flatnonzero(ok & r.edge[iy, ix])
            if exact.size:  # along an edge: the polygon test itself
                ids[exact] = self.layout.region_of(pts[exact, :2])
        # within an edge cell, the distance to the edge is below a cell's diagonal
        depth = np.where(depth > 0, depth - 0.5 * r.cell, 0.0)
        gap = np.where(ids >= 0, 0.0, np.maximum(gap - 0.5 * r.cell, 0.0))
        return ids, depth, gap

    def locate(self, points: np.ndarray, max_points: int | None = None) -> RegionAnswer:
        """The region of each (N, 3) world point (module docstring)."""
        kw = {} if max_points is None else {"max_points": max_points}
        check_points(points, **kw)  # the field's checks and errors
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)  # the polygon test in float64
        if self.floors is not None:
            return self._locate_per_floor(pts)
        return self._locate(pts)

    def _locate_per_floor(self, pts: np.ndarray) -> RegionAnswer:
        """Each point answered by its storey's locator, in this locator's labels."""
        assert self.floors is not None
        n, r_labels = len(pts), len(self.labels)
        index = np.full(n, -1, dtype=np.int64)
        conf = np.zeros(n, dtype=np.float32)
        probs = np.zeros((n, r_labels), dtype=np.float32)
        source = np.zeros(n, dtype=np.int8)
        reason = np.zeros(n, dtype=np.int8)
        region_id = None if self.layout is None else np.full(n, -1, dtype=np.int64)
        storey = self.floors.floor_of(pts)
        for k, loc in enumerate(self._per_floor):
            sel = np.flatnonzero(storey == k)
            if not sel.size:
                continue
            a = loc._locate(pts[sel])
            col = np.array([self.labels.index(x) for x in a.labels], dtype=np.int64)
            index[sel] = np.where(a.index >= 0, col[np.maximum(a.index, 0)], -1)
            conf[sel] = a.confidence
            probs[np.ix_(sel, col)] = a.probabilities
            source[sel], reason[sel] = a.source, a.reason_code
            if region_id is not None and a.region_id is not None:
                region_id[sel] = a.region_id
        return RegionAnswer(index, self.labels, conf, probs, source, reason, region_id)

    def _locate(self, pts: np.ndarray) -> RegionAnswer:
        """:meth:`locate` of checked (N, 3) float64 points on one storey (or in a scene of
        one)."""
        cfg = self.config
        n = len(pts)
        r_labels = len(self.labels)
        index = np.full(n, -1, dtype=np.int64)
        conf = np.zeros(n, dtype=np.float32)
        probs = np.zeros((n, r_labels), dtype=np.float32)
        source = np.zeros(n, dtype=np.int8)
        reason = np.zeros(n, dtype=np.int8)
        z = pts[:, 2]
        reason[z < self.floor - cfg.below_floor] = 1
        reason[z > self.ceiling + cfg.above_ceiling] = 2
        band = reason == 0
        lo, hi = self.lo[:2] - cfg.scan_margin, self.hi[:2] + cfg.scan_margin
        beyond = np.any(pts[:, :2] < lo, axis=1) | np.any(pts[:, :2] > hi, axis=1)
        ask_field = np.zeros(n, dtype=bool)
        region_id = None
        if self.layout is None:
            reason[band & beyond] = 4
            ask_field = band & ~beyond
        else:
            ids, depth, gap = self._layout_ids(pts)
            inside = band & (ids >= 0)
            region_id = np.where(inside, ids, -1).astype(np.int64)
            sel = np.flatnonzero(inside)
            if sel.size:
                rid = ids[sel]
                index[sel] = self._label_of_id[rid]
                c = 1.0 - 0.5 * np.exp(-depth[sel] / self._scale_of_id[rid])
                conf[sel] = c
                if r_labels > 1:
                    probs[sel] = ((1.0 - c) / (r_labels - 1))[:, None]
                probs[sel, index[sel]] = c
                source[sel] = SOURCE_LAYOUT
            out = band & ~inside
            near = out & (gap <= self._reach)
            ask_field = near
            rest = out & ~near
            wall = rest & self._occupied(pts[:, :2])
            reason[wall] = 3
            reason[rest & ~wall & beyond] = 4
            reason[rest & ~wall & ~beyond] = 5
        sel = np.flatnonzero(ask_field)
        if sel.size:
            pred = self.query.regions(pts[sel])
            k = self._field_columns
            probs[sel, :k] = pred.probabilities
            index[sel] = pred.index
            conf[sel] = pred.probabilities[np.arange(sel.size), pred.index]
            source[sel] = SOURCE_FIELD
        return RegionAnswer(index, self.labels, conf, probs, source, reason, region_id)

    def _occupied(self, xy: np.ndarray) -> np.ndarray:
        occ = self.occupancy
        if occ is None:
            return np.zeros(len(xy), dtype=bool)
        c = occ.world_to_cell(xy)
        ok = occ.inside(c)
        out = np.zeros(len(xy), dtype=bool)
        out[ok] = occ.cells[c[ok, 1], c[ok, 0]] == OCCUPIED
        return out
