"""Planning on the topometric map (paper: "Topometric search for planning", supplement A.5).

1. Resolve the start (a position, a vertex id or a text) and the goal (a vertex id or a text).
   A text is matched to region vertices first (the supplement: "if the region of destination
   object is declared, the search ... directly search among region nodes"), then to object
   vertices by the similarity of its sentence embedding to "<class> in the <region>"; a text
   that names only a region means that region.
2. A* (the supplement's pseudocode, :func:`astar`) over the region and entrance vertices ->
   the vertex route. ``PlannerConfig.route_cost="centers"`` is the supplement's cost (the
   distance between box centres); the default ``"doors"`` runs the same A* from the start
   position through entrance centres to the goal (straight-line costs and heuristic), which
   does not make a route through a large room pay for a detour to its centre.
3. Metric waypoints: 8-connected A* (:func:`grid_astar`, octile heuristic, no corner
   cutting) on the occupancy grid inflated by the robot radius, inside the corridor of the
   route's region and entrance boxes, to the goal (for an object: the first free cell beside it
   along the way); unobserved cells inside a region vertex's box may be crossed at
   ``PlannerConfig.unknown_cost`` times the cost of free ones (never occupied cells);
   line-of-sight shortcutting; densified to ``waypoint_spacing``; every waypoint carries the
   region the field predicts there.

Buildings (a :class:`~topofield.floors.FloorLayout` of several storeys and a grid per storey):
one planner per storey (its grid, its rooms and entrances, its floor height); a position's
storey is the one its z lies in, a vertex's its ``floor``. On one storey the plan is that
storey's (never the stairs); between storeys the cheapest chain of flights (Dijkstra over the
start, the goal and both ends of every stairs vertex) is walked: a grid path on each storey to
the flight's foot (or head), waypoints up (or down) the flight with z following the steps, a
grid path on the next storey from its other end. Each flight's ends come from the floor layout's
``Stairs.foot`` / ``head`` (else from the box and the storeys' grids) and are left beyond its
box, where the storey's grid is free. Every waypoint carries its ``floor`` (and ``stairs`` on a
flight). Text goals may name a storey (:mod:`topofield.topomap.storeys`).

World frame: metres, x = east, y = north, z up. Failures raise
:class:`~topofield.errors.PlanningError` with ``reason`` one of ``unknown_start``,
``unknown_target``, ``start_not_free``, ``goal_not_free``, ``unreachable``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import networkx as nx
import numpy as np
from scipy import ndimage

from topofield.errors import InputError, PlanningError
from topofield.floors import FloorLayout
from topofield.perception.cache import CachedEncoderMixin
from topofield.perception.protocols import TextEncoder
from topofield.scan.occupancy import UNKNOWN, OccupancyGrid
from topofield.scan.regions import RegionLayout
from topofield.topomap.config import RegionOracle, oracle_labels
from topofield.topomap.edges import region_for_point
from topofield.topomap.pathfinding import (
    SQRT2,
    astar,
    coarsen,
    densify,
    grid_astar,
    path_length,
    shortcut,
)
from topofield.topomap.plan import Goal, PlanResult, RouteStep, Start, TextMatch, Waypoint
from topofield.topomap.retrieval import object_text, resolve_text
from topofield.topomap.schema import TopoMap, Vertex
from topofield.topomap.storeys import floor_name

__all__ = ["Planner", "PlannerConfig"]


@dataclass
class PlannerConfig:
    """Parameters of :class:`Planner`. Lengths in metres."""

    robot_radius: float = 0.2
    """Obstacles grow by this radius before metric planning (robot footprint)."""
    resolution: float | None = 0.1
    """Cell size of the planning grid (the occupancy grid is coarsened conservatively: a cell
    is free only when all its fine cells are); None = the occupancy grid's own. Where the
    coarse grid finds no path into the goal (a passage barely wider than the robot that the
    coarsening closes), the plan is searched again on the occupancy grid's own cells."""
    corridor_pad: float = 0.5
    """Route entrance boxes grow by this much to form, with the route's region boxes, the
    corridor the metric path stays in (free space connected to the start when the corridor
    does not connect)."""
    region_pad: float = 0.1
    """Route region boxes grow by this much in the corridor (beyond the wall face, not into
    the next room)."""
    approach: float = 0.3
    """A path to an object ends at the first free cell within ``robot_radius + approach`` of
    its box (the nearest one along the way)."""
    waypoint_spacing: float = 0.25
    """Longest distance between consecutive waypoints (the path is densified to it)."""
    snap_distance: float = 0.6
    """A start (or goal) in an obstacle moves to the nearest free cell within this distance."""
    unknown_cost: float = 3.0
    """Cost per metre, relative to free space, of crossing unobserved cells that lie inside a
    region vertex's box (floor the camera never saw behind furniture, a pocket the scan did not
    join to the rest); 0 = never cross them. Occupied cells (walls, furniture) grown by the
    robot radius are never crossed, and routes start and end on observed free cells."""
    unknown_start: float = 1.5
    """A start position with no free cell within ``snap_distance`` (a robot standing on floor
    the scan never saw: it is free, the robot is on it) joins the observed free space through
    unobserved cells (none within ``robot_radius`` of an occupied cell) within this distance,
    as Nav2's planners plan through unknown space (NavFn ``allow_unknown``, default true);
    0 = off (such a start fails with ``start_not_free``)."""
    min_text_similarity: float = 0.3
    """A text must reach this cosine similarity with a vertex text to name it."""
    waypoint_height: float = 1.0
    """Height of waypoints above the floor (``meta.floor_z`` of the map, else 0), metres."""
    query_height: float = 0.05
    """Height above the floor at which the field is asked for a waypoint's region (the
    observed floor; see :attr:`MapConfig.sample_height`), metres."""
    smooth: bool = True
    """Shortcut the grid path where the straight line stays free."""
    route_cost: str = "doors"
    """How the vertex route is searched. ``"centers"``: the supplement's A* over region and
    entrance vertices with the distance between box centres as cost; ``"doors"`` (default):
    A* from the start position through entrance centres to the goal, with straight-line costs
    (a route through a big room no longer pays for a detour to its centre, so the route is
    also the short one on the floor)."""


@dataclass
class _PlanStart:
    """Where a plan starts on the planning grid."""

    vertex: Vertex | None
    """The start vertex, when the start named one."""
    region: int
    """The region vertex the route starts in."""
    cell: tuple[int, int]
    """(iy, ix) planning cell the grid path starts at."""
    xy: np.ndarray
    """(2,) world x-y of that cell, metres."""
    escape: list[tuple[int, int]]
    """Cells from the start position through unobserved cells to ``cell`` (empty: none)."""


class Planner(CachedEncoderMixin):
    """Routes on a :class:`TopoMap` with metric waypoints on an occupancy grid."""

    def __init__(
        self,
        topomap: TopoMap,
        occupancy: OccupancyGrid,
        oracle: RegionOracle,
        text_encoder: TextEncoder | None = None,
        config: PlannerConfig | None = None,
        layout: RegionLayout | None = None,
        *,
        occupancies: Sequence[OccupancyGrid] | None = None,
        floors: FloorLayout | None = None,
        storey: int | None = None,
    ) -> None:
        """Args:
        topomap: the map (region, entrance and object vertices; region-entrance edges; in a
            building also floor and stairs vertices, stairs-region edges).
        occupancy: free space at robot height (of the lowest storey in a building).
        oracle: region inference for the waypoints' regions (the field).
        text_encoder: for text starts / goals; None loads the default sentence encoder when a
            text first needs it.
        config: planning parameters.
        layout: the region layout the map's rooms came from (region vertices with a
            ``layout_id``): a position inside a room's polygon is in that room's vertex.
        occupancies: a building's grids, one per storey (``floors.floors`` order); None: one
            storey, ``occupancy``.
        floors: a building's storeys and stairs (:class:`~topofield.floors.FloorLayout`);
            with more than one storey, plans between storeys go up or down the map's stairs.
        storey: plan on this storey of the building only (its grid, its rooms); None: the
            whole building.
        """
        n_floors = len(floors.floors) if floors is not None else 1
        multi = n_floors > 1
        self._building = multi and storey is None
        if self._building and (occupancies is None or len(occupancies) != n_floors):
            raise InputError(
                f"a building of {n_floors} floors needs one occupancy grid per floor, got "
                f"{0 if occupancies is None else len(occupancies)}"
            )
        if storey is not None and not 0 <= storey < n_floors:
            raise InputError(f"storey {storey}: the scene has {n_floors} floors")
        if self._building:
            storey = 0  # this planner is the lowest storey's, and the building's
        self.floors = floors if multi else None
        self.storey = storey if multi else None
        if self.storey is not None and occupancies is not None:
            occupancy = occupancies[self.storey]
        self._occupancies = list(occupancies) if occupancies is not None else None
        self.topomap = topomap
        self.oracle = oracle
        self.layout = layout
        self._regions = [r for r in topomap.regions() if self._on_storey(r)]
        self._rooms = {
            r.layout_id: r.id
            for r in self._regions
            if r.layout_id is not None and layout is not None and r.layout_id in layout.ids
        }
        self.config = config or PlannerConfig()
        self._encoder = text_encoder
        cfg = self.config
        inflated = occupancy.inflated(cfg.robot_radius)
        factor = 1
        if cfg.resolution is not None and cfg.resolution > occupancy.resolution:
            factor = max(1, round(cfg.resolution / occupancy.resolution))
        self.resolution = occupancy.resolution * factor
        self._occupancy = occupancy
        self._fine: Planner | None = None
        self.origin = np.asarray(occupancy.origin, dtype=np.float64)
        self.free = coarsen(inflated.free, factor)
        # unobserved cells (no occupied cell within the robot radius) inside region boxes: the
        # planner may cross them at a higher cost; routes start and end on free cells
        self.unknown = np.zeros_like(self.free)
        # free or unobserved cells, none within the robot radius of an occupied one
        self._open = coarsen(inflated.free | (inflated.cells == UNKNOWN), factor)
        if self.storey is not None:
            # the hole a flight comes up through is no floor of the upper storey (its top treads
            # may look like floor): legs never cross it, the climb walks the flight
            for st in topomap.stairs():
                if st.floors and max(st.floors) == self.storey:
                    hole = self._box_mask(st.bbox_min, st.bbox_max, 0.0)
                    self.free &= ~hole
                    self._open &= ~hole
        if cfg.unknown_cost > 0:
            passable = self._open
            inside = np.zeros_like(self.free)
            for v in self._regions:
                inside |= self._box_mask(v.bbox_min, v.bbox_max, 0.0)
            self.unknown = passable & inside & ~self.free
        self.passable = self.free | self.unknown
        self._cost = np.where(self.unknown, max(1.0, float(cfg.unknown_cost)), 1.0)
        # 4-connected pieces of passable space: what the 8-connected, corner-respecting A* can
        # reach
        self._pieces, n = ndimage.label(self.passable)
        sizes = np.bincount(self._pieces.ravel(), minlength=n + 1)
        sizes[0] = 0
        self._main = (self._pieces == int(np.argmax(sizes))) & self.free if n else self.free.copy()
        floor = getattr(topomap.meta, "floor_z", None)
        floor_z = float(floor if isinstance(floor, int | float) else 0.0)
        if self.floors is not None and self.storey is not None:
            floor_z = self.floors.floors[self.storey].floor_z
        self.z = floor_z + cfg.waypoint_height
        self.query_z = floor_z + cfg.query_height
        # topological layer: regions and entrances joined by region-entrance edges
        self.positions: dict[int, np.ndarray] = {}
        self.neighbors: dict[int, list[int]] = {}
        for v in topomap.iter_vertices():
            if v.node_type in ("region", "entrance") and self._on_storey(v):
                self.positions[v.id] = np.asarray(v.bbox_center[:2], dtype=np.float64)
                self.neighbors.setdefault(v.id, [])
        for e in topomap.edges_of_type("region_entrance"):
            if e.start_node in self.neighbors and e.end_node in self.neighbors:
                self.neighbors[e.start_node].append(e.end_node)
                self.neighbors[e.end_node].append(e.start_node)
        # a building: one planner per storey (this one the lowest's), the flights between them
        self._storeys: list[Planner] = [self]
        self._flights: dict[int, _Flight | None] = {}
        if self._building:
            assert self.floors is not None
            for k in range(1, len(self.floors.floors)):
                self._storeys.append(
                    Planner(
                        topomap,
                        occupancy,
                        oracle,
                        text_encoder,
                        self.config,
                        layout,
                        occupancies=self._occupancies,
                        floors=floors,
                        storey=k,
                    )
                )

    def _on_storey(self, v: Vertex) -> bool:
        """Whether a vertex stands on this planner's storey (every vertex without storeys)."""
        return self.storey is None or (v.floor or 0) == self.storey

    # --- geometry helpers --------------------------------------------------------------------
    def _cell(self, xy: np.ndarray) -> tuple[int, int]:
        c = np.floor((np.asarray(xy[:2], dtype=np.float64) - self.origin) / self.resolution).astype(
            int
        )
        return int(c[1]), int(c[0])

    def _world(self, cells: np.ndarray | Sequence[tuple[int, int]]) -> np.ndarray:
        iyx = np.asarray(cells, dtype=np.float64).reshape(-1, 2)  # (iy, ix)
        return self.origin + (iyx[:, ::-1] + 0.5) * self.resolution

    def _box_mask(self, lo: np.ndarray, hi: np.ndarray, pad: float) -> np.ndarray:
        h, w = self.free.shape
        mask = np.zeros((h, w), dtype=bool)
        c0 = np.floor((np.asarray(lo[:2]) - pad - self.origin) / self.resolution).astype(int)
        c1 = np.ceil((np.asarray(hi[:2]) + pad - self.origin) / self.resolution).astype(int)
        x0, y0 = max(0, c0[0]), max(0, c0[1])
        x1, y1 = min(w, c1[0]), min(h, c1[1])
        if x0 < x1 and y0 < y1:
            mask[y0:y1, x0:x1] = True
        return mask

    def _nearest_free(
        self, xy: np.ndarray, allowed: np.ndarray, max_distance: float
    ) -> tuple[int, int] | None:
        """Free cell of ``allowed`` nearest to ``xy`` within ``max_distance``."""
        cy, cx = self._cell(xy)
        h, w = allowed.shape
        if 0 <= cy < h and 0 <= cx < w and allowed[cy, cx]:
            return cy, cx
        r = math.ceil(max_distance / self.resolution)
        y0, y1, x0, x1 = max(0, cy - r), min(h, cy + r + 1), max(0, cx - r), min(w, cx + r + 1)
        if y0 >= y1 or x0 >= x1:
            return None
        ys, xs = np.nonzero(allowed[y0:y1, x0:x1])
        if len(ys) == 0:
            return None
        d = (ys + y0 - cy) ** 2 + (xs + x0 - cx) ** 2
        k = int(np.argmin(d))
        if d[k] > r * r:
            return None
        return int(ys[k] + y0), int(xs[k] + x0)

    def _escape_unknown(self, xy: np.ndarray) -> list[tuple[int, int]]:
        """Cells from ``xy`` through unobserved (or free) cells, within
        ``config.unknown_start`` of it, to the nearest free cell of the largest connected piece
        of free space; empty when there is none."""
        cfg = self.config
        start = self._nearest_free(xy, self._open, cfg.snap_distance)
        if start is None:
            return []
        h, w = self.free.shape
        r = math.ceil(cfg.unknown_start / self.resolution)
        yy, xx = np.ogrid[0:h, 0:w]
        disk = (yy - start[0]) ** 2 + (xx - start[1]) ** 2 <= r * r
        path = grid_astar(self._open & disk, start, start, goal_mask=self._main & disk, slack=r)
        return path or []

    def _nearest_free_to_box(
        self, lo: np.ndarray, hi: np.ndarray, allowed: np.ndarray, max_distance: float
    ) -> tuple[int, int] | None:
        """Free cell of ``allowed`` nearest to the x-y box ``lo``-``hi`` (within ``max_distance``
        of the box)."""
        mask = self._box_mask(lo, hi, max_distance) & allowed
        ys, xs = np.nonzero(mask)
        if len(ys) == 0:
            return None
        p = self._world(np.stack([ys, xs], axis=1))
        gap = np.maximum(0.0, np.maximum(lo[:2] - p, p - hi[:2]))
        d = np.linalg.norm(gap, axis=1)
        centre = (np.asarray(lo[:2]) + np.asarray(hi[:2])) / 2
        k = int(np.lexsort((np.linalg.norm(p - centre, axis=1), d))[0])
        return int(ys[k]), int(xs[k])

    # --- text (``encoder`` and ``_embed`` come from CachedEncoderMixin) ------------------------
    def match_text(
        self, text: str, near: np.ndarray | None = None, floor: int | None = None
    ) -> TextMatch:
        """The vertex a text names (:func:`~topofield.topomap.retrieval.resolve_text`, the one
        implementation the map's text search shares, with the field's text localization when
        the oracle has one); ``near`` (x, y) breaks ties by distance, after ``floor`` (the
        storey a plan starts on: candidates on it first; "upstairs" is relative to it). A text
        may name a storey ("kitchen on the first floor": storeys counted from the bottom,
        :mod:`topofield.topomap.storeys`). Raises ``PlanningError(reason="unknown_target")``,
        and :class:`InputError` for a storey the scene does not have."""
        localize = getattr(self.oracle, "localize_text", None)
        locate = (lambda t: localize(t).clusters) if callable(localize) else None
        res = resolve_text(
            self.topomap, text, self._embed, self.config.min_text_similarity, locate, floor
        )
        if res.kind == "region":
            v = self._closest(res.candidates, near, floor)
            return TextMatch(text, v.id, "region", 1.0, res.region_named, res.floor)
        best = max(res.scores)
        top = [o for o, s in zip(res.candidates, res.scores, strict=True) if s >= best - 1e-4]
        v = self._closest(top, near, floor)
        return TextMatch(text, v.id, "object", best, res.region_named, res.floor)

    def warm_texts(self) -> int:
        """Embed now what matching a text goal against this map embeds (its region names,
        every object's "<class> in the <region>"): the encoder's cache keeps them, and the
        first text goal on this map embeds only its own text. A live scene's new snapshot
        holds new objects: measured in the service (``benchmarks live``, hard 7713), its first
        plans spent 55-75 ms of their 66-89 ms encoding them. Returns how many texts."""
        texts = sorted(
            {r.class_name.lower() for r in self.topomap.regions()}
            | {object_text(self.topomap, o) for o in self.topomap.objects()}
        )
        if texts:
            self._embed(texts)
        return len(texts)

    def _object_text(self, o: Vertex) -> str:
        return object_text(self.topomap, o)

    def _closest(
        self, cands: Sequence[Vertex], near: np.ndarray | None, floor: int | None = None
    ) -> Vertex:
        if floor is not None and self.floors is not None:  # the start's storey first
            here = [c for c in cands if (c.floor or 0) == floor]
            cands = here or cands
        if near is None or len(cands) == 1:
            return cands[0]
        d = [float(np.linalg.norm(np.asarray(c.bbox_center[:2]) - near[:2])) for c in cands]
        return cands[int(np.argmin(d))]

    # --- regions ---------------------------------------------------------------------------
    def region_at(self, xy: np.ndarray) -> tuple[str | None, int | None]:
        """(label the field predicts, region vertex) at a position."""
        pts = np.array([[xy[0], xy[1], self.query_z]])
        li = int(oracle_labels(self.oracle, pts)[0])
        label = self.oracle.region_labels[li] if li >= 0 else None
        return label, self._region_vertex(np.asarray(xy[:2]), label)

    def _region_vertex(self, xy: np.ndarray, label: str | None) -> int | None:
        return self._region_vertices(np.asarray(xy, dtype=np.float64)[None, :2], [label])[0]

    def _region_vertices(self, xy: np.ndarray, labels: Sequence[str | None]) -> list[int | None]:
        """The region vertex holding each of the (N, 2) positions (the layout's room there,
        else the box of a region of the field's ``labels``, else any region's box)."""
        out: list[int | None] = [None] * len(xy)
        if self.layout is not None and self._rooms and len(xy):
            p = np.asarray(xy[:, :2], dtype=np.float64)
            if self.storey is not None:  # the rooms of this storey (a layout's z ranges)
                p = np.column_stack([p, np.full(len(p), self.z)])
            for i, room in enumerate(self.layout.region_of(p).tolist()):
                out[i] = self._rooms.get(int(room))
        for i, (q, label) in enumerate(zip(xy, labels, strict=True)):
            if out[i] is None:
                out[i] = self._region_by_box(q, label)
        return out

    def _region_by_box(self, xy: np.ndarray, label: str | None) -> int | None:
        regions = self._regions
        same = [r for r in regions if r.class_name == label] if label else []
        rid = region_for_point(xy, same) if same else None
        if rid is None:
            rid = region_for_point(xy, regions, pad=0.0)
        return rid

    def _vertex_region(self, v: Vertex) -> int:
        """The region vertex a vertex lies in (itself for a region)."""
        if v.node_type == "region":
            return v.id
        if v.node_type == "object" and v.regions:
            return v.regions[0]
        if v.node_type == "entrance" and v.regions:
            return v.regions[0]
        _, rid = self.region_at(np.asarray(v.bbox_center))
        if rid is None:
            raise PlanningError(
                f"vertex {v.id} ({v.class_name}) lies in no region of the map", "unreachable"
            )
        return rid

    # --- planning --------------------------------------------------------------------------
    def _resolve_start(self, start: Start) -> tuple[np.ndarray | None, Vertex | None]:
        if isinstance(start, str):
            m = self.match_text(start)
            return None, self.topomap.vertex(m.vertex)
        if isinstance(start, int | np.integer) and not isinstance(start, bool):
            if int(start) not in self.topomap:
                raise PlanningError(f"start vertex {int(start)} is not in the map", "unknown_start")
            return None, self.topomap.vertex(int(start))
        try:
            p = np.asarray(start, dtype=np.float64).ravel()
        except (TypeError, ValueError) as exc:
            raise InputError(
                f"start must be a position (x, y, z), a vertex id or a text, got {start!r}"
            ) from exc
        if p.shape not in ((2,), (3,)) or not np.all(np.isfinite(p)):
            raise InputError(f"start position must be 2 or 3 finite numbers, got {start!r}")
        return p, None

    def _resolve_goal(
        self, goal: Goal, near: np.ndarray | None, floor: int | None = None
    ) -> tuple[Vertex, TextMatch | None]:
        if isinstance(goal, str):
            m = self.match_text(goal, near, floor)
            return self.topomap.vertex(m.vertex), m
        if isinstance(goal, int | np.integer) and not isinstance(goal, bool):
            if int(goal) not in self.topomap:
                raise PlanningError(f"goal vertex {int(goal)} is not in the map", "unknown_target")
            return self.topomap.vertex(int(goal)), None
        raise InputError(f"goal must be a vertex id or a text, got {goal!r}")

    def plan(self, start: Start, goal: Goal) -> PlanResult:
        """Plan from ``start`` (position (x, y[, z]) in metres, vertex id, or text) to ``goal``
        (vertex id or text). In a building a position's storey is the one its z lies in (the
        lowest without z), a vertex's its ``floor``; between storeys the route goes up or down
        the map's stairs (:meth:`_plan_building`)."""
        if self._building:
            return self._plan_building(start, goal)
        return self._plan_storey(start, goal)

    def _plan_storey(self, start: Start, goal: Goal) -> PlanResult:
        """:meth:`plan` on this planner's storey (or on a map without storeys)."""
        if self.resolution > self._occupancy.resolution + 1e-9:
            try:
                return self._plan(start, goal, strict=True)
            except PlanningError as exc:
                if exc.reason in ("unknown_start", "unknown_target"):
                    raise
            try:  # the occupancy grid's own cells: passages the coarse grid closes
                return self._fine_planner().plan(start, goal)
            except PlanningError:
                pass
        return self._plan(start, goal, strict=False)

    def _fine_planner(self) -> Planner:
        if self._fine is None:
            self._fine = Planner(
                self.topomap,
                self._occupancy,
                self.oracle,
                self._encoder,
                replace(self.config, resolution=None),
                self.layout,
                floors=self.floors,
                storey=self.storey,
            )
        return self._fine

    def _plan(self, start: Start, goal: Goal, strict: bool) -> PlanResult:
        """:meth:`plan` on this planner's grid; ``strict``: fail (``unreachable``) instead of
        ending the path outside the goal's box when the corridor cannot reach into it.

        Steps: the start cell (:meth:`_start_of`), the goal vertex, the vertex route
        (:meth:`_vertex_route`), the grid path in the route's corridor (:meth:`_grid_path`),
        the waypoints (:meth:`_waypoints`)."""
        s = self._start_of(start)
        goal_v, match = self._resolve_goal(goal, s.xy)
        goal_region = self._vertex_region(goal_v)
        topo = self._vertex_route(s, goal_v, goal_region)
        grid_path, within = self._grid_path(s, goal_v, topo, strict)
        xy, waypoints = self._waypoints(np.array(s.escape[:-1] + list(grid_path)), within)
        end = xy[-1]
        first = self._world([s.escape[0]])[0] if s.escape else s.xy
        return PlanResult(
            start=(float(first[0]), float(first[1]), self.z),
            start_vertex=s.region,
            goal_vertex=goal_v.id,
            goal_position=(float(end[0]), float(end[1]), self.z),
            route=self._route_steps(topo, s.vertex, goal_v),
            waypoints=waypoints,
            length=path_length(xy),
            goal_match=match,
        )

    def _start_of(self, start: Start) -> _PlanStart:
        """Where a plan starts on the grid: a position snaps to the nearest free cell (else a
        passable one, else one reached through unobserved cells, :meth:`_escape_unknown`); a
        vertex starts at its anchor cell (:meth:`_anchor_cell`)."""
        cfg = self.config
        start_pos, start_v = self._resolve_start(start)
        escape: list[tuple[int, int]] = []
        if start_pos is not None:
            cell = self._nearest_free(start_pos, self.free, cfg.snap_distance)
            if cell is None and self.unknown.any():
                # unobserved floor inside a room (the robot stands there): start from it
                cell = self._nearest_free(start_pos, self.passable, cfg.snap_distance)
            if cell is None and cfg.unknown_start > 0:
                escape = self._escape_unknown(start_pos)
                if escape:
                    cell = escape[-1]
            if cell is None:
                raise PlanningError(
                    f"start ({start_pos[0]:.2f}, {start_pos[1]:.2f}) is not in free space (no free cell "
                    f"within {cfg.snap_distance:g} m for a robot of radius {cfg.robot_radius:g} m)",
                    "start_not_free",
                )
            start_xy = self._world([cell])[0]
            _, start_region = self.region_at(start_xy)
            if start_region is None:
                raise PlanningError(
                    f"start ({start_xy[0]:.2f}, {start_xy[1]:.2f}) lies in no region of the map",
                    "start_not_free",
                )
        else:
            assert start_v is not None
            start_region = self._vertex_region(start_v)
            cell = self._anchor_cell(start_v, self._main) or self._anchor_cell(start_v, self.free)
            if cell is None:
                raise PlanningError(
                    f"no free space near start vertex {start_v.id} ({start_v.class_name})",
                    "start_not_free",
                )
            start_xy = self._world([cell])[0]
        return _PlanStart(start_v, start_region, cell, start_xy, escape)

    def _vertex_route(self, s: _PlanStart, goal_v: Vertex, goal_region: int) -> list[int]:
        """The vertex route (regions and entrances) from the start's region to the goal's
        (``config.route_cost``)."""
        goal_xy = np.asarray(goal_v.bbox_center[:2], dtype=np.float64)
        return self._route_to(s, goal_region, goal_xy)

    def _route_to(self, s: _PlanStart, goal_region: int, goal_xy: np.ndarray) -> list[int]:
        """The vertex route from the start's region to ``goal_region`` (towards ``goal_xy``)."""
        if self.config.route_cost == "centers":
            topo = astar(self.neighbors, self.positions, s.region, goal_region)
        else:
            topo = self._door_route(s.region, s.xy, goal_region, goal_xy)
        if topo is None:
            a, b = self.topomap.vertex(s.region), self.topomap.vertex(goal_region)
            raise PlanningError(
                f"no route through the map's entrances from the {a.class_name} (vertex {a.id}) to the "
                f"{b.class_name} (vertex {b.id})",
                "unreachable",
            )
        return topo

    def _grid_path(
        self, s: _PlanStart, goal_v: Vertex, topo: list[int], strict: bool
    ) -> tuple[list[tuple[int, int]], np.ndarray]:
        """(grid cells from the start cell to the goal, the cells the path may use): inside
        the corridor of the route's boxes when that reaches into the goal's box, else
        (unless ``strict``) anywhere connected to the start."""
        cfg = self.config
        cell = s.cell
        allowed, reach = self._corridor(cell, topo)
        grid_path, within = None, allowed
        if allowed[cell]:
            # within the route's corridor only when it reaches into the goal's own box: a route
            # through a wrong entrance must not end the plan outside the room
            grid_path = self._path_to(goal_v, cell, allowed, within_box=True)
        if grid_path is None and strict:
            raise PlanningError(
                f"no path into the {goal_v.class_name} (vertex {goal_v.id}) on a "
                f"{self.resolution:g} m grid",
                "unreachable",
            )
        if grid_path is None:
            within = reach
            grid_path = self._path_to(goal_v, cell, reach)
        if grid_path is None and self._anchor_cell(goal_v, self.free) is None:
            raise PlanningError(
                f"no free space near the {goal_v.class_name} (vertex {goal_v.id}) for a robot of "
                f"radius {cfg.robot_radius:g} m",
                "goal_not_free",
            )
        if grid_path is None:
            raise PlanningError(
                f"no free space near the {goal_v.class_name} (vertex {goal_v.id}) is connected "
                f"to the start ({s.xy[0]:.2f}, {s.xy[1]:.2f}) for a robot of radius "
                f"{cfg.robot_radius:g} m (route: {[self.topomap.vertex(v).class_name for v in topo]})",
                "unreachable",
            )
        return grid_path, within

    def _corridor(self, cell: tuple[int, int], topo: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """(cells of the route's corridor connected to ``cell``, passable cells connected to
        ``cell``)."""
        cfg = self.config
        corridor = np.zeros_like(self.free)
        for vid in topo:
            v = self.topomap.vertex(vid)
            pad = cfg.corridor_pad if v.node_type == "entrance" else cfg.region_pad
            corridor |= self._box_mask(v.bbox_min, v.bbox_max, pad)
        # free (and crossable unobserved) space connected to the start
        reach = self._pieces == self._pieces[cell]
        allowed = reach & corridor
        if allowed[cell]:
            pieces, _ = ndimage.label(allowed)
            allowed = pieces == pieces[cell]
        return allowed, reach

    def _waypoints(
        self, cells: np.ndarray, within: np.ndarray
    ) -> tuple[np.ndarray, list[Waypoint]]:
        """((N, 2) world x-y, waypoints) of a cell path: shortcut (``config.smooth``) within
        ``within``, densified to ``config.waypoint_spacing``, each with the field's region."""
        cfg = self.config
        if cfg.smooth and len(cells) > 2:
            # shortcuts stay on free cells (and the unobserved cells the path itself crosses)
            sight = within & self.free
            sight[cells[:, 0], cells[:, 1]] = True
            cells = shortcut(cells, sight)
        xy = self._world(cells)
        xy = densify(xy, cfg.waypoint_spacing)
        li = oracle_labels(self.oracle, np.column_stack([xy, np.full(len(xy), self.query_z)]))
        labels = [self.oracle.region_labels[int(k)] if k >= 0 else None for k in li]
        waypoints = [
            Waypoint(float(p[0]), float(p[1]), self.z, label, rv, self.storey)
            for p, label, rv in zip(xy, labels, self._region_vertices(xy, labels), strict=True)
        ]
        return xy, waypoints

    def _route_steps(
        self, topo: list[int], start_v: Vertex | None, goal_v: Vertex
    ) -> list[RouteStep]:
        """The route's vertices, with the start and goal vertices when they are not on it."""
        route = [
            RouteStep(v.id, v.node_type, v.class_name)
            for v in (self.topomap.vertex(i) for i in topo)
        ]
        if goal_v.id != topo[-1]:
            route.append(RouteStep(goal_v.id, goal_v.node_type, goal_v.class_name))
        if start_v is not None and start_v.id != topo[0]:
            route.insert(0, RouteStep(start_v.id, start_v.node_type, start_v.class_name))
        return route

    def _door_route(
        self, start_region: int, start_xy: np.ndarray, goal_region: int, goal_xy: np.ndarray
    ) -> list[int] | None:
        """A* from the start position to the goal through entrances: a state is "through
        entrance e, now in region r", placed at e's centre; costs and heuristic are straight-line
        distances (start -> first entrance -> ... -> last entrance -> goal). Returns the vertex
        route [start region, entrance, region, ..., goal region]."""
        if start_region == goal_region:
            return [start_region]
        entrances = [
            v for v in self.topomap.entrances() if len(v.regions) == 2 and self._on_storey(v)
        ]
        doors_of: dict[int, list[Vertex]] = {}
        for e in entrances:
            for r in e.regions:
                if self.topomap.edge_between(r, e.id) is not None:
                    doors_of.setdefault(r, []).append(e)
        states: dict[tuple[int, int], int] = {}
        positions: dict[int, np.ndarray] = {
            0: np.asarray(start_xy[:2], dtype=np.float64),
            1: goal_xy,
        }
        for r, doors in doors_of.items():  # only through doors joined to both their regions
            for e in doors:
                k = states.setdefault((e.id, r), len(states) + 2)
                positions[k] = np.asarray(e.bbox_center[:2], dtype=np.float64)
        neighbors: dict[int, list[int]] = {0: [], 1: []}

        def other(e: Vertex, r: int) -> int:
            return e.regions[1] if e.regions[0] == r else e.regions[0]

        for e in doors_of.get(start_region, []):
            if (e.id, other(e, start_region)) in states:
                neighbors[0].append(states[(e.id, other(e, start_region))])
        for (eid, r), k in states.items():
            nxt = neighbors.setdefault(k, [])
            if r == goal_region:
                nxt.append(1)
            for e2 in doors_of.get(r, []):
                if e2.id != eid and (e2.id, other(e2, r)) in states:
                    nxt.append(states[(e2.id, other(e2, r))])
        path = astar(neighbors, positions, 0, 1)
        if path is None:
            return None
        inverse = {k: key for key, k in states.items()}
        route = [start_region]
        for k in path[1:-1]:
            eid, r = inverse[k]
            route += [eid, r]
        return route

    def _path_to(
        self, v: Vertex, start: tuple[int, int], allowed: np.ndarray, within_box: bool = False
    ) -> list[tuple[int, int]] | None:
        """Grid path from ``start`` to where a route to ``v`` ends, within ``allowed``: for an
        object the free cell beside it that is nearest along the way (any cell within
        ``robot_radius + approach`` of its box, or 0.5 / 1.0 m farther when furniture keeps the
        robot away), for a region or an entrance the free cell nearest to its centre (within
        its box)."""
        if v.node_type == "object":
            lo, hi = v.bbox_min, v.bbox_max
            base = self.config.robot_radius + self.config.approach
            # furniture may keep the robot away (a picture above a sofa): stand farther off
            for reach in (base, base + 0.5, base + 1.0):
                mask = self._box_mask(lo, hi, reach) & allowed & self.free
                ys, xs = np.nonzero(mask)
                if len(ys) == 0:
                    continue
                p = self._world(np.stack([ys, xs], axis=1))
                gap = np.linalg.norm(np.maximum(0.0, np.maximum(lo[:2] - p, p - hi[:2])), axis=1)
                near = gap <= reach
                if not near.any():
                    continue
                beside = np.zeros_like(mask)
                beside[ys[near], xs[near]] = True
                goal = self._cell(np.asarray(v.bbox_center))
                dy, dx = np.abs(ys[near] - goal[0]), np.abs(xs[near] - goal[1])
                slack = float(np.max(dx + dy + (SQRT2 - 2.0) * np.minimum(dx, dy)))
                path = grid_astar(allowed, start, goal, beside, slack, self._cost)
                if path is not None:
                    return path
            return None
        goal_cell = self._anchor_cell(v, allowed & self.free, within_box)
        return None if goal_cell is None else grid_astar(allowed, start, goal_cell, cost=self._cost)

    def _anchor_cell(
        self, v: Vertex, allowed: np.ndarray, within_box: bool = False
    ) -> tuple[int, int] | None:
        """The free cell of ``allowed`` a route from / to a vertex starts or ends at: for an
        object the one nearest to its box, for a region or an entrance the one nearest to its
        centre (within its box when possible; only there with ``within_box``)."""
        lo, hi = v.bbox_min, v.bbox_max
        if v.node_type == "object":
            return self._nearest_free_to_box(lo, hi, allowed, 1.5)
        inside = allowed & self._box_mask(lo, hi, 0.0)
        size = float(np.max(hi[:2] - lo[:2]))
        centre = np.asarray(v.bbox_center)
        cell = self._nearest_free(centre, inside, size)
        if cell is None and not within_box:
            cell = self._nearest_free(centre, allowed, size)
        return cell

    # --- buildings: storeys joined by stairs ----------------------------------------------
    def _plan_building(self, start: Start, goal: Goal) -> PlanResult:
        """:meth:`plan` in a building. On one storey: that storey's plan. Across storeys: the
        cheapest chain of flights (Dijkstra over the start, the goal and the flights' ends; a
        storey's legs cost their straight-line door route, a flight its length), then per
        storey a grid path on its own grid (start to the first flight's foot or head, flight
        to flight, the last flight to the goal) and, between them, waypoints up or down each
        flight (z following the steps from one storey's waypoint height to the next's)."""
        assert self.floors is not None
        pos, start_v = self._resolve_start(start)
        if start_v is not None:
            k = self._storey_of(start_v)
            start = start_v.id
        else:
            assert pos is not None
            k = int(self.floors.floor_of(pos[None])[0]) if len(pos) == 3 else 0
        here = self._storeys[k]
        s = here._start_of(start)
        goal_v, match = self._resolve_goal(goal, s.xy, k)
        g = self._storey_of(goal_v)
        if g == k:
            res = here._plan_storey(start, goal_v.id)
            res.goal_match = match
            return res
        goal_region = self._storeys[g]._vertex_region(goal_v)
        goal_xy = np.asarray(goal_v.bbox_center[:2], dtype=np.float64)
        chain = self._flight_chain(k, s, g, goal_region, goal_xy)
        xy_all: list[np.ndarray] = []
        waypoints: list[Waypoint] = []
        route: list[RouteStep] = []
        cur: _PlanStart | None = s
        cur_xy, cur_region, floor = s.xy, s.region, k
        for flight, up in [*chain, (None, True)]:
            planner = self._storeys[floor]
            if flight is None:
                target: Vertex | tuple[np.ndarray, int] = goal_v
            else:
                end = flight.foot if up else flight.head
                target = (end, flight.regions[0] if up else flight.regions[1])
            cells, within, topo, on = self._leg(planner, cur, cur_xy, cur_region, target, start)
            xy, wps = on._waypoints(cells, within)
            xy_all.append(xy)
            waypoints += wps
            route += [
                RouteStep(v.id, v.node_type, v.class_name)
                for v in (self.topomap.vertex(i) for i in topo)
            ]
            if flight is None:
                break
            nxt = flight.floors[1] if up else flight.floors[0]
            after = flight.head if up else flight.foot
            climb_xy, climb = self._climb(flight, up, xy[-1], after)
            xy_all.append(climb_xy)
            waypoints += climb
            route.append(
                RouteStep(flight.vertex.id, flight.vertex.node_type, flight.vertex.class_name)
            )
            cur, cur_xy, floor = None, after, nxt
            cur_region = flight.regions[1] if up else flight.regions[0]
        if goal_v.id != route[-1].id:
            route.append(RouteStep(goal_v.id, goal_v.node_type, goal_v.class_name))
        if s.vertex is not None and s.vertex.id != route[0].id:
            route.insert(0, RouteStep(s.vertex.id, s.vertex.node_type, s.vertex.class_name))
        path = np.concatenate(xy_all)
        first = here._world([s.escape[0]])[0] if s.escape else s.xy
        last = waypoints[-1]
        return PlanResult(
            start=(float(first[0]), float(first[1]), here.z),
            start_vertex=s.region,
            goal_vertex=goal_v.id,
            goal_position=(last.x, last.y, last.z),
            route=route,
            waypoints=waypoints,
            length=path_length(path),
            goal_match=match,
        )

    def _storey_of(self, v: Vertex) -> int:
        """The storey a vertex stands on (the lower one for stairs)."""
        return 0 if v.floor is None else int(v.floor)

    def _leg(
        self,
        planner: Planner,
        start: _PlanStart | None,
        start_xy: np.ndarray,
        start_region: int,
        target: Vertex | tuple[np.ndarray, int],
        original: Start,
    ) -> tuple[np.ndarray, np.ndarray, list[int], Planner]:
        """(cells, the cells the path may use, vertex route, the planner whose grid the cells
        are on) of one storey's leg: from the plan's start (``start``) or a flight's end
        (``start_xy`` in ``start_region``) to ``target`` (the goal vertex, or a flight's end
        and its region); on the planning grid, else on the occupancy grid's own cells."""
        grids = [planner]
        if planner.resolution > planner._occupancy.resolution + 1e-9:
            grids.append(planner._fine_planner())
        error: PlanningError | None = None
        for on in grids:
            try:
                if start is not None:
                    s = start if on is planner else on._start_of(original)
                else:
                    s = on._point_start(start_xy, start_region)
                if isinstance(target, Vertex):
                    goal_region = on._vertex_region(target)
                    topo = on._vertex_route(s, target, goal_region)
                    cells, within = on._grid_path(s, target, topo, strict=False)
                else:
                    topo = on._route_to(s, target[1], target[0])
                    cells, within = on._grid_path_to(s, target[0], topo)
                return np.array(s.escape[:-1] + list(cells)), within, topo, on
            except PlanningError as exc:
                if exc.reason not in ("unreachable", "goal_not_free", "start_not_free"):
                    raise
                error = exc
        assert error is not None
        raise error

    def _point_start(self, xy: np.ndarray, region: int) -> _PlanStart:
        """A leg's start at a flight's end (world x-y, on free space of this storey)."""
        cell = self._nearest_free(xy, self.free, self.config.snap_distance)
        if cell is None:
            raise PlanningError(
                f"no free space at ({xy[0]:.2f}, {xy[1]:.2f}) on {floor_name(self.storey or 0)} "
                "where the stairs arrive",
                "unreachable",
            )
        return _PlanStart(None, region, cell, self._world([cell])[0], [])

    def _grid_path_to(
        self, s: _PlanStart, xy: np.ndarray, topo: list[int]
    ) -> tuple[list[tuple[int, int]], np.ndarray]:
        """(grid cells from the start cell to the free cell nearest to ``xy``, the cells the
        path may use): in the route's corridor, else anywhere connected to the start."""
        goal = self._nearest_free(xy, self.free, self.config.snap_distance)
        if goal is None:
            raise PlanningError(
                f"no free space at the stairs ({xy[0]:.2f}, {xy[1]:.2f}) on "
                f"{floor_name(self.storey or 0)} for a robot of radius "
                f"{self.config.robot_radius:g} m",
                "goal_not_free",
            )
        allowed, reach = self._corridor(s.cell, topo)
        if allowed[s.cell] and allowed[goal]:
            path = grid_astar(allowed, s.cell, goal, cost=self._cost)
            if path is not None:
                return path, allowed
        if reach[goal]:
            path = grid_astar(reach, s.cell, goal, cost=self._cost)
            if path is not None:
                return path, reach
        raise PlanningError(
            f"the stairs at ({xy[0]:.2f}, {xy[1]:.2f}) on {floor_name(self.storey or 0)} are "
            f"not connected to ({s.xy[0]:.2f}, {s.xy[1]:.2f}) for a robot of radius "
            f"{self.config.robot_radius:g} m",
            "unreachable",
        )

    def _climb(
        self, flight: _Flight, up: bool, before: np.ndarray, after: np.ndarray
    ) -> tuple[np.ndarray, list[Waypoint]]:
        """((N, 2) x-y, waypoints) up (``up``) or down a flight, between the last waypoint of
        one storey (``before``) and where the next storey's leg starts (``after``), both
        excluded; z follows the steps from one storey's waypoint height to the other's."""
        assert self.floors is not None
        cfg = self.config
        a, b = flight.floors
        za, zb = self.floors.floors[a].floor_z, self.floors.floors[b].floor_z
        z0, z1 = (za, zb) if up else (zb, za)
        line = densify(np.stack([before, after]), cfg.waypoint_spacing)
        xy = line[1:-1] if len(line) > 2 else line[:0]
        t = np.linspace(0.0, 1.0, len(line))[1:-1] if len(line) > 2 else np.zeros(0)
        ground = z0 + t * (z1 - z0)
        pts = np.column_stack([xy, ground + cfg.query_height]) if len(xy) else np.zeros((0, 3))
        li = oracle_labels(self.oracle, pts) if len(pts) else np.zeros(0, dtype=np.int64)
        storeys = self.floors.floor_of(pts) if len(pts) else np.zeros(0, dtype=np.int64)
        out = [
            Waypoint(
                float(p[0]),
                float(p[1]),
                float(zg + cfg.waypoint_height),
                self.oracle.region_labels[int(k)] if k >= 0 else None,
                None,
                int(f),
                flight.vertex.id,
            )
            for p, zg, k, f in zip(xy, ground, li, storeys, strict=True)
        ]
        return np.vstack([xy, after[None]]) if len(xy) else after[None], out

    def _flight_chain(
        self, k: int, s: _PlanStart, g: int, goal_region: int, goal_xy: np.ndarray
    ) -> list[tuple[_Flight, bool]]:
        """The flights (each with ``True`` when it is climbed) from storey ``k`` (the start) to
        storey ``g`` (the goal) that make the shortest route: Dijkstra on a graph of the start,
        the goal and both ends of every flight, joined on one storey by the length of their
        door route and along a flight by its length."""
        graph = nx.Graph()
        places: dict[object, tuple[int, int, np.ndarray]] = {
            "start": (k, s.region, s.xy),
            "goal": (g, goal_region, goal_xy),
        }
        flights = [f for f in (self._flight(v) for v in self.topomap.stairs()) if f is not None]
        for f in flights:
            places[(f.vertex.id, "foot")] = (f.floors[0], f.regions[0], f.foot)
            places[(f.vertex.id, "head")] = (f.floors[1], f.regions[1], f.head)
            graph.add_edge((f.vertex.id, "foot"), (f.vertex.id, "head"), weight=f.length)
        names = list(places)
        for i, u in enumerate(names):
            for w in names[i + 1 :]:
                (fu, ru, xu), (fw, rw, xw) = places[u], places[w]
                if fu != fw:
                    continue
                cost = self._storeys[fu]._route_length(ru, xu, rw, xw)
                if cost is not None:
                    graph.add_edge(u, w, weight=cost)
        try:
            path = nx.dijkstra_path(graph, "start", "goal")
        except (nx.NetworkXNoPath, nx.NodeNotFound):
            raise PlanningError(
                f"no stairs join {floor_name(k)} to {floor_name(g)} in the map (it has "
                f"{len(flights)} flight{'s' if len(flights) != 1 else ''} a robot can use)",
                "unreachable",
            ) from None
        by_id = {f.vertex.id: f for f in flights}
        chain = []
        for u, w in itertools.pairwise(path):
            if isinstance(u, tuple) and isinstance(w, tuple) and u[0] == w[0]:
                chain.append((by_id[u[0]], u[1] == "foot"))
        return chain

    def _route_length(
        self, region_a: int, xy_a: np.ndarray, region_b: int, xy_b: np.ndarray
    ) -> float | None:
        """Straight-line length of the door route from ``xy_a`` in ``region_a`` to ``xy_b`` in
        ``region_b`` on this storey, metres; None when no route joins them."""
        if region_a not in self.neighbors or region_b not in self.neighbors:
            return None
        route = self._door_route(region_a, xy_a, region_b, xy_b)
        if route is None:
            return None
        pts = [xy_a] + [self.positions[v] for v in route[1::2]] + [xy_b]
        return path_length(np.array(pts, dtype=np.float64))

    def _flight(self, v: Vertex) -> _Flight | None:
        """The flight a stairs vertex stands for, as the planner walks it (cached); None when
        it joins storeys the scene does not have or lacks free space at an end."""
        if v.id in self._flights:
            return self._flights[v.id]
        self._flights[v.id] = flight = self._make_flight(v)
        return flight

    def _make_flight(self, v: Vertex) -> _Flight | None:
        assert self.floors is not None
        lower = self._storey_of(v)
        a, b = (min(v.floors), max(v.floors)) if v.floors else (lower, lower + 1)
        if b >= len(self._storeys) or a == b:
            return None
        lo, hi = np.asarray(v.bbox_min[:2]), np.asarray(v.bbox_max[:2])
        foot, head = None, None
        best = 0.0
        for st in self.floors.stairs:  # the floor layout's record of the flight: its ends
            if tuple(st.floors) != (a, b) or st.foot is None or st.head is None:
                continue
            w = min(hi[0], st.xy_max[0]) - max(lo[0], st.xy_min[0])
            h = min(hi[1], st.xy_max[1]) - max(lo[1], st.xy_min[1])
            if w > 0 and h > 0 and w * h > best:
                best, foot, head = w * h, np.array(st.foot), np.array(st.head)
        pa, pb = self._storeys[a], self._storeys[b]
        if foot is None or head is None:
            foot, head = _flight_ends(lo, hi, pa, pb)
        up = head - foot
        n = float(np.linalg.norm(up))
        up = up / n if n > 1e-6 else np.zeros(2)
        foot_xy = _walk_off(pa, foot, -up, lo, hi)
        head_xy = _walk_off(pb, head, up, lo, hi)
        if foot_xy is None or head_xy is None:
            return None
        ra, rb = pa.region_at(foot_xy)[1], pb.region_at(head_xy)[1]
        linked = [
            self.topomap.vertex(e.end_node)
            for e in self.topomap.edges_of_type("stairs_region")
            if e.start_node == v.id and e.end_node in self.topomap
        ]
        ra = ra if ra is not None else next((r.id for r in linked if pa._on_storey(r)), None)
        rb = rb if rb is not None else next((r.id for r in linked if pb._on_storey(r)), None)
        if ra is None or rb is None:
            return None
        dz = self.floors.floors[b].floor_z - self.floors.floors[a].floor_z
        length = math.hypot(float(np.linalg.norm(head_xy - foot_xy)), dz)
        return _Flight(v, (a, b), foot_xy, head_xy, (ra, rb), length)


@dataclass
class _Flight:
    """A flight of stairs as the planner walks it."""

    vertex: Vertex
    """The map's stairs vertex."""
    floors: tuple[int, int]
    """(lower, upper) storey."""
    foot: np.ndarray
    """(2,) world x-y of the free cell of the lower storey where the flight is entered."""
    head: np.ndarray
    """(2,) world x-y of the free cell of the upper storey where it is left."""
    regions: tuple[int, int]
    """Region vertex at the foot (lower storey) and at the head (upper storey)."""
    length: float
    """Length from foot to head, metres (3-D)."""


def _walk_off(
    planner: Planner, xy: np.ndarray, away: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> np.ndarray | None:
    """The first free cell of ``planner``'s storey from ``xy`` along ``away``, beyond the
    flight's box ``lo``-``hi`` (its top treads may look like floor) and at most 2 m past it,
    else the free cell nearest to ``xy`` within 1 m; world x-y."""
    h, w = planner.free.shape
    if np.any(away):
        # where the ray leaves the box
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(away > 0, (hi - xy) / away, np.where(away < 0, (lo - xy) / away, np.inf))
        start = max(0.0, float(np.min(t))) if np.isfinite(np.min(t)) else 0.0
        start += planner.resolution / 2
        for d in np.arange(start, start + 2.0, planner.resolution / 2):
            cy, cx = planner._cell(xy + away * d)
            if 0 <= cy < h and 0 <= cx < w and planner._main[cy, cx]:
                return np.asarray(planner._world([(cy, cx)])[0])
    cell = planner._nearest_free(xy, planner._main, 1.0)
    return None if cell is None else np.asarray(planner._world([cell])[0])


def _flight_ends(
    lo: np.ndarray, hi: np.ndarray, lower: Planner, upper: Planner
) -> tuple[np.ndarray, np.ndarray]:
    """(foot, head) world x-y of a straight flight known by its box alone: the middles of the
    box's two short sides; the foot is the one with more free floor of the lower storey
    beyond it, and the head more of the upper's (ties: the foot at the lower coordinate)."""
    axis = 0 if hi[0] - lo[0] >= hi[1] - lo[1] else 1
    mid = (lo + hi) / 2
    e0, e1 = mid.copy(), mid.copy()
    e0[axis], e1[axis] = lo[axis], hi[axis]
    out = np.zeros(2)
    out[axis] = 1.0

    def free_beyond(p: Planner, end: np.ndarray, sign: float) -> int:
        a = end + out * sign * 0.6
        box_lo, box_hi = np.minimum(end, a), np.maximum(end, a)
        other = 1 - axis
        box_lo[other], box_hi[other] = lo[other], hi[other]
        return int((p._box_mask(box_lo, box_hi, 0.0) & p.free).sum())

    forward = free_beyond(lower, e0, -1.0) + free_beyond(upper, e1, 1.0)
    backward = free_beyond(lower, e1, 1.0) + free_beyond(upper, e0, -1.0)
    return (e1, e0) if backward > forward else (e0, e1)
