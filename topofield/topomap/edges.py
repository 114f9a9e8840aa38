"""Candidate edges from geometry, their validation, and template captions.

- object-region: the region vertex that most of the object's points fall in according to the
  field (a vote, robust to a field that errs near walls), with containment of the object's
  centre in the region box as a tie-breaker; a rejected edge retries the runner-up region.
- object-object: ConceptGraphs-style box proximity within one region ("on", "under",
  "next to", "near"), at most ``max_object_neighbors`` per object, nearest first.
- region-region: regions joined by at least one entrance ("connected").
- region-entrance: each entrance with each of its two regions ("connected").

Compass words use x = east, y = north.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import cast

import numpy as np

from topofield.scan.regions import RegionLayout
from topofield.topomap.config import MapConfig, RegionOracle, oracle_labels
from topofield.topomap.relations import (
    article,
    box_distance,
    object_object_relation,
    position_in,
    position_relative,
    region_caption,
)
from topofield.topomap.schema import Edge, EdgeType, TopoMap, Validation, Vertex
from topofield.topomap.validators import EdgeDecision, EdgeValidator

__all__ = [
    "add_validated",
    "assign_objects",
    "object_object_candidates",
    "object_probe_points",
    "object_region_edge",
    "object_region_votes",
    "refresh_captions",
    "region_edges",
    "region_for_point",
]


def object_probe_points(
    obj: Vertex, points: np.ndarray | None = None, limit: int = 200
) -> np.ndarray:
    """(N, 3) points at which the field is asked for an object's region: its own 3D points when
    known (evenly subsampled), else a 3x3x3 lattice inside its box."""
    if points is not None and len(points):
        idx = np.linspace(0, len(points) - 1, min(limit, len(points))).astype(np.int64)
        return np.asarray(points, dtype=np.float64)[idx]
    lo, hi = obj.bbox_min, obj.bbox_max
    t = np.array([0.2, 0.5, 0.8])
    g = np.stack(np.meshgrid(t, t, t, indexing="ij"), axis=-1).reshape(-1, 3)
    return cast(np.ndarray, lo + g * (hi - lo))


def region_for_point(
    xy: np.ndarray, regions: Sequence[Vertex], pad: float = 0.1, reach: float = 0.5
) -> int | None:
    """The region whose x-y box (grown by ``pad``) holds ``xy`` (smallest box first), else the
    region whose box is nearest within ``reach`` metres."""
    best, best_area = None, np.inf
    for r in regions:
        lo, hi = r.bbox_min[:2] - pad, r.bbox_max[:2] + pad
        if np.all(xy >= lo) and np.all(xy <= hi):
            area = float(np.prod(hi - lo))
            if area < best_area:
                best, best_area = r.id, area
    if best is not None:
        return best
    dist = [box_distance(xy, xy, r.bbox_min[:2], r.bbox_max[:2]) for r in regions]
    k = int(np.argmin(dist)) if dist else -1
    return regions[k].id if k >= 0 and dist[k] <= reach else None


def object_region_votes(
    topomap: TopoMap,
    objects: Sequence[Vertex],
    oracle: RegionOracle,
    config: MapConfig,
    points: Mapping[int, np.ndarray] | None = None,
    layout: RegionLayout | None = None,
    regions: Sequence[Vertex] | None = None,
) -> dict[int, list[tuple[int, float]]]:
    """Object vertex id -> [(region vertex id, share of probe points), ...], best first.

    Each probe point votes for the region vertex of its field label whose box (grown by 0.1 m)
    holds it, or lies within 0.3 m of it. Ranking adds a quarter vote for the region whose box
    alone holds the object's centre. With ``layout`` (the map's region vertices are its rooms,
    ``layout_id``), a point votes for the room whose polygon holds it, and the quarter vote goes
    to the room holding the object's centre. ``regions``: the region vertices that may be
    voted for (default every one of the map; a building's updater passes one storey's).
    """
    regions = list(topomap.regions() if regions is None else regions)
    vocab = list(oracle.region_labels)
    probes = [object_probe_points(o, None if points is None else points.get(o.id)) for o in objects]
    if not probes:
        return {}
    counts = np.cumsum([0, *(len(p) for p in probes)])
    pts = np.concatenate(probes)
    by_room = {r.layout_id: r.id for r in regions if r.layout_id is not None}
    if layout is not None and by_room:
        return _room_votes(objects, pts, counts, layout, by_room)
    labels = oracle_labels(oracle, pts, config.min_label_margin)  # (N,)
    if regions:
        lo = np.array([r.bbox_min[:2] for r in regions])  # (R, 2)
        hi = np.array([r.bbox_max[:2] for r in regions])
        rlab = np.array(
            [vocab.index(r.class_name) if r.class_name in vocab else -2 for r in regions]
        )
        ids = np.array([r.id for r in regions])
        same = labels[:, None] == rlab[None, :]  # (N, R) the point's label is the region's
        xy = pts[:, None, :2]
        inside = np.all((xy >= lo - 0.1) & (xy <= hi + 0.1), axis=2) & same
        gap = np.linalg.norm(np.maximum(0.0, np.maximum(lo - xy, xy - hi)), axis=2)
        area = np.prod(hi - lo + 0.2, axis=1)
        # the smallest holding box of the point's label, else the nearest within 0.3 m
        cost = np.where(inside, area[None, :], np.inf)
        near = np.where(same & (gap <= 0.3), 1e9 + gap, np.inf)
        cost = np.minimum(cost, near)
        best = np.argmin(cost, axis=1)
        voted = np.where(np.isfinite(cost[np.arange(len(pts)), best]), best, -1)
    else:
        voted = np.full(len(pts), -1)
    out: dict[int, list[tuple[int, float]]] = {}
    for k, obj in enumerate(objects):
        v = voted[counts[k] : counts[k + 1]]
        n = max(1, len(v))
        share = {
            int(ids[j]): float(c) / n
            for j, c in enumerate(np.bincount(v[v >= 0], minlength=len(regions)))
            if c > 0
        }
        center = np.asarray(obj.bbox_center[:2])
        holders = [
            r.id
            for r in regions
            if np.all(center >= r.bbox_min[:2]) and np.all(center <= r.bbox_max[:2])
        ]
        holder = holders[0] if len(holders) == 1 else None
        rank = dict(share)
        if holder is not None:
            rank[holder] = rank.get(holder, 0.0) + 0.25
        out[obj.id] = [
            (rid, share.get(rid, 0.0)) for rid in sorted(rank, key=lambda r: (-rank[r], r))
        ]
    return out


def _room_votes(
    objects: Sequence[Vertex],
    pts: np.ndarray,
    counts: np.ndarray,
    layout: RegionLayout,
    by_room: Mapping[int, int],
) -> dict[int, list[tuple[int, float]]]:
    """:func:`object_region_votes` where the region vertices are a layout's rooms: each probe
    point votes for the vertex of the polygon holding it (in 2-D: an object's top is still in
    its room), a quarter vote more for the one holding the object's centre."""
    room = layout.region_of(pts[:, :2])
    voted = np.array([by_room.get(int(r), -1) for r in room], dtype=np.int64)
    centres = np.array([o.bbox_center[:2] for o in objects], dtype=np.float64).reshape(-1, 2)
    held = [by_room.get(int(r), -1) for r in layout.region_of(centres)]
    out: dict[int, list[tuple[int, float]]] = {}
    for k, obj in enumerate(objects):
        v = voted[counts[k] : counts[k + 1]]
        n = max(1, len(v))
        ids, c = np.unique(v[v >= 0], return_counts=True)
        share = {int(i): float(m) / n for i, m in zip(ids, c, strict=True)}
        rank = dict(share)
        if held[k] >= 0:
            rank[held[k]] = rank.get(held[k], 0.0) + 0.25
        out[obj.id] = [
            (rid, share.get(rid, 0.0)) for rid in sorted(rank, key=lambda r: (-rank[r], r))
        ]
    return out


def object_region_edge(topomap: TopoMap, obj: Vertex, region: Vertex) -> Edge:
    """The candidate edge "object belongs to region" with its geometric position relation."""
    rel = position_in(obj.bbox_center, region.bbox_min, region.bbox_max)
    where = rel.removeprefix("a ").replace(" b", f" the {region.class_name}")
    return Edge(
        id=topomap.new_edge_id(),
        edge_type="object_region",
        start_node=obj.id,
        end_node=region.id,
        relationship="belong",
        position_relation=rel,
        caption=f"According to the bbox center position and extent, the {obj.class_name} is {where}.",
    )


def object_object_candidates(topomap: TopoMap, config: MapConfig) -> list[Edge]:
    """Proximity edges between objects of the same region, nearest pairs first."""
    objects = topomap.objects()
    region_of = {o.id: (o.regions[0] if o.regions else None) for o in objects}
    pairs = []
    for i, a in enumerate(objects):
        for b in objects[i + 1 :]:
            if region_of[a.id] is None or region_of[a.id] != region_of[b.id]:
                continue
            rel = object_object_relation(
                a.bbox_min,
                a.bbox_max,
                b.bbox_min,
                b.bbox_max,
                next_to=config.object_next_to,
                near=config.object_near,
            )
            if rel is None:
                continue
            gap = box_distance(a.bbox_min, a.bbox_max, b.bbox_min, b.bbox_max)
            pairs.append((gap, a, b, rel))
    pairs.sort(key=lambda t: (t[0], t[1].id, t[2].id))
    degree: dict[int, int] = {}
    out = []
    for _gap, a, b, (relationship, position) in pairs:
        if (
            degree.get(a.id, 0) >= config.max_object_neighbors
            or degree.get(b.id, 0) >= config.max_object_neighbors
        ):
            continue
        degree[a.id] = degree.get(a.id, 0) + 1
        degree[b.id] = degree.get(b.id, 0) + 1
        out.append(
            Edge(
                id=topomap.new_edge_id(),
                edge_type="object_object",
                start_node=a.id,
                end_node=b.id,
                relationship=relationship,
                position_relation=position,
                caption=f"The {a.class_name} is {relationship} the {b.class_name}.",
            )
        )
    return out


def region_edges(topomap: TopoMap) -> list[Edge]:
    """Region-entrance edges for both sides of every entrance and one region-region edge per
    pair of regions that share an entrance."""
    out = []
    joined: set[tuple[int, int]] = set()
    for ent in topomap.entrances():
        if len(ent.regions) != 2:
            continue
        a, b = (topomap.vertex(r) for r in ent.regions)
        for here, there in ((a, b), (b, a)):
            out.append(_pathway(topomap, "region_entrance", here, ent, there))
        key = (min(a.id, b.id), max(a.id, b.id))
        if key in joined:
            continue
        joined.add(key)
        first, second = topomap.vertex(key[0]), topomap.vertex(key[1])
        out.append(_pathway(topomap, "region_region", first, second, second))
    return out


def _pathway(topomap: TopoMap, edge_type: EdgeType, start: Vertex, end: Vertex, to: Vertex) -> Edge:
    """A "connected" edge from ``start`` to ``end``, captioned as the pathway from ``start`` to
    the region ``to``."""
    return Edge(
        id=topomap.new_edge_id(),
        edge_type=edge_type,
        start_node=start.id,
        end_node=end.id,
        relationship="connected",
        position_relation=position_relative(start.bbox_center, end.bbox_center),
        caption=f"The pathway from {start.class_name} to {to.class_name}.",
    )


def _apply(edge: Edge, d: EdgeDecision) -> Edge:
    return edge.model_copy(
        update={
            "relationship": d.relationship or edge.relationship,
            "position_relation": d.position_relation or edge.position_relation,
            "caption": d.caption or edge.caption,
            "validation": Validation(source=d.source, reason=d.reason, fallback=d.fallback),
        }
    )


def add_validated(
    topomap: TopoMap,
    candidates: Sequence[Edge],
    validator: EdgeValidator,
    config: MapConfig,
) -> tuple[list[Edge], list[tuple[Edge, EdgeDecision]]]:
    """Validate the candidates of ``config.validated_edge_types`` (the rest is kept as
    geometry), add the kept ones to the map; returns (added, [(rejected, decision)])."""
    to_check = [e for e in candidates if e.edge_type in config.validated_edge_types]
    decisions: dict[int, EdgeDecision] = {}
    if to_check:
        verdicts = validator.validate(list(to_check), topomap.vertices)
        if len(verdicts) != len(to_check):
            raise RuntimeError(
                f"validator {validator.name} returned {len(verdicts)} decisions for {len(to_check)} edges"
            )
        decisions = {e.id: d for e, d in zip(to_check, verdicts, strict=True)}
    added, rejected = [], []
    for e in candidates:
        d = decisions.get(e.id) or EdgeDecision(
            True, f"{e.edge_type} edge from geometry", source="geometry"
        )
        if d.keep:
            added.append(topomap.add_edge(_apply(e, d)))
        else:
            rejected.append((e, d))
    return added, rejected


def assign_objects(
    topomap: TopoMap,
    objects: Sequence[Vertex],
    votes: Mapping[int, list[tuple[int, float]]],
    validator: EdgeValidator,
    config: MapConfig,
) -> tuple[list[Edge], list[tuple[Edge, EdgeDecision]]]:
    """Object-region edges for ``objects`` (best region first; a rejected edge retries the
    runner-up when it has at least ``second_region_votes`` of the votes). Sets each object's
    ``regions``."""
    for o in objects:
        old = topomap.region_of_object(o.id)
        if old is not None:
            topomap.remove_edge(o.id, old.id)
        o.regions = []
    first = []
    for o in objects:
        ranked = votes.get(o.id, [])
        if ranked:
            first.append(object_region_edge(topomap, o, topomap.vertex(ranked[0][0])))
    added, rejected = add_validated(topomap, first, validator, config)
    retry = []
    for e, _ in rejected:
        ranked = votes.get(e.start_node, [])
        if len(ranked) > 1 and ranked[1][1] >= config.second_region_votes:
            retry.append(
                object_region_edge(
                    topomap, topomap.vertex(e.start_node), topomap.vertex(ranked[1][0])
                )
            )
    if retry:
        added2, rejected2 = add_validated(topomap, retry, validator, config)
        retried = {e.start_node for e in added2}
        rejected = [(e, d) for e, d in rejected if e.start_node not in retried] + rejected2
        added += added2
    for e in added:
        topomap.vertex(e.start_node).regions = [e.end_node]
    return added, rejected


def refresh_captions(topomap: TopoMap, config: MapConfig) -> None:
    """Template captions of region and object vertices from the current edges."""
    regions = topomap.regions()
    if regions:
        scene_lo = np.min([r.bbox_min for r in regions], axis=0)
        scene_hi = np.max([r.bbox_max for r in regions], axis=0)
    for r in regions:
        objs = sorted(topomap.objects_in_region(r.id), key=lambda o: -float(np.prod(o.bbox_extent)))
        r.caption = region_caption(
            r.class_name,
            r.bbox_center,
            scene_lo,
            scene_hi,
            [o.class_name for o in objs],
            config.caption_objects,
        )
    for o in topomap.objects():
        region = topomap.region_of_object(o.id)
        ex = o.bbox_extent
        size = f"{ex[0]:.1f} x {ex[1]:.1f} x {ex[2]:.1f} m"
        where = f" in the {region.class_name}" if region is not None else ""
        o.caption = f"{article(o.class_name).capitalize()}{where}, about {size}."
