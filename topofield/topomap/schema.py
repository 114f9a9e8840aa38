"""The topometric map's data model: vertices, edges, the :class:`TopoMap` graph and its JSON.

Vertices and edges follow the paper (vertex: id, node_type, class, bounding_box, caption; edge:
id, edge_type, start_node, end_node, relationship, caption) and the supplement's JSON listings
(``bbox_center`` / ``bbox_extent``, ``position_relation``), plus what a running map needs:
the regions an entrance connects or an object belongs to, how often a vertex was observed, a
confidence, and for each edge which validator decided it and why.

Geometry is in the world frame, metres, z up; ``bbox_center`` is the centre of an axis-aligned
box and ``bbox_extent`` its full size along x, y, z (not half sizes).

The document on disk and on the wire::

    {"schema_version": 3, "vertices": [...], "edges": [...], "meta": {"revision": 0, ...}}

Version 3 added floors (issue 27): every vertex has the ``floor`` (storey index, 0 the lowest)
it stands on; a ``floor`` vertex per storey ("floor 1" from the bottom; its box the storey's
xy extent times its height band) with ``floor_region`` edges to its rooms; ``stairs``
vertices (connectors: the flight's box, ``floors`` the two storeys it joins) with
``stairs_floor`` edges to both storeys and ``stairs_region`` edges to the room it stands in or
opens into on each. Version 2 gave region vertices a ``name`` and the ``layout_id`` of their
room's polygon (a region vertex per room, not per room type). Version 1 and 2 documents still
load, as one storey: their vertices keep ``floor`` None ("no floors known") and the map has no
floor vertex; everything answers as before.

Edge endpoints are vertex ids (the supplement inlines the vertex JSON; ids keep a document
small and unambiguous). Parsing is strict: unknown keys, wrong types, non-finite numbers,
duplicate ids, dangling endpoints and edges whose endpoint types do not fit the edge type raise
:class:`TopoMapFormatError` naming the offending item.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Final, Literal, cast, get_args

import networkx as nx
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from topofield.errors import InputError

__all__ = [
    "EDGE_ENDPOINT_TYPES",
    "EDGE_TYPES",
    "NODE_TYPES",
    "READ_VERSIONS",
    "SCHEMA_VERSION",
    "Edge",
    "EdgeType",
    "MapMeta",
    "NodeType",
    "TopoMap",
    "TopoMapDocument",
    "TopoMapFormatError",
    "Validation",
    "Vertex",
]

SCHEMA_VERSION: Final = 3
"""Version of the JSON document written by :meth:`TopoMap.to_json`."""
READ_VERSIONS: Final = (1, 2, 3)
"""Versions :meth:`TopoMap.from_dict` reads (1: before region vertices had names; 2: before
floors)."""

NodeType = Literal["region", "object", "entrance", "floor", "stairs"]
EdgeType = Literal[
    "object_object",
    "object_region",
    "region_region",
    "region_entrance",
    "floor_region",
    "stairs_floor",
    "stairs_region",
]
NODE_TYPES: tuple[str, ...] = get_args(NodeType)
EDGE_TYPES: tuple[str, ...] = get_args(EdgeType)

EDGE_ENDPOINT_TYPES: dict[str, tuple[str, str]] = {
    "object_object": ("object", "object"),
    "object_region": ("object", "region"),
    "region_region": ("region", "region"),
    "region_entrance": ("region", "entrance"),
    "floor_region": ("floor", "region"),
    "stairs_floor": ("stairs", "floor"),
    "stairs_region": ("stairs", "region"),
}
"""Edge type -> (node type of ``start_node``, node type of ``end_node``)."""


class TopoMapFormatError(InputError):
    """A topometric map document is malformed (the message names the item and the problem)."""


Vec3 = tuple[float, float, float]


def _finite3(v: Vec3, what: str) -> Vec3:
    if not all(math.isfinite(x) for x in v):
        raise ValueError(f"{what} must be finite, got {list(v)}")
    return v


class Vertex(BaseModel):
    """One vertex of the map: a region, an object, an entrance, a floor or stairs."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    id: int = Field(ge=0)
    """Unique vertex id within the map."""
    node_type: NodeType
    """``region``, ``object``, ``entrance``, ``floor`` or ``stairs``."""
    class_name: str = Field(alias="class", min_length=1)
    """Class label: the region label ("kitchen"), the object class ("sink"), "entrance",
    "floor" or "stairs". Serialised as ``"class"``."""
    caption: str = ""
    """A sentence describing the vertex (template captions, or an LLM's)."""
    bbox_center: Vec3
    """Centre of the axis-aligned box, world frame, metres."""
    bbox_extent: Vec3
    """Full size of the box along world x, y, z, metres (>= 0)."""
    regions: list[int] = Field(default_factory=list)
    """Entrance: the ids of the two region vertices it connects. Object: the region vertex it
    belongs to (empty when no object-region edge survived validation). Region: empty."""
    observations: int = Field(default=0, ge=0)
    """Object: frames it was detected in. Region: free-space samples labelled with it.
    Entrance: boundary cells that form it."""
    confidence: float = Field(default=1.0, ge=0.0, le=1.0)
    """How sure the map is about this vertex, in [0, 1] (objects: mean detection score)."""
    name: str | None = Field(default=None, min_length=1)
    """Region: the room's name, unique in the map ("Office 2.14" from the layout, else
    "office 3" where several rooms share the label, else the label); None: unnamed (maps whose
    rooms came from the field's labels alone, version 1 documents). Floor: "floor 1" (the
    lowest storey) .. "floor N". Stairs: "stairs 1" .. in the map's order."""
    layout_id: int | None = Field(default=None, ge=0)
    """Region: the id of its room's polygon in the scene's region layout (``regions.json``);
    None: the vertex came from the field's labels, not from a layout."""
    floor: int | None = Field(default=None, ge=0)
    """The storey (index, 0 the lowest) the vertex stands on; a floor vertex: its own index;
    stairs: the lower storey they join. None: the map knows no floors (version 1 and 2
    documents, maps built before floors)."""
    floors: list[int] | None = None
    """Stairs: the two storeys they join, (lower, upper); None on every other vertex."""

    @property
    def display_name(self) -> str:
        """The name where the vertex has one, else its class."""
        return self.name or self.class_name

    @field_validator("bbox_center")
    @classmethod
    def _center_finite(cls, v: Vec3) -> Vec3:
        return _finite3(v, "bbox_center")

    @field_validator("bbox_extent")
    @classmethod
    def _extent_ok(cls, v: Vec3) -> Vec3:
        _finite3(v, "bbox_extent")
        if min(v) < 0:
            raise ValueError(f"bbox_extent must be >= 0, got {list(v)}")
        return v

    @property
    def bbox_min(self) -> np.ndarray:
        """(3,) lower box corner, metres."""
        return cast(np.ndarray, np.asarray(self.bbox_center) - 0.5 * np.asarray(self.bbox_extent))

    @property
    def bbox_max(self) -> np.ndarray:
        """(3,) upper box corner, metres."""
        return cast(np.ndarray, np.asarray(self.bbox_center) + 0.5 * np.asarray(self.bbox_extent))

    def set_box(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """Set the box from its (3,) corners (metres)."""
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        self.bbox_center = tuple(float(x) for x in (lo + hi) / 2)  # type: ignore[assignment]
        self.bbox_extent = tuple(float(x) for x in np.maximum(hi - lo, 0.0))  # type: ignore[assignment]

    def summary(self) -> dict[str, Any]:
        """The fields an LLM prompt needs (supplement A.7): id, type, class, box, caption."""
        return {
            "id": self.id,
            "node_type": self.node_type,
            "class": self.class_name,
            "bbox_center": [round(x, 3) for x in self.bbox_center],
            "bbox_extent": [round(x, 3) for x in self.bbox_extent],
            "caption": self.caption,
        }


class Validation(BaseModel):
    """Who decided that an edge exists, and why."""

    model_config = ConfigDict(extra="forbid")

    source: str
    """The deciding validator: ``"geometry"`` (not validated), ``"prior"``, ``"llm:<model>"``,
    or ``"prior (llm fallback: <why>)"`` when the LLM failed and the prior decided."""
    reason: str = ""
    """The validator's reason, in words."""
    fallback: str | None = None
    """Why a fallback validator was used (None when the first choice decided)."""


class Edge(BaseModel):
    """One edge of the map between two vertices (undirected in the graph; ``start_node`` and
    ``end_node`` keep the order of :data:`EDGE_ENDPOINT_TYPES`)."""

    model_config = ConfigDict(extra="forbid")

    id: int = Field(ge=0)
    """Unique edge id within the map."""
    edge_type: EdgeType
    """``object_object``, ``object_region``, ``region_region`` or ``region_entrance``."""
    start_node: int = Field(ge=0)
    """Vertex id of the first endpoint (the object of an object-region edge, the region of a
    region-entrance edge)."""
    end_node: int = Field(ge=0)
    """Vertex id of the second endpoint."""
    relationship: str
    """``"belong"``, ``"connected"``, ``"on"``, ``"next to"``, ``"near"``, ..."""
    position_relation: str = ""
    """Where a (start) lies relative to b (end), e.g. ``"b to the southeast of a"`` or
    ``"a in the center of b"`` (x = east, y = north)."""
    caption: str = ""
    """A sentence describing the edge."""
    validation: Validation = Field(default_factory=lambda: Validation(source="geometry"))
    """Which validator kept the edge and why."""


class MapMeta(BaseModel):
    """Map-level metadata; further keys are allowed (timings, config, scan name)."""

    model_config = ConfigDict(extra="allow")

    revision: int = Field(default=0, ge=0)
    """Bumped by every change after the map is built (updates, re-validation)."""
    region_labels: list[str] = Field(default_factory=list)
    """The region vocabulary the map was built with."""
    frames_seen: int = Field(default=0, ge=0)
    """Frames that went into the map (mapping + updates)."""


class TopoMapDocument(BaseModel):
    """The JSON document of a topometric map (``TopoMapDocument.model_json_schema()``)."""

    model_config = ConfigDict(extra="forbid", title="TopoFieldTopoMap")

    schema_version: Literal[3] = SCHEMA_VERSION
    """Version of this document layout."""
    vertices: list[Vertex]
    """All vertices, any order."""
    edges: list[Edge]
    """All edges, any order."""
    meta: MapMeta = Field(default_factory=MapMeta)
    """Revision, region vocabulary and other map-level information."""


def _describe_validation_error(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors()[:5]:
        loc = ".".join(str(x) for x in err["loc"])
        parts.append(f"{loc}: {err['msg']}")
    more = f" (+{exc.error_count() - 5} more)" if exc.error_count() > 5 else ""
    return "; ".join(parts) + more


class TopoMap:
    """The topometric map: a networkx graph whose nodes hold :class:`Vertex` objects (node
    attribute ``"vertex"``, node key = vertex id) and whose edges hold :class:`Edge` objects
    (edge attribute ``"edge"``). One edge per vertex pair.

    Use the typed accessors rather than the graph when you can; :attr:`graph` is there for
    networkx algorithms.
    """

    def __init__(self, meta: MapMeta | dict[str, Any] | None = None) -> None:
        self.graph: nx.Graph = nx.Graph()
        self.meta: MapMeta = meta if isinstance(meta, MapMeta) else MapMeta(**(meta or {}))
        self._next_vertex = 0
        self._next_edge = 0

    # --- building ------------------------------------------------------------------------
    def new_vertex_id(self) -> int:
        """An id no vertex uses yet."""
        vid = self._next_vertex
        self._next_vertex += 1
        return vid

    def new_edge_id(self) -> int:
        """An id no edge uses yet."""
        eid = self._next_edge
        self._next_edge += 1
        return eid

    def add_vertex(self, vertex: Vertex) -> Vertex:
        """Add ``vertex`` (its id must be unused)."""
        if vertex.id in self.graph:
            raise ValueError(f"vertex id {vertex.id} is already in the map")
        self.graph.add_node(vertex.id, vertex=vertex)
        self._next_vertex = max(self._next_vertex, vertex.id + 1)
        return vertex

    def add_edge(self, edge: Edge) -> Edge:
        """Add ``edge``; its endpoints must exist and fit its type; replaces an edge between the
        same two vertices."""
        self._check_edge(edge)
        self.graph.add_edge(edge.start_node, edge.end_node, edge=edge)
        self._next_edge = max(self._next_edge, edge.id + 1)
        return edge

    def remove_edge(self, u: int, v: int) -> None:
        self.graph.remove_edge(u, v)

    def remove_vertex(self, vertex_id: int) -> None:
        """Remove a vertex and its edges."""
        self.graph.remove_node(vertex_id)

    def _check_edge(self, edge: Edge) -> None:
        for end in (edge.start_node, edge.end_node):
            if end not in self.graph:
                raise ValueError(f"edge {edge.id}: vertex {end} is not in the map")
        if edge.start_node == edge.end_node:
            raise ValueError(f"edge {edge.id}: a vertex cannot connect to itself")
        want = EDGE_ENDPOINT_TYPES[edge.edge_type]
        got = (self.vertex(edge.start_node).node_type, self.vertex(edge.end_node).node_type)
        if got != want:
            raise ValueError(
                f"edge {edge.id} ({edge.edge_type}) must join {want[0]} -> {want[1]}, "
                f"got {got[0]} -> {got[1]}"
            )

    # --- access --------------------------------------------------------------------------
    def __len__(self) -> int:
        return cast(int, self.graph.number_of_nodes())  # networkx is untyped

    def __contains__(self, vertex_id: object) -> bool:
        return vertex_id in self.graph

    def vertex(self, vertex_id: int) -> Vertex:
        """The vertex with this id (KeyError when absent)."""
        try:
            return cast(Vertex, self.graph.nodes[vertex_id]["vertex"])
        except KeyError:
            raise KeyError(f"no vertex {vertex_id} in the map") from None

    @property
    def vertices(self) -> dict[int, Vertex]:
        """Vertex id -> vertex, in id order."""
        return {n: self.graph.nodes[n]["vertex"] for n in sorted(self.graph.nodes)}

    @property
    def edges(self) -> list[Edge]:
        """All edges in id order."""
        return sorted((d["edge"] for _, _, d in self.graph.edges(data=True)), key=lambda e: e.id)

    def edge_between(self, u: int, v: int) -> Edge | None:
        """The edge joining ``u`` and ``v``, if any."""
        data = self.graph.get_edge_data(u, v)
        return data["edge"] if data else None

    def iter_vertices(self, node_type: str | None = None) -> Iterator[Vertex]:
        for vid in sorted(self.graph.nodes):
            v = self.graph.nodes[vid]["vertex"]
            if node_type is None or v.node_type == node_type:
                yield v

    def regions(self) -> list[Vertex]:
        """Region vertices in id order."""
        return list(self.iter_vertices("region"))

    def objects(self) -> list[Vertex]:
        """Object vertices in id order."""
        return list(self.iter_vertices("object"))

    def entrances(self) -> list[Vertex]:
        """Entrance vertices in id order."""
        return list(self.iter_vertices("entrance"))

    def floor_vertices(self) -> list[Vertex]:
        """Floor vertices, bottom up (by ``floor``; empty in a map without floors)."""
        return sorted(self.iter_vertices("floor"), key=lambda v: (v.floor or 0, v.id))

    def stairs(self) -> list[Vertex]:
        """Stairs vertices in id order."""
        return list(self.iter_vertices("stairs"))

    @property
    def floor_count(self) -> int:
        """Storeys the map knows: its floor vertices, at least 1."""
        return max(1, len(self.floor_vertices()))

    def floor_of_vertex(self, vertex_id: int) -> int:
        """The storey of a vertex: its ``floor``, 0 where the map knows no floors."""
        f = self.vertex(vertex_id).floor
        return 0 if f is None else f

    def regions_on_floor(self, floor: int) -> list[Vertex]:
        """Region vertices on storey ``floor`` in id order (every region where the map knows no
        floors and ``floor`` is 0)."""
        return [r for r in self.regions() if (r.floor or 0) == floor]

    def edges_of_type(self, edge_type: str) -> list[Edge]:
        """Edges of one type in id order."""
        return [e for e in self.edges if e.edge_type == edge_type]

    def neighbors(self, vertex_id: int, edge_type: str | None = None) -> list[int]:
        """Vertex ids joined to ``vertex_id`` (optionally only through edges of ``edge_type``)."""
        out = []
        for n in self.graph.neighbors(vertex_id):
            if edge_type is None or self.graph.edges[vertex_id, n]["edge"].edge_type == edge_type:
                out.append(n)
        return sorted(out)

    def region_of_object(self, object_id: int) -> Vertex | None:
        """The region vertex an object's object-region edge points to, if any."""
        for n in self.neighbors(object_id, "object_region"):
            return self.vertex(n)
        return None

    def objects_in_region(self, region_id: int) -> list[Vertex]:
        """Object vertices with an object-region edge to ``region_id``."""
        return [self.vertex(n) for n in self.neighbors(region_id, "object_region")]

    def counts(self) -> dict[str, int]:
        """Number of vertices per node type and of edges per edge type (and totals)."""
        out: dict[str, int] = {t: 0 for t in (*NODE_TYPES, *EDGE_TYPES)}
        for v in self.iter_vertices():
            out[v.node_type] += 1
        for e in self.edges:
            out[e.edge_type] += 1
        out["vertices"] = self.graph.number_of_nodes()
        out["edges"] = self.graph.number_of_edges()
        return out

    def bump_revision(self) -> int:
        """Increase ``meta.revision`` by one and return it."""
        self.meta.revision += 1
        return self.meta.revision

    # --- documents -----------------------------------------------------------------------
    def to_document(self) -> TopoMapDocument:
        return TopoMapDocument(
            vertices=list(self.vertices.values()), edges=self.edges, meta=self.meta
        )

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready document (``"class"`` keys, ``schema_version`` 3)."""
        return self.to_document().model_dump(mode="json", by_alias=True)

    def to_json(self, indent: int | None = 1) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_document(cls, doc: TopoMapDocument) -> TopoMap:
        tm = cls(meta=doc.meta)
        for i, v in enumerate(doc.vertices):
            if v.id in tm.graph:
                raise TopoMapFormatError(f"vertices[{i}]: duplicate vertex id {v.id}")
            tm.add_vertex(v)
        seen_edges: set[int] = set()
        for i, e in enumerate(doc.edges):
            if e.id in seen_edges:
                raise TopoMapFormatError(f"edges[{i}]: duplicate edge id {e.id}")
            seen_edges.add(e.id)
            if tm.graph.has_edge(e.start_node, e.end_node):
                raise TopoMapFormatError(
                    f"edges[{i}]: a second edge between vertices {e.start_node} and {e.end_node}"
                )
            try:
                tm.add_edge(e)
            except ValueError as exc:
                raise TopoMapFormatError(f"edges[{i}]: {exc}") from exc
        for v in doc.vertices:
            for r in v.regions:
                if r not in tm.graph or tm.vertex(r).node_type != "region":
                    raise TopoMapFormatError(
                        f"vertex {v.id}: regions lists {r}, which is not a region vertex"
                    )
            if v.node_type == "entrance" and len(v.regions) not in (0, 2):
                raise TopoMapFormatError(
                    f"vertex {v.id}: an entrance connects two regions, got {v.regions}"
                )
            if v.floors is not None and (v.node_type != "stairs" or len(v.floors) != 2):
                raise TopoMapFormatError(
                    f"vertex {v.id}: floors lists the two storeys stairs join, got {v.floors} "
                    f"on a {v.node_type} vertex"
                )
            if v.floors is not None and (min(v.floors) < 0 or v.floors[0] == v.floors[1]):
                raise TopoMapFormatError(
                    f"vertex {v.id}: stairs join two different storeys >= 0, got {v.floors}"
                )
        return tm

    @classmethod
    def from_dict(cls, data: Any) -> TopoMap:
        """Parse a document (strict); raises :class:`TopoMapFormatError`."""
        if not isinstance(data, dict):
            raise TopoMapFormatError(
                f"a topomap document is a JSON object, got {type(data).__name__}"
            )
        version = data.get("schema_version")
        if version not in READ_VERSIONS or isinstance(version, bool):
            raise TopoMapFormatError(
                f"unsupported schema_version {version!r}; this library reads versions "
                f"{', '.join(map(str, READ_VERSIONS))}"
            )
        if version != SCHEMA_VERSION:
            data = {**data, "schema_version": SCHEMA_VERSION}
        try:
            doc = TopoMapDocument.model_validate(data)
        except ValidationError as exc:
            raise TopoMapFormatError(
                f"invalid topomap document: {_describe_validation_error(exc)}"
            ) from exc
        return cls.from_document(doc)

    @classmethod
    def from_json(cls, text: str | bytes) -> TopoMap:
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise TopoMapFormatError(f"topomap document is not valid JSON: {exc}") from exc
        return cls.from_dict(data)

    def save(self, path: str | Path) -> None:
        """Write the JSON document atomically."""
        from topofield.atomic_files import atomic_write_text

        atomic_write_text(Path(path), self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> TopoMap:
        path = Path(path)
        if not path.is_file():
            raise TopoMapFormatError(f"{path}: topomap file not found")
        try:
            return cls.from_json(path.read_bytes())
        except TopoMapFormatError as exc:
            raise TopoMapFormatError(f"{path}: {exc}") from exc

    @staticmethod
    def json_schema() -> dict[str, Any]:
        """JSON Schema of the document (what ``openapi/topomap.schema.json`` holds)."""
        return TopoMapDocument.model_json_schema(by_alias=True)

    # --- networkx node-link ---------------------------------------------------------------
    def to_node_link(self) -> dict[str, Any]:
        """networkx node-link data (``nx.node_link_data``) with the vertex / edge fields flat
        on each node / link, for graph tools."""
        g = nx.Graph()
        g.graph.update(
            {"schema_version": SCHEMA_VERSION, "meta": self.meta.model_dump(mode="json")}
        )
        for vid, v in self.vertices.items():
            g.add_node(vid, **v.model_dump(mode="json", by_alias=True, exclude={"id"}))
        for e in self.edges:
            d = e.model_dump(mode="json")
            g.add_edge(e.start_node, e.end_node, **d)
        return cast(dict[str, Any], nx.node_link_data(g, edges="links"))

    @classmethod
    def from_node_link(cls, data: dict[str, Any]) -> TopoMap:
        """Inverse of :meth:`to_node_link` (strict, like :meth:`from_dict`)."""
        try:
            g = nx.node_link_graph(data, edges="links")
        except (KeyError, TypeError, ValueError, nx.NetworkXError) as exc:
            raise TopoMapFormatError(f"not networkx node-link data: {exc}") from exc
        vertices = [{"id": n, **attrs} for n, attrs in g.nodes(data=True)]
        edges = [dict(attrs) for _, _, attrs in g.edges(data=True)]
        return cls.from_dict(
            {
                "schema_version": g.graph.get("schema_version"),
                "vertices": vertices,
                "edges": edges,
                "meta": g.graph.get("meta", {}),
            }
        )

    def __repr__(self) -> str:
        c = self.counts()
        return (
            f"TopoMap({c['region']} regions, {c['object']} objects, {c['entrance']} entrances, "
            f"{c['edges']} edges, revision {self.meta.revision})"
        )
