"""The topometric map on the wire: the document (``GET .../topomap``), the graph queries on it,
its change records and :func:`apply_changes`, which replays them.

The document is the core's (``topofield.topomap.schema.TopoMapDocument``, whose JSON Schema is
``openapi/topomap.schema.json``), read the way a response is read: the same fields, types,
defaults and required keys (``tests/clients/test_document_model.py`` compares the two JSON
Schemas), with unknown keys ignored and the bounds left to the writer. Nothing here imports
torch, numpy or the core library; :func:`apply_changes` works on plain JSON, so the core's
change records (``topofield.topomap.changes.diff_maps``) replay with it too.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from topofield_client.wire import (
    MAX_COORD,
    WORDS_PATTERN,
    OutModel,
    Point,
    WireModel,
)

__all__ = [
    "CURSOR_PATTERN",
    "MAX_NEIGHBOR_DEPTH",
    "ChangeRecordPublic",
    "EdgeChanges",
    "EdgePage",
    "EdgePublic",
    "EdgeQuery",
    "EdgeTypeName",
    "GraphSearch",
    "GraphSearchResult",
    "MapMetaPublic",
    "NeighborVertex",
    "NeighborsQuery",
    "NeighborsResult",
    "NodeTypeName",
    "RegionContentsPublic",
    "SearchHitPublic",
    "TopoMapChanges",
    "TopoMapNodeLink",
    "TopoMapPublic",
    "ValidationPublic",
    "VertexChanges",
    "VertexHitPublic",
    "VertexPage",
    "VertexPublic",
    "VertexQuery",
    "apply_changes",
]

# --- the document (GET .../topomap) ----------------------------------------------------------
NodeTypeName = Literal["region", "object", "entrance", "floor", "stairs"]
EdgeTypeName = Literal[
    "object_object",
    "object_region",
    "region_region",
    "region_entrance",
    "floor_region",
    "stairs_floor",
    "stairs_region",
]


class VertexPublic(OutModel):
    """A region, object, entrance, floor or stairs vertex."""

    id: int
    node_type: NodeTypeName
    class_name: str = Field(alias="class")
    caption: str = ""
    bbox_center: list[float]
    bbox_extent: list[float]
    """Full box size along x, y, z, metres."""
    regions: list[int] = Field(default_factory=list)
    observations: int = 0
    confidence: float = 1.0
    name: str | None = None
    """Region: the room's name, unique in the map ("Office 2.14", "office 3")."""
    layout_id: int | None = None
    """Region: the id of its room's polygon in the scene's ``regions.json``."""
    floor: int | None = None
    """The storey the vertex stands on (0 the lowest; None: the map knows no floors)."""
    floors: list[int] | None = None
    """Stairs: the two storeys they join (lower, upper)."""


class ValidationPublic(OutModel):
    """Which validator kept an edge, and why."""

    source: str
    reason: str = ""
    fallback: str | None = None


class EdgePublic(OutModel):
    """An edge between two vertices."""

    id: int
    edge_type: EdgeTypeName
    start_node: int
    end_node: int
    relationship: str
    position_relation: str = ""
    caption: str = ""
    validation: ValidationPublic | None = None


class MapMetaPublic(BaseModel):
    """Map metadata (revision, region vocabulary, frames seen, more keys allowed)."""

    model_config = ConfigDict(extra="allow")

    revision: int = 0
    region_labels: list[str] = Field(default_factory=list)
    frames_seen: int = 0


class TopoMapPublic(OutModel):
    """The topometric map document (schema version 3; 2 reads the same without floors, 1
    without room names either)."""

    schema_version: int = 3
    vertices: list[VertexPublic]
    edges: list[EdgePublic]
    meta: MapMetaPublic = Field(default_factory=MapMetaPublic)

    def vertex(self, vertex_id: int) -> VertexPublic:
        """The vertex with this id (KeyError when absent)."""
        for v in self.vertices:
            if v.id == vertex_id:
                return v
        raise KeyError(f"no vertex {vertex_id} in the map")


class TopoMapNodeLink(OutModel):
    """The topometric map as networkx node-link data (``format=node-link``): vertex fields
    flat on each node, edge fields flat on each link, ``graph`` holding the schema version and
    the map's meta."""

    directed: bool
    multigraph: bool
    graph: dict[str, Any]
    nodes: list[dict[str, Any]]
    links: list[dict[str, Any]]


# --- graph retrieval (issue 18) -------------------------------------------------------------
# Revisions here are the scene's bundle revision (``revision`` of every answer), which every
# write of the map bumps.


def _xyz(v: Any) -> Any:
    """``near`` as ``"x,y,z"`` (a query string) or a list of 3 numbers."""
    if isinstance(v, str):
        v = [v]
    if isinstance(v, list) and all(isinstance(x, str) for x in v):
        parts = [p for x in v for p in x.split(",")]
        try:
            return [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"near must be x,y,z numbers, got {','.join(v)!r}") from None
    return v


_Xyz = Annotated[
    list[Annotated[float, Field(ge=-MAX_COORD, le=MAX_COORD)]], Field(min_length=3, max_length=3)
]
Near = Annotated[_Xyz | None, BeforeValidator(_xyz)]


CURSOR_PATTERN = r"^[A-Za-z0-9_-]+$"
"""Cursors are unpadded base64url (RFC 4648 §5)."""


class VertexQuery(WireModel):
    """Filters of ``GET .../topomap/vertices`` (every given filter must hold)."""

    node_type: NodeTypeName | None = None
    class_name: str | None = Field(None, alias="class", min_length=1, max_length=200)
    """The class: equal (case-insensitive) with ``class_match=exact``, or with a sentence
    similarity of at least ``class_similarity`` with ``similar``."""
    class_match: Literal["exact", "similar"] = "exact"
    class_similarity: float = Field(0.6, ge=-1.0, le=1.0)
    region: int | str | None = None
    """A region vertex id or a region name: the objects and entrances of that region."""
    near: Near = None
    """(x, y, z), metres (``near=x,y,z`` in a query string): nearest first (distance to the
    vertex box)."""
    radius: float | None = Field(
        None, ge=0.0, le=MAX_COORD, description="Only with `near` (422 without it): within "
        "this distance of it, metres.",
    )  # fmt: skip
    k: int | None = Field(
        None, ge=1, le=1000, description="Only with `near` (422 without it): the k nearest."
    )
    min_confidence: float | None = Field(None, ge=0.0, le=1.0)
    floor: int | None = Field(None, ge=0, le=1000)
    """Only vertices on this storey (0 the lowest; stairs: either storey they join)."""
    limit: int = Field(100, ge=1, le=1000)
    cursor: str | None = Field(None, max_length=400, pattern=CURSOR_PATTERN)
    """``next_cursor`` of the previous page (bound to its revision and filters): one the
    service did not issue is 404, one of an older revision or of other filters 409."""


class VertexHitPublic(VertexPublic):
    """A vertex of a filtered list."""

    distance: float | None = None
    """Distance from ``near`` to its box, metres (with ``near``)."""
    similarity: float | None = None
    """Class similarity (with ``class_match=similar``)."""


class VertexPage(OutModel):
    """A page of vertices."""

    vertices: list[VertexHitPublic]
    next_cursor: str | None = None
    """Pass it as ``cursor`` for the next page (None: the last page)."""
    total: int
    """Vertices in the whole list."""
    revision: int
    """The revision the list is of (every page of one listing: the same)."""


class EdgeQuery(WireModel):
    """Filters of ``GET .../topomap/edges``."""

    edge_type: EdgeTypeName | None = None
    start: int | None = Field(None, ge=0)
    end: int | None = Field(None, ge=0)
    vertex: int | None = Field(None, ge=0)
    """Either endpoint."""
    relationship: str | None = Field(None, min_length=1, max_length=200)
    limit: int = Field(100, ge=1, le=1000)
    cursor: str | None = Field(None, max_length=400, pattern=CURSOR_PATTERN)
    """As the vertices' ``cursor`` (404 / 409 when it does not continue this listing)."""


class EdgePage(OutModel):
    """A page of edges."""

    edges: list[EdgePublic]
    next_cursor: str | None = None
    total: int
    revision: int


MAX_NEIGHBOR_DEPTH = 5
"""The most hops a neighbourhood query may ask for (``topofield.topomap.retrieval.MAX_DEPTH``)."""


class NeighborsQuery(WireModel):
    """``GET .../topomap/vertices/{vid}/neighbors``."""

    depth: int = Field(1, ge=0, le=MAX_NEIGHBOR_DEPTH)
    """Hops, at most 5 (the service's limit)."""
    edge_type: list[EdgeTypeName] | None = None
    """Only through edges of these types."""


class NeighborVertex(VertexPublic):
    """A vertex of a neighbourhood."""

    hops: int
    """Edges from the centre (the centre: 0)."""


class NeighborsResult(OutModel):
    """The subgraph within ``depth`` hops of a vertex (``networkx.ego_graph``)."""

    center: int
    depth: int
    vertices: list[NeighborVertex]
    edges: list[EdgePublic]
    revision: int


class RegionContentsPublic(OutModel):
    """A region with its objects, entrances and adjacent regions, and the edges among them."""

    region: VertexPublic
    objects: list[VertexPublic]
    entrances: list[VertexPublic]
    adjacent: list[VertexPublic]
    edges: list[EdgePublic]
    revision: int


class GraphSearch(WireModel):
    """``POST .../topomap/search``: vertices ranked for a text."""

    text: str = Field(
        min_length=1, max_length=1000, pattern=WORDS_PATTERN, examples=["chair in the kitchen"]
    )
    """Words (not blank)."""
    node_type: NodeTypeName | None = None
    near: Point | None = None
    """(x, y, z): breaks ties between equally good matches by distance, metres."""
    limit: int = Field(10, ge=1, le=1000)


class SearchHitPublic(VertexPublic):
    """A vertex found by a text search."""

    score: float
    """Cosine similarity of the text with the vertex's text (1.0: a region named exactly)."""
    matched: bool
    """Whether the text names this vertex (the planner's goal matching), not only resembles it."""
    distance: float | None = None
    field: float | None = None
    """For a named object among several: how well the field's text localization backs it, 0-1
    (1: its best cluster of matching points inside the object's box, 1/e at 0.5 m); ``score``
    includes a quarter of it."""


class GraphSearchResult(OutModel):
    """Ranked vertices: those the text names first, then the others by similarity."""

    text: str
    hits: list[SearchHitPublic]
    kind: Literal["region", "object"] | None = None
    """What the text names (None: nothing; ``unresolved`` says why)."""
    region_named: str | None = None
    unresolved: str | None = None
    revision: int


class VertexChanges(OutModel):
    added: list[VertexPublic] = Field(default_factory=list)
    changed: list[VertexPublic] = Field(default_factory=list)
    """Whole vertices, as they are now."""
    removed: list[int] = Field(default_factory=list)


class EdgeChanges(OutModel):
    added: list[EdgePublic] = Field(default_factory=list)
    changed: list[EdgePublic] = Field(default_factory=list)
    removed: list[int] = Field(default_factory=list)


class ChangeRecordPublic(OutModel):
    """What one write of the map changed (revision ``from_revision`` -> ``to_revision``)."""

    from_revision: int
    to_revision: int
    vertices: VertexChanges
    edges: EdgeChanges
    meta: MapMetaPublic
    """The map's whole ``meta`` after the change."""


class TopoMapChanges(OutModel):
    """``GET .../topomap/changes?since=REV``: the records from ``since`` to ``revision``."""

    since: int
    revision: int
    too_old: bool = False
    """The service no longer keeps records that far back: fetch the whole map."""
    detail: str | None = None
    changes: list[ChangeRecordPublic] = Field(default_factory=list)


def apply_changes(
    doc: Mapping[str, Any], changes: Iterable[ChangeRecordPublic | Mapping[str, Any]]
) -> dict[str, Any]:
    """Replay change records, in order, onto a map document (``GET .../topomap`` JSON, or the
    core's ``TopoMap.to_dict()``); returns the new document (``doc`` is left as it was).

    ``changes``: :class:`ChangeRecordPublic` models (``GET .../topomap/changes``) or their
    plain JSON (the core's ``ChangeRecord.to_dict()``). Vertices and edges are replaced whole
    by id, removed ones dropped, and ``meta`` becomes the last record's. Raises ``ValueError``
    when the records do not follow each other (each ``from_revision`` the previous
    ``to_revision``)."""
    vertices = {int(v["id"]): v for v in doc["vertices"]}
    edges = {int(e["id"]): e for e in doc["edges"]}
    meta = dict(doc.get("meta", {}))
    last: int | None = None
    for change in changes:
        c = change.model_dump(mode="json") if isinstance(change, BaseModel) else change
        if last is not None and c["from_revision"] != last:
            raise ValueError(
                f"change records do not follow each other: {last} then {c['from_revision']}"
            )
        last = c["to_revision"]
        for i in c["edges"]["removed"]:
            edges.pop(int(i), None)
        for i in c["vertices"]["removed"]:
            vertices.pop(int(i), None)
        for v in (*c["vertices"]["added"], *c["vertices"]["changed"]):
            vertices[int(v["id"])] = v
        for e in (*c["edges"]["added"], *c["edges"]["changed"]):
            edges[int(e["id"])] = e
        meta = dict(c["meta"])
    return {
        **{k: v for k, v in doc.items() if k not in ("vertices", "edges", "meta")},
        "vertices": [vertices[i] for i in sorted(vertices)],
        "edges": [edges[i] for i in sorted(edges)],
        "meta": meta,
    }
