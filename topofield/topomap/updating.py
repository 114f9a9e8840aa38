"""Updating a built map with new posed RGB-D frames (paper, "Updating"); the field is not
retrained.

- Objects: detections are merged into tracks seeded from the map's object vertices. A
  detection that matches a vertex counts as one more observation of it; one that matches none
  starts (or feeds) a candidate track, kept across calls, which becomes a new vertex once it is
  seen in more than 3 frames (``min_new_observations``), with its object-region (validated) and
  object-object edges.
- Regions: back-projected points are labelled by the field; a region vertex's box grows to
  take in points of its label that lie outside it, close to it (``max_region_growth``), in space
  no other region box claims, and seen often enough (``growth_support`` points in
  ``growth_frames`` frames per ``growth_cell``-sized cell).
- Edges: object-region and object-object edges are rebuilt and validated again every
  ``revalidate_every`` frames (the paper calls the LLM every 50 frames).
- Buildings (a map of several storeys, the scene's :class:`~topofield.floors.FloorLayout`
  given): everything happens per storey. A new object vertex stands on the storey of its
  points' median height (``floor``) and joins a room of that storey only; a point grows only
  the rooms of its own storey, within that storey's height band above its floor (the
  per-storey ``floor_z`` / ``region_height`` the build recorded); a grown room's floor vertex
  grows with it. The updater adds no entrances or stairs, so those stay on their storeys. A
  one-storey map is updated as before.

Every call that changes the map bumps ``meta.revision``. World frame: metres, z up.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from topofield.perception.protocols import Detector
from topofield.scan.frame import Frame
from topofield.scan.instances import InstanceTable
from topofield.topomap.config import MapConfig, RegionOracle, oracle_labels
from topofield.topomap.edges import (
    add_validated,
    assign_objects,
    object_object_candidates,
    object_region_votes,
    refresh_captions,
)
from topofield.topomap.objects import ObjectTracker, observe_detection, track_vertex
from topofield.topomap.schema import TopoMap, Vertex
from topofield.topomap.validators import EdgeValidator, PriorValidator

if TYPE_CHECKING:
    from topofield.floors import FloorLayout

__all__ = ["MapUpdater", "UpdateConfig", "UpdateReport"]


@dataclass
class UpdateConfig(MapConfig):
    """:class:`MapConfig` plus the parameters of updating."""

    min_new_observations: int = 4
    """A new object needs this many frames to become a vertex (paper: more than 3)."""
    revalidate_every: int = 50
    """Edges are rebuilt and validated again after this many frames (paper: 50)."""
    region_point_stride: int = 8
    """Every n-th pixel (in both directions) of a frame is labelled for region growth."""
    max_region_growth: float = 1.0
    """Points farther than this from a region's box do not grow it, metres."""
    growth_cell: float = 0.2
    """Cell size of the growth evidence grid, metres."""
    growth_support: int = 5
    """Points of the region's label a cell needs before the box takes it in."""
    growth_frames: int = 2
    """Frames a cell must be seen in before the box takes it in."""


@dataclass
class UpdateReport:
    """What one :meth:`MapUpdater.add_frames` call changed."""

    frames: int = 0
    """Frames processed."""
    new_vertices: list[int] = field(default_factory=list)
    """Ids of object vertices added."""
    observed_vertices: dict[int, int] = field(default_factory=dict)
    """Existing object vertex id -> new observations of it."""
    grown_regions: dict[int, tuple[list[float], list[float]]] = field(default_factory=dict)
    """Region vertex id -> (old (x0, y0, x1, y1), new (x0, y0, x1, y1)) box footprint."""
    revalidated: bool = False
    """Whether edges were validated again."""
    edges_added: list[int] = field(default_factory=list)
    """Ids of edges added (new objects' edges and re-validation)."""
    edges_removed: list[int] = field(default_factory=list)
    """Ids of edges removed by re-validation."""
    pending_candidates: int = 0
    """Candidate objects not (yet) seen often enough to be vertices."""
    revision: int = 0
    """``meta.revision`` after the call."""

    @property
    def changed(self) -> bool:
        return bool(
            self.new_vertices
            or self.observed_vertices
            or self.grown_regions
            or self.edges_added
            or self.edges_removed
        )


class MapUpdater:
    """Keeps a map up to date with new frames (objects, region extents, edges)."""

    def __init__(
        self,
        topomap: TopoMap,
        oracle: RegionOracle,
        detector: Detector,
        config: UpdateConfig | MapConfig | None = None,
        validator: EdgeValidator | None = None,
        instance_table: InstanceTable | None = None,
        depth_range: tuple[float, float] = (0.1, 10.0),
        floors: FloorLayout | None = None,
    ) -> None:
        """Args:
        topomap: the map to update in place.
        oracle: the field's region inference.
        detector: object detector (annotations need ``instance_table``).
        config: an :class:`UpdateConfig` (a plain :class:`MapConfig` gets update defaults).
        validator: edge validator; None = :class:`PriorValidator` with the default encoder.
        instance_table: labels for an annotation detector.
        depth_range: depth readings outside (min, max] metres are missing.
        floors: the scene's storeys (:attr:`Scene.floors <topofield.scene.Scene.floors>`);
            with two or more, and floor vertices in the map, the map is updated storey by
            storey (module docstring).
        """
        if config is None:
            config = UpdateConfig()
        elif not isinstance(config, UpdateConfig):
            config = UpdateConfig(**{f: getattr(config, f) for f in MapConfig.__dataclass_fields__})
        self.topomap = topomap
        self.oracle = oracle
        self.detector = detector
        self.config: UpdateConfig = config
        self.validator = validator if validator is not None else PriorValidator()
        self.instance_table = instance_table
        self.depth_range = depth_range
        self.tracker = ObjectTracker(config)
        for o in topomap.objects():
            self.tracker.seed(o.class_name, o.bbox_min, o.bbox_max, o.observations, o.id)
        self.frames_since_validation = 0
        floor = getattr(topomap.meta, "floor_z", None)
        self.floor_z = float(floor) if isinstance(floor, int | float) else 0.0
        height = getattr(topomap.meta, "region_height", None)
        self.height = float(height) if isinstance(height, int | float) else 2.5
        # storey by storey only where the map itself is a building's (a scan of several
        # storeys mapped as one plane, ``MapConfig.storeys=False``, is updated as one)
        several = floors is not None and len(floors.floors) > 1 and topomap.floor_count > 1
        self.floors = floors if several else None
        self.bands = self._storey_bands()
        # per region, per growth cell: [points, frame indices, lo (2,), hi (2,)]
        self._growth: dict[int, dict[tuple[int, int], list[Any]]] = {}

    def add_frames(self, frames: Iterable[Frame]) -> UpdateReport:
        """Fold new frames into the map; returns what changed."""
        cfg = self.config
        report = UpdateReport()
        due = False
        for frame in frames:
            report.frames += 1
            self.frames_since_validation += 1
            self._objects_of(frame, report)
            self._region_points_of(frame)
            if self.frames_since_validation >= cfg.revalidate_every:
                due = True
        self.tracker.consolidate()
        self._promote(report)
        self._grow_regions(report)
        if self.floors is not None and report.grown_regions:
            self._grow_floors(report)
        if due:
            self.frames_since_validation = 0
            self.revalidate(report)
        for vid, n in report.observed_vertices.items():
            if vid in self.topomap:
                self.topomap.vertex(vid).observations += n
        if report.new_vertices or report.grown_regions or report.revalidated:
            refresh_captions(self.topomap, cfg)
        self.topomap.meta.frames_seen += report.frames
        if report.changed:
            self.topomap.bump_revision()
        report.pending_candidates = sum(1 for t in self.tracker.tracks if t.vertex_id is None)
        report.revision = self.topomap.meta.revision
        return report

    # --- objects -----------------------------------------------------------------------------
    def _objects_of(self, frame: Frame, report: UpdateReport) -> None:
        for det in self.detector.detect(frame, self.instance_table):
            if det.score < self.config.min_detection_score:
                continue
            obs = observe_detection(frame, det, self.config, self.depth_range)
            if obs is None:
                continue
            track = self.tracker.add(obs)
            if track.vertex_id is not None:
                report.observed_vertices[track.vertex_id] = (
                    report.observed_vertices.get(track.vertex_id, 0) + 1
                )

    # --- storeys -----------------------------------------------------------------------------
    def _storey_bands(self) -> list[tuple[float, float]]:
        """Per storey (bottom up): (floor z, floor-to-ceiling height) that region growth takes
        points in; the build's per-storey figures (``meta.floors``), else the floor layout's
        (its floor and the top of its band). One entry, the map's own, without floors."""
        if self.floors is None:
            return [(self.floor_z, self.height)]
        recorded = {
            int(f["floor"]): f
            for f in getattr(self.topomap.meta, "floors", None) or []
            if isinstance(f, dict) and isinstance(f.get("floor"), int)
        }
        bands = []
        for f in self.floors.floors:
            rec = recorded.get(f.index, {})
            z = rec.get("floor_z")
            h = rec.get("region_height")
            z = float(z) if isinstance(z, int | float) else f.floor_z
            h = float(h) if isinstance(h, int | float) else max(2.0, f.z_max - z)
            bands.append((z, h))
        return bands

    def storey_of(self, points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int | None:
        """The storey an object stands on: that of its points' median height (its box's middle
        where it has no points), as the build decides; None where the map knows no floors."""
        if self.floors is None:
            return None
        z = float(np.median(points[:, 2])) if len(points) else 0.5 * float(lo[2] + hi[2])
        return int(self.floors.floor_of(np.array([z]))[0])

    def _votes(
        self, objects: Sequence[Vertex], points: dict[int, np.ndarray]
    ) -> dict[int, list[tuple[int, float]]]:
        """Object-region votes (:func:`object_region_votes`); on a building each object votes
        for the rooms of its own storey only."""
        tm, cfg = self.topomap, self.config
        if self.floors is None:
            return object_region_votes(tm, objects, self.oracle, cfg, points)
        votes: dict[int, list[tuple[int, float]]] = {}
        for k in sorted({o.floor or 0 for o in objects}):
            group = [o for o in objects if (o.floor or 0) == k]
            rooms = tm.regions_on_floor(k)
            votes.update(object_region_votes(tm, group, self.oracle, cfg, points, regions=rooms))
        return votes

    def _grow_floors(self, report: UpdateReport) -> None:
        """A floor vertex's box takes in its rooms' grown boxes (x-y; its height band stays)."""
        for fv in self.topomap.floor_vertices():
            rooms = [
                self.topomap.vertex(rid)
                for rid in report.grown_regions
                if rid in self.topomap and (self.topomap.vertex(rid).floor or 0) == fv.floor
            ]
            if not rooms:
                continue
            lo, hi = fv.bbox_min.copy(), fv.bbox_max.copy()
            lo[:2] = np.minimum(lo[:2], np.min([r.bbox_min[:2] for r in rooms], axis=0))
            hi[:2] = np.maximum(hi[:2], np.max([r.bbox_max[:2] for r in rooms], axis=0))
            fv.set_box(lo, hi)

    def _promote(self, report: UpdateReport) -> None:
        cfg = self.config
        new: list[Vertex] = []
        points = {}
        for t in self.tracker.tracks:
            if t.vertex_id is None and t.observations >= cfg.min_new_observations:
                vertex = track_vertex(self.topomap, t)
                vertex.floor = self.storey_of(t.points, t.lo, t.hi)
                v = self.topomap.add_vertex(vertex)
                t.vertex_id = v.id
                new.append(v)
                points[v.id] = t.points
        if not new:
            return
        report.new_vertices.extend(v.id for v in new)
        votes = self._votes(new, points)
        added, _ = assign_objects(self.topomap, new, votes, self.validator, cfg)
        report.edges_added.extend(e.id for e in added)
        ids = {v.id for v in new}
        cands = [
            e
            for e in object_object_candidates(self.topomap, cfg)
            if (e.start_node in ids or e.end_node in ids)
            and self.topomap.edge_between(e.start_node, e.end_node) is None
        ]
        added, _ = add_validated(self.topomap, cands, self.validator, cfg)
        report.edges_added.extend(e.id for e in added)

    def revalidate(self, report: UpdateReport | None = None) -> UpdateReport:
        """Rebuild and validate the object-region and object-object edges of every object."""
        report = report if report is not None else UpdateReport()
        tm, cfg = self.topomap, self.config
        before = {
            (e.edge_type, e.start_node, e.end_node): e.id
            for e in tm.edges
            if e.edge_type in ("object_region", "object_object")
        }
        for e in tm.edges_of_type("object_object"):
            tm.remove_edge(e.start_node, e.end_node)
        objects = tm.objects()
        points = {
            t.vertex_id: t.points
            for t in self.tracker.tracks
            if t.vertex_id is not None and len(t.points)
        }
        votes = self._votes(objects, points)
        assign_objects(tm, objects, votes, self.validator, cfg)
        add_validated(tm, object_object_candidates(tm, cfg), self.validator, cfg)
        after = {
            (e.edge_type, e.start_node, e.end_node): e.id
            for e in tm.edges
            if e.edge_type in ("object_region", "object_object")
        }
        report.revalidated = True
        report.edges_removed.extend(i for k, i in before.items() if k not in after)
        report.edges_added.extend(i for k, i in after.items() if k not in before)
        return report

    # --- regions -----------------------------------------------------------------------------
    def _region_points_of(self, frame: Frame) -> None:
        cfg = self.config
        if not self.topomap.regions():
            return
        pts, valid, _ = frame.points(cfg.region_point_stride, *self.depth_range)
        pts = pts[valid]
        if self.floors is None:
            self._region_evidence(frame, pts, self.topomap.regions(), self.bands[0])
            return
        storey = self.floors.floor_of(pts)
        for k, band in enumerate(self.bands):
            rooms = self.topomap.regions_on_floor(k)
            if rooms:
                self._region_evidence(frame, pts[storey == k], rooms, band)

    def _region_evidence(
        self, frame: Frame, pts: np.ndarray, regions: list[Vertex], band: tuple[float, float]
    ) -> None:
        """Gather the growth evidence of ``regions`` (one storey's) from a frame's points
        (those of that storey), taking the points ``band`` (floor z, height) holds."""
        cfg = self.config
        floor_z, height = band
        z_ok = (pts[:, 2] >= floor_z - 0.1) & (pts[:, 2] <= floor_z + height + 0.1)
        pts = pts[z_ok]
        if not len(pts):
            return
        lo = np.array([r.bbox_min[:2] for r in regions])  # (R, 2)
        hi = np.array([r.bbox_max[:2] for r in regions])
        xy = pts[:, :2].astype(np.float64)
        inside_any = np.any(
            np.all((xy[:, None] >= lo[None]) & (xy[:, None] <= hi[None]), axis=2), axis=1
        )
        cand = ~inside_any
        if not cand.any():
            return
        xy = xy[cand]
        labels = oracle_labels(self.oracle, pts[cand], cfg.min_label_margin)
        names = self.oracle.region_labels
        gap = np.maximum(0.0, np.maximum(lo[None] - xy[:, None], xy[:, None] - hi[None]))
        dist = np.linalg.norm(gap, axis=2)  # (N, R)
        for k, r in enumerate(regions):
            if r.class_name not in names:
                continue
            li = names.index(r.class_name)
            sel = (labels == li) & (dist[:, k] <= cfg.max_region_growth)
            # the nearest region of that label takes the point
            same = [j for j, o in enumerate(regions) if o.class_name == r.class_name]
            if len(same) > 1:
                sel &= np.argmin(dist[:, same], axis=1) == same.index(k)
            if not sel.any():
                continue
            pts_r = xy[sel]
            cells = np.floor(pts_r / cfg.growth_cell).astype(np.int64)
            store = self._growth.setdefault(r.id, {})
            uniq, inv = np.unique(cells, axis=0, return_inverse=True)
            inv = inv.ravel()
            for k_cell, c in enumerate(uniq):
                p = pts_r[inv == k_cell]
                key = (int(c[0]), int(c[1]))
                entry = store.get(key)
                if entry is None:
                    entry = store[key] = [0, set(), p.min(axis=0), p.max(axis=0)]
                entry[0] += len(p)
                entry[1].add(frame.index)
                entry[2] = np.minimum(entry[2], p.min(axis=0))
                entry[3] = np.maximum(entry[3], p.max(axis=0))

    def _grow_regions(self, report: UpdateReport) -> None:
        cfg = self.config
        for rid, store in self._growth.items():
            if rid not in self.topomap:
                continue
            ready = [
                c
                for c, e in store.items()
                if e[0] >= cfg.growth_support and len(e[1]) >= cfg.growth_frames
            ]
            if not ready:
                continue
            r = self.topomap.vertex(rid)
            lo, hi = r.bbox_min.copy(), r.bbox_max.copy()
            lo[:2] = np.minimum(lo[:2], np.min([store[c][2] for c in ready], axis=0))
            hi[:2] = np.maximum(hi[:2], np.max([store[c][3] for c in ready], axis=0))
            old = [*r.bbox_min[:2].tolist(), *r.bbox_max[:2].tolist()]
            r.set_box(lo, hi)
            report.grown_regions[rid] = (old, [*lo[:2].tolist(), *hi[:2].tolist()])
            for c in ready:
                del store[c]
