"""Graph retrieval: the bodies of the ``.../topomap/{vertices,edges,search,changes}``,
``.../neighbors`` and ``.../regions/{vid}/contents`` queries, shared by the HTTP routes, the
zenoh queryables and the MCP tools (one implementation: they validate, refuse and answer alike).

Revisions are the scene's bundle revision (what every answer's ``revision`` says). A cursor is
bound to the revision it was issued at: the service keeps the last few revisions of each map in
memory, so paging through a listing while the map changes goes on in the revision it started
in (no duplicates, no gaps); a cursor of a revision no longer kept, or of another query, is a
422. Blocking (the sentence encoder): call from worker threads.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any, cast

from topofield.errors import InputError
from topofield.perception.cache import CachedTextEncoder, cached
from topofield.scene import Scene
from topofield.store import read_changes
from topofield.topomap import retrieval as rt
from topofield.topomap.schema import Edge, TopoMap, Vertex
from topofield_client.models import (
    ChangeRecordPublic,
    EdgePage,
    EdgePublic,
    EdgeQuery,
    GraphSearch,
    GraphSearchResult,
    NeighborsQuery,
    NeighborsResult,
    NeighborVertex,
    RegionContentsPublic,
    SearchHitPublic,
    TopoMapChanges,
    VertexHitPublic,
    VertexPage,
    VertexPublic,
    VertexQuery,
)
from topofield_service.problems import BusyError, NotFoundError

__all__ = [
    "KEPT_REVISIONS",
    "find_edges",
    "find_vertices",
    "neighbors",
    "region_contents",
    "search",
    "topomap_changes",
]

KEPT_REVISIONS = 8
"""Revisions of each scene's map kept in memory for cursors issued at them."""

_LOCK = threading.Lock()
_SNAPSHOTS: dict[tuple[str, str], OrderedDict[int, TopoMap]] = {}
_ENCODERS: dict[int, CachedTextEncoder] = {}


def _current(scene: Scene) -> tuple[int, TopoMap]:
    with scene.lock:
        rev, tm = scene.revision, scene.topomap
    if tm is None:
        raise NotFoundError(f"scene {scene.scene_id} has no topometric map", slug="no-topomap")
    key = (scene.scene_id, str(scene.manifest.created))
    with _LOCK:
        kept = _SNAPSHOTS.setdefault(key, OrderedDict())
        kept[rev] = tm
        kept.move_to_end(rev)
        while len(kept) > KEPT_REVISIONS:
            kept.popitem(last=False)
    return rev, tm


def _map_for(scene: Scene, cursor: str | None) -> tuple[int, TopoMap]:
    """The revision and map a listing reads: the current one, or the one its cursor is of."""
    rev, tm = _current(scene)
    try:
        crev = rt.cursor_revision(cursor)
    except InputError as exc:  # a token we never issued names no page: 404
        raise NotFoundError(str(exc), slug="no-such-page") from None
    if crev is None or crev == rev:
        return rev, tm
    with _LOCK:
        held: Mapping[int, TopoMap] = _SNAPSHOTS.get(
            (scene.scene_id, str(scene.manifest.created)), {}
        )
        old = held.get(crev)
    if old is None:  # a page of a map revision no longer held: the state moved on (409)
        raise BusyError(
            f"the cursor is from revision {crev}, which this service no longer holds (the map "
            f"is at revision {rev}): start again without a cursor",
            slug="cursor-expired",
        )
    return crev, old


def _page(items: Any, limit: int, cursor: str | None, rev: int, key: str) -> rt.Page:
    """:func:`rt.paginate`, with a cursor of another listing a conflict (409): the request is
    well formed, the page it continues belongs to other filters."""
    if cursor is not None and rt.decode_cursor(cursor)[2] != key:
        raise BusyError(
            "the cursor belongs to a query with other filters: repeat that query's filters, "
            "or start again without a cursor",
            slug="cursor-mismatch",
        )
    return rt.paginate(items, limit, cursor, rev, key)


def _embed(scene: Scene) -> rt.Embed:
    enc = scene.query.text_encoder
    with _LOCK:
        hit = _ENCODERS.get(id(enc))
        if hit is None or hit.encoder is not enc:
            hit = _ENCODERS[id(enc)] = cached(enc)
    # encode_texts takes a list[str]; retrieval calls it with lists only
    return cast(rt.Embed, hit.encode_texts)


def _locate(scene: Scene) -> rt.Locate:
    """The field's text localization of the scene, as the map's text matching asks it."""

    def locate(text: str) -> list[Any]:
        return list(scene.query.localize_text(text).clusters)

    return locate


def _vertex(v: Vertex) -> dict[str, Any]:
    return v.model_dump(mode="json", by_alias=True)


def _edge(e: Edge) -> EdgePublic:
    return EdgePublic.model_validate(e.model_dump(mode="json"))


def find_vertices(scene: Scene, q: VertexQuery) -> VertexPage:
    """The vertices passing the filters, one page."""
    rev, tm = _map_for(scene, q.cursor)
    region: int | str | None = q.region
    if isinstance(region, str) and region.strip().isdigit():
        region = int(region)
    if region is not None:
        try:
            rt.resolve_region(tm, region)
        except InputError as exc:  # no region of that id or name: 404, like a missing vertex
            raise NotFoundError(str(exc), slug="no-such-region") from None
    flt = rt.VertexFilter(
        node_type=q.node_type,
        class_name=q.class_name,
        class_match=q.class_match,
        class_similarity=q.class_similarity,
        region=region,
        near=tuple(q.near) if q.near is not None else None,  # type: ignore[arg-type]
        radius=q.radius,
        k=q.k,
        min_confidence=q.min_confidence,
        floor=q.floor,
    )
    flt.check()
    embed = _embed(scene) if q.class_name is not None and q.class_match == "similar" else None
    hits = rt.find_vertices(tm, flt, embed)
    page = _page(hits, q.limit, q.cursor, rev, flt.key())
    return VertexPage(
        vertices=[
            VertexHitPublic.model_validate(
                {**_vertex(h.vertex), "distance": h.distance, "similarity": h.similarity}
            )
            for h in page.items
        ],
        next_cursor=page.next_cursor,
        total=page.total,
        revision=page.revision,
    )


def find_edges(scene: Scene, q: EdgeQuery) -> EdgePage:
    """The edges passing the filters, one page."""
    rev, tm = _map_for(scene, q.cursor)
    edges = rt.find_edges(tm, q.edge_type, q.start, q.end, q.relationship, q.vertex)
    key = rt._fingerprint([q.edge_type, q.start, q.end, q.relationship, q.vertex])
    page = _page(edges, q.limit, q.cursor, rev, key)
    return EdgePage(
        edges=[_edge(e) for e in page.items],
        next_cursor=page.next_cursor,
        total=page.total,
        revision=page.revision,
    )


def neighbors(scene: Scene, vertex_id: int, q: NeighborsQuery) -> NeighborsResult:
    """The subgraph within ``q.depth`` hops of a vertex (404: no such vertex)."""
    rev, tm = _current(scene)
    if vertex_id not in tm:
        raise NotFoundError(f"no vertex {vertex_id} in the map of {scene.scene_id}")
    nb = rt.neighborhood(tm, vertex_id, q.depth, q.edge_type)
    return NeighborsResult(
        center=vertex_id,
        depth=q.depth,
        vertices=[
            NeighborVertex.model_validate({**_vertex(v), "hops": nb.hops[v.id]})
            for v in nb.vertices
        ],
        edges=[_edge(e) for e in nb.edges],
        revision=rev,
    )


def region_contents(scene: Scene, region_id: int) -> RegionContentsPublic:
    """A region with its objects, entrances and adjacent regions (404: no such vertex, or
    not a region)."""
    rev, tm = _current(scene)
    if region_id not in tm or tm.vertex(region_id).node_type != "region":
        # the path names a region: an object or entrance vertex is no such resource (404)
        kind = (
            f"vertex {region_id} is a {tm.vertex(region_id).node_type}"
            if region_id in tm
            else (f"no vertex {region_id}")
        )
        raise NotFoundError(f"no region {region_id} in the map of {scene.scene_id} ({kind})")
    c = rt.region_contents(tm, region_id)

    def pub(vs: list[Vertex]) -> list[VertexPublic]:
        return [VertexPublic.model_validate(_vertex(v)) for v in vs]

    return RegionContentsPublic(
        region=VertexPublic.model_validate(_vertex(c.region)),
        objects=pub(c.objects),
        entrances=pub(c.entrances),
        adjacent=pub(c.adjacent),
        edges=[_edge(e) for e in c.edges],
        revision=rev,
    )


def search(scene: Scene, q: GraphSearch) -> GraphSearchResult:
    """Vertices ranked for a text: those it names first (the planner's goal matching), then
    the rest by similarity."""
    rev, tm = _current(scene)
    res = rt.search(tm, q.text, _embed(scene), q.node_type, q.near, locate=_locate(scene))
    return GraphSearchResult(
        text=q.text,
        hits=[
            SearchHitPublic.model_validate(
                {
                    **_vertex(h.vertex),
                    "score": round(h.score, 5),
                    "matched": h.matched,
                    "distance": h.distance,
                    "field": None if h.field is None else round(h.field, 5),
                }
            )
            for h in res.hits[: q.limit]
        ],
        kind=res.resolution.kind if res.resolution is not None else None,
        region_named=res.resolution.region_named if res.resolution is not None else None,
        unresolved=res.unresolved,
        revision=rev,
    )


def topomap_changes(scene: Scene, since: int) -> TopoMapChanges:
    """The change records from revision ``since`` to the current one, or ``too_old``."""
    if since < 0:
        raise InputError(f"since must be a revision >= 0, got {since}")
    with scene.lock:
        bundle, rev, tm = scene.bundle, scene.revision, scene.topomap
    if tm is None:
        raise NotFoundError(f"scene {scene.scene_id} has no topometric map", slug="no-topomap")
    if since > rev:  # a copy newer than the map (e.g. of a scene since rebuilt): 409
        raise BusyError(
            f"since {since} is after the scene's revision {rev}: fetch the map again",
            slug="revision-ahead",
            revision=rev,
        )
    if since == rev:
        return TopoMapChanges(since=since, revision=rev)
    records = read_changes(bundle)
    first = records[0]["from_revision"] if records else rev
    if since < first:
        return TopoMapChanges(
            since=since,
            revision=rev,
            too_old=True,
            detail=f"the service keeps the map's changes from revision {first} on: fetch the "
            f"whole map (GET .../topomap) and follow its changes from revision {rev}",
        )
    return TopoMapChanges(
        since=since,
        revision=rev,
        changes=[
            ChangeRecordPublic.model_validate(r) for r in records if r["from_revision"] >= since
        ],
    )
