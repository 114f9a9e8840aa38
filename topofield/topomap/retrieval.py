"""Questions to the topometric map: filtered vertex and edge lists, neighbourhoods, a region's
contents, text search (the change records that keep a copy of the map in sync are in
:mod:`topofield.topomap.changes`).

Everything here reads a :class:`~topofield.topomap.schema.TopoMap` and never changes it; the
service's REST routes, its zenoh queryables and its MCP tools all call these functions.

- :func:`find_vertices`: filters ``node_type``, ``class`` (exact, or sentence similarity above a
  threshold), ``region`` (vertex id or name), ``near`` + ``radius`` / ``k`` (metric distance from
  a point to the vertex box, nearest first), ``min_confidence``; a stable order (id, or
  distance then id with ``near``).
- :func:`paginate` cuts any such list into pages with an opaque cursor bound to the revision
  it was issued at (and to the filters): a cursor from another revision or another query is
  refused, so a caller that pages through one revision sees each item exactly once.
- :func:`neighborhood`: the subgraph within ``depth`` hops (what ``networkx.ego_graph`` gives,
  optionally through edges of some types only).
- :func:`region_contents`: a region with its objects, entrances and adjacent regions.
- :func:`resolve_text` / :func:`search`: a text matched to vertices. ``resolve_text`` is the
  planner's goal matching ("<object> in the <region>": a region named in the text constrains the
  objects); ``search`` ranks what it resolves first, then every other vertex by similarity.
  A text may name a storey ("kitchen on the first floor", "floor 2", "upstairs":
  :mod:`topofield.topomap.storeys`): only what stands on it answers (``region=`` filters too).

World frame: metres, z up. Bad input raises :class:`~topofield.errors.InputError` naming what is
wrong; a text that matches nothing raises :class:`~topofield.errors.PlanningError`
(``reason="unknown_target"``).
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, TypeVar

import networkx as nx
import numpy as np
from numpy.typing import ArrayLike

from topofield.errors import InputError, PlanningError
from topofield.topomap.schema import EDGE_TYPES, NODE_TYPES, Edge, TopoMap, Vertex
from topofield.topomap.storeys import floor_name, named_floor

__all__ = [
    "FIELD_SCALE",
    "FIELD_WEIGHT",
    "MAX_DEPTH",
    "MAX_LIMIT",
    "STOP_WORDS",
    "Embed",
    "FieldCluster",
    "Locate",
    "Neighborhood",
    "Page",
    "RegionContents",
    "SearchHit",
    "TextResolution",
    "VertexFilter",
    "VertexHit",
    "box_distance3",
    "field_support",
    "find_edges",
    "find_vertices",
    "neighborhood",
    "object_text",
    "paginate",
    "region_contents",
    "resolve_region",
    "resolve_text",
    "search",
]

MAX_DEPTH = 5
"""Deepest neighbourhood :func:`neighborhood` answers (hops)."""
MAX_LIMIT = 1000
"""Most items on one page."""

Embed = Callable[[Sequence[str]], np.ndarray]
"""Texts -> (N, D) L2-normalised float32 embeddings (a sentence encoder)."""


class FieldCluster(Protocol):
    """A cluster of the field's text localization
    (:class:`~topofield.query.localize.Cluster`): where the points matching a text are."""

    @property
    def center(self) -> ArrayLike:
        """(3,) mean position, metres."""

    @property
    def weight(self) -> float:
        """Ranking weight (larger: more, and better matching, points)."""


Locate = Callable[[str], Sequence[FieldCluster]]
"""Text -> the clusters of the field's text localization (``scene.query.localize_text``)."""

FIELD_WEIGHT = 0.25
"""How much the field's localization adds to a candidate object's text similarity (at full
support: the best cluster inside its box)."""
FIELD_SCALE = 0.5
"""Distance from a cluster to an object's box at which its support falls to 1/e, metres."""

STOP_WORDS = frozenset(
    {
        "the",
        "a",
        "an",
        "in",
        "at",
        "of",
        "to",
        "go",
        "near",
        "inside",
        "into",
        "on",
        "find",
        "me",
        "please",
        "room",
    }
)
"""Words a goal text may carry that name neither a region nor an object."""

T = TypeVar("T")


# --- geometry -------------------------------------------------------------------------------
def box_distance3(point: Sequence[float] | np.ndarray, vertices: Sequence[Vertex]) -> np.ndarray:
    """(N,) Euclidean distance (metres) from ``point`` (x, y, z) to each vertex's box (0 inside)."""
    if not vertices:
        return np.zeros(0)
    p = np.asarray(point, dtype=np.float64).reshape(1, 3)
    lo = np.array([v.bbox_min for v in vertices], dtype=np.float64)  # (N, 3)
    hi = np.array([v.bbox_max for v in vertices], dtype=np.float64)  # (N, 3)
    gap = np.maximum(0.0, np.maximum(lo - p, p - hi))
    out: np.ndarray = np.linalg.norm(gap, axis=1)
    return out


# --- vertex filters -------------------------------------------------------------------------
@dataclass
class VertexFilter:
    """Which vertices :func:`find_vertices` returns (every given filter must hold)."""

    node_type: str | None = None
    """``region``, ``object``, ``entrance``, ``floor`` or ``stairs``."""
    class_name: str | None = None
    """The class, compared case-insensitively (``class_match="exact"``) or by sentence
    similarity (``"similar"``)."""
    class_match: Literal["exact", "similar"] = "exact"
    """How ``class_name`` is compared."""
    class_similarity: float = 0.6
    """With ``class_match="similar"``: the least cosine similarity of the class embeddings."""
    region: int | str | None = None
    """A region vertex id, or a region name (every region of that name): objects and entrances
    that belong to / open onto it."""
    near: tuple[float, float, float] | None = None
    """A point (x, y, z), metres: results nearest first (distance to the vertex box)."""
    radius: float | None = None
    """With ``near``: only vertices whose box is within this distance, metres."""
    k: int | None = None
    """With ``near``: only the ``k`` nearest (after the other filters)."""
    min_confidence: float | None = None
    """Only vertices at least this confident."""
    floor: int | None = None
    """Only vertices on this storey (0 the lowest; stairs: either storey they join; in a map
    without floors every vertex is on storey 0)."""

    def check(self) -> None:
        """Raise :class:`InputError` on a filter that cannot be answered."""
        if self.node_type is not None and self.node_type not in NODE_TYPES:
            raise InputError(
                f"unknown node_type {self.node_type!r}: one of {', '.join(NODE_TYPES)}"
            )
        if self.class_match not in ("exact", "similar"):
            raise InputError(f"class_match must be 'exact' or 'similar', got {self.class_match!r}")
        if self.class_name is not None and not self.class_name.strip():
            raise InputError("class must not be empty")
        if not -1.0 <= self.class_similarity <= 1.0:
            raise InputError(f"class_similarity must be in [-1, 1], got {self.class_similarity}")
        if (self.radius is not None or self.k is not None) and self.near is None:
            raise InputError("radius and k need near=x,y,z")
        if self.near is not None and (len(self.near) != 3 or not np.all(np.isfinite(self.near))):
            raise InputError(f"near must be 3 finite numbers x,y,z, got {self.near!r}")
        if self.radius is not None and not (np.isfinite(self.radius) and self.radius >= 0):
            raise InputError(f"radius must be a finite number >= 0, got {self.radius}")
        if self.k is not None and self.k < 1:
            raise InputError(f"k must be >= 1, got {self.k}")
        if self.min_confidence is not None and not 0.0 <= self.min_confidence <= 1.0:
            raise InputError(f"min_confidence must be in [0, 1], got {self.min_confidence}")
        if self.floor is not None and (isinstance(self.floor, bool) or self.floor < 0):
            raise InputError(f"floor must be a storey index >= 0, got {self.floor!r}")

    def key(self) -> str:
        """A short fingerprint of the filters (cursors are bound to it)."""
        return _fingerprint(
            [
                self.node_type,
                self.class_name,
                self.class_match,
                self.class_similarity,
                self.region,
                self.near,
                self.radius,
                self.k,
                self.min_confidence,
                *([] if self.floor is None else [self.floor]),
            ]
        )


@dataclass
class VertexHit:
    """A vertex that passed the filters."""

    vertex: Vertex
    distance: float | None = None
    """Distance from ``near`` to its box, metres (None without ``near``)."""
    similarity: float | None = None
    """Class similarity (with ``class_match="similar"``)."""


def resolve_region(topomap: TopoMap, region: int | str) -> list[int]:
    """Region vertex ids named by ``region``: a region vertex id, a room's name ("office 3",
    "Office 2.14": that room) or a region type ("office": every such room), exact and
    case-insensitive, optionally on a storey ("kitchen on floor 2": the kitchens on it).
    Raises :class:`InputError` when it names no region."""
    if isinstance(region, int) and not isinstance(region, bool):
        if region not in topomap:
            raise InputError(f"region {region}: no vertex {region} in the map")
        v = topomap.vertex(region)
        if v.node_type != "region":
            raise InputError(f"region {region}: vertex {region} is a {v.node_type}, not a region")
        return [region]
    phrase = named_floor(str(region), topomap.floor_count)
    name = " ".join(phrase.rest.split()).lower()
    regions = topomap.regions()
    if phrase.floor is not None:  # "kitchen on floor 2": the kitchens on that storey
        regions = [r for r in regions if (r.floor or 0) == phrase.floor]
    ids = [r.id for r in regions if r.name is not None and r.name.lower() == name]
    if not ids:
        ids = [r.id for r in regions if r.class_name.lower() == name]
    if not ids:
        known = sorted(
            {r.class_name for r in regions} | {r.name for r in regions if r.name is not None}
        )
        where = "" if phrase.floor is None else f" on {floor_name(phrase.floor)}"
        raise InputError(
            f"region {region!r} matches no region of the map{where} (it has: "
            f"{', '.join(known) or 'none'})"
        )
    return ids


def find_vertices(
    topomap: TopoMap, flt: VertexFilter, embed: Embed | None = None
) -> list[VertexHit]:
    """The vertices passing ``flt``, in id order (with ``near``: nearest first, then id).

    ``embed`` is needed for ``class_match="similar"`` only."""
    flt.check()
    verts = list(topomap.iter_vertices(flt.node_type))
    if flt.region is not None:
        regions = set(resolve_region(topomap, flt.region))
        verts = [v for v in verts if regions.intersection(v.regions)]
    if flt.min_confidence is not None:
        verts = [v for v in verts if v.confidence >= flt.min_confidence]
    if flt.floor is not None:
        verts = [v for v in verts if flt.floor in (v.floors or [v.floor or 0])]
    sims: dict[int, float] = {}
    if flt.class_name is not None:
        want = flt.class_name.strip().lower()
        if flt.class_match == "exact":
            verts = [v for v in verts if v.class_name.lower() == want]
        else:
            if embed is None:
                raise InputError("class_match='similar' needs a text encoder")
            classes = sorted({v.class_name.lower() for v in verts})
            if classes:
                s = (embed([want]) @ embed(classes).T)[0]
                sim_of = {c: float(x) for c, x in zip(classes, s, strict=True)}
                verts = [v for v in verts if sim_of[v.class_name.lower()] >= flt.class_similarity]
                sims = {v.id: sim_of[v.class_name.lower()] for v in verts}
    hits = [VertexHit(v, None, sims.get(v.id)) for v in verts]
    if flt.near is not None:
        dist = box_distance3(flt.near, verts)
        for h, d in zip(hits, dist.tolist(), strict=True):
            h.distance = float(d)
        hits.sort(key=lambda h: (h.distance, h.vertex.id))
        if flt.radius is not None:
            hits = [h for h in hits if h.distance is not None and h.distance <= flt.radius]
        if flt.k is not None:
            hits = hits[: flt.k]
    return hits


def find_edges(
    topomap: TopoMap,
    edge_type: str | None = None,
    start: int | None = None,
    end: int | None = None,
    relationship: str | None = None,
    vertex: int | None = None,
) -> list[Edge]:
    """Edges in id order with the given type, start / end vertex, relationship (exact,
    case-insensitive) and / or either endpoint ``vertex``."""
    if edge_type is not None and edge_type not in EDGE_TYPES:
        raise InputError(f"unknown edge_type {edge_type!r}: one of {', '.join(EDGE_TYPES)}")
    rel = relationship.strip().lower() if relationship is not None else None
    out = []
    for e in topomap.edges:
        if edge_type is not None and e.edge_type != edge_type:
            continue
        if start is not None and e.start_node != start:
            continue
        if end is not None and e.end_node != end:
            continue
        if vertex is not None and vertex not in (e.start_node, e.end_node):
            continue
        if rel is not None and e.relationship.lower() != rel:
            continue
        out.append(e)
    return out


# --- pagination -----------------------------------------------------------------------------
@dataclass
class Page:
    """One page of a list."""

    items: list[Any]
    next_cursor: str | None
    """Pass it back for the next page (None: this was the last)."""
    total: int
    """Items in the whole list."""
    revision: int
    """The revision the list was taken from (every page of one listing has the same)."""


def _fingerprint(parts: object) -> str:
    raw = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(raw).hexdigest()[:16]


def encode_cursor(revision: int, offset: int, key: str) -> str:
    raw = json.dumps({"r": revision, "o": offset, "q": key}, separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def decode_cursor(cursor: str) -> tuple[int, int, str]:
    """(revision, offset, query key) of a cursor; :class:`InputError` when it is not one."""
    try:
        raw = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4))
        d = json.loads(raw)
        rev, off, key = d["r"], d["o"], d["q"]
        if not (isinstance(rev, int) and isinstance(off, int) and isinstance(key, str)):
            raise TypeError
        if rev < 0 or off < 0:
            raise ValueError
        return rev, off, key
    except (binascii.Error, ValueError, TypeError, KeyError, UnicodeDecodeError):
        raise InputError(f"cursor {cursor[:40]!r} is not a cursor this service issued") from None


def cursor_revision(cursor: str | None) -> int | None:
    """The revision a cursor was issued at (None for no cursor)."""
    return None if cursor is None else decode_cursor(cursor)[0]


def paginate(items: Sequence[T], limit: int, cursor: str | None, revision: int, key: str) -> Page:
    """Page ``limit`` items from where ``cursor`` left off.

    A cursor is bound to ``revision`` and to the query ``key``: a cursor issued at another
    revision or for another query raises :class:`InputError` (start again without one)."""
    if not 1 <= limit <= MAX_LIMIT:
        raise InputError(f"limit must be in [1, {MAX_LIMIT}], got {limit}")
    offset = 0
    if cursor is not None:
        rev, offset, ckey = decode_cursor(cursor)
        if rev != revision:
            raise InputError(
                f"the cursor is from revision {rev}, this list is of revision {revision}: "
                "start again without a cursor"
            )
        if ckey != key:
            raise InputError(
                "the cursor belongs to a query with other filters: repeat that query's "
                "filters, or start again without a cursor"
            )
    chunk = list(items[offset : offset + limit])
    nxt = offset + len(chunk)
    more = encode_cursor(revision, nxt, key) if nxt < len(items) else None
    return Page(chunk, more, len(items), revision)


# --- neighbourhoods -------------------------------------------------------------------------
@dataclass
class Neighborhood:
    """The subgraph within ``depth`` hops of a vertex."""

    center: int
    depth: int
    hops: dict[int, int]
    """Vertex id -> hops from the centre (the centre: 0), in id order."""
    vertices: list[Vertex]
    """The vertices of the subgraph, in id order."""
    edges: list[Edge]
    """Every edge (of the allowed types) between two of them, in id order."""


def _typed_graph(topomap: TopoMap, edge_types: Iterable[str] | None) -> nx.Graph:
    if edge_types is None:
        return topomap.graph
    allowed = set(edge_types)
    for t in allowed:
        if t not in EDGE_TYPES:
            raise InputError(f"unknown edge_type {t!r}: one of {', '.join(EDGE_TYPES)}")
    return nx.subgraph_view(
        topomap.graph,
        filter_edge=lambda u, v: topomap.graph.edges[u, v]["edge"].edge_type in allowed,
    )


def neighborhood(
    topomap: TopoMap,
    vertex_id: int,
    depth: int = 1,
    edge_types: Iterable[str] | None = None,
    max_depth: int = MAX_DEPTH,
) -> Neighborhood:
    """The vertices within ``depth`` hops of ``vertex_id`` (through edges of ``edge_types``
    only, when given) and the edges among them — ``networkx.ego_graph``'s subgraph."""
    if not 0 <= depth <= max_depth:
        raise InputError(f"depth must be in [0, {max_depth}], got {depth}")
    if vertex_id not in topomap:
        raise KeyError(f"no vertex {vertex_id} in the map")
    g = _typed_graph(topomap, edge_types)
    hops = nx.single_source_shortest_path_length(g, vertex_id, cutoff=depth)
    ids = sorted(hops)
    sub = g.subgraph(ids)
    edges = sorted((d["edge"] for _, _, d in sub.edges(data=True)), key=lambda e: e.id)
    return Neighborhood(
        vertex_id, depth, {i: hops[i] for i in ids}, [topomap.vertex(i) for i in ids], edges
    )


# --- regions --------------------------------------------------------------------------------
@dataclass
class RegionContents:
    """A region with what it holds and what it opens onto."""

    region: Vertex
    objects: list[Vertex]
    """Objects that belong to it (object-region edges), id order."""
    entrances: list[Vertex]
    """Its entrances (region-entrance edges), id order."""
    adjacent: list[Vertex]
    """Regions joined to it through an entrance or a region-region edge, id order."""
    edges: list[Edge]
    """The edges joining the region to those vertices, and those among its objects, id order."""


def region_contents(topomap: TopoMap, region_id: int) -> RegionContents:
    """The region ``region_id`` with its objects, entrances and adjacent regions."""
    region = topomap.vertex(region_id)
    if region.node_type != "region":
        raise InputError(f"vertex {region_id} is a {region.node_type}, not a region")
    objects = topomap.objects_in_region(region_id)
    entrances = [topomap.vertex(n) for n in topomap.neighbors(region_id, "region_entrance")]
    adj: set[int] = set(topomap.neighbors(region_id, "region_region"))
    for e in entrances:
        adj.update(r for r in e.regions if r != region_id and r in topomap)
        adj.update(n for n in topomap.neighbors(e.id, "region_entrance") if n != region_id)
    adjacent = [topomap.vertex(i) for i in sorted(adj)]
    members = {region_id, *(o.id for o in objects), *(e.id for e in entrances)}
    edges = [
        e
        for e in topomap.edges
        if (e.start_node in members and e.end_node in members)
        or (region_id in (e.start_node, e.end_node) and e.edge_type == "region_region")
    ]
    return RegionContents(region, objects, entrances, adjacent, edges)


# --- text -----------------------------------------------------------------------------------
def field_support(clusters: Sequence[FieldCluster], vertices: Sequence[Vertex]) -> np.ndarray:
    """(N,) how well the field's localization clusters back each vertex, in [0, 1]: over the
    clusters, the most of (its weight / the best cluster's weight) * exp(-d / FIELD_SCALE),
    where d is the distance from the cluster's centre to the vertex's box (0 inside)."""
    out = np.zeros(len(vertices))
    weights = [float(c.weight) for c in clusters]
    if not vertices or not clusters or max(weights) <= 0:
        return out
    top = max(weights)
    for c, w in zip(clusters, weights, strict=True):
        d = box_distance3(np.asarray(c.center, dtype=np.float64).reshape(3), vertices)
        out = np.maximum(out, (w / top) * np.exp(-d / FIELD_SCALE))
    return out


def object_text(topomap: TopoMap, o: Vertex) -> str:
    """The text an object is matched by: "<class> in the <region>" (or its class alone)."""
    r = topomap.vertex(o.regions[0]).class_name if o.regions and o.regions[0] in topomap else None
    return f"{o.class_name} in the {r}" if r else o.class_name


def _phrase(words: str) -> str:
    """A regex matching ``words`` (lower-case words) as whole words."""
    return rf"(?<![a-z0-9]){re.escape(words)}(?![a-z0-9])"


def named_room(regions: list[Vertex], words: str) -> Vertex | None:
    """The region vertex whose own name ("office 2.14", "bedroom 2" — not just its type) the
    text's words (:func:`_words`) hold, the longest name first; None when none does."""
    own = [
        r
        for r in regions
        if r.name is not None and _words(r.name) and _words(r.name) != _words(r.class_name)
    ]
    for r in sorted(own, key=lambda r: -len(_words(r.display_name))):
        if re.search(_phrase(_words(r.display_name)), words):
            return r
    return None


@dataclass
class TextResolution:
    """What a text names in the map (the planner's goal matching)."""

    text: str
    kind: Literal["region", "object"]
    candidates: list[Vertex]
    """Region vertices of the named region, or the objects the text may mean."""
    scores: list[float]
    """Per candidate: cosine similarity of the text with its text (1.0 for a named region)."""
    region_named: str | None = None
    """The region label the text names, if any."""
    floor: int | None = None
    """The storey the text names (:func:`~topofield.topomap.storeys.named_floor`: "on the
    first floor" is 0), if any: every candidate stands on it."""
    class_said: str | None = None
    """The object class the text names, if any."""
    field: list[float] | None = None
    """Per candidate: the support of the field's text localization (:func:`field_support`;
    None when the field was not asked: no ``locate``, or the candidates share one description;
    objects of one description share its best support). ``scores`` include ``FIELD_WEIGHT``
    times it."""


def _words(text: str) -> str:
    """The ASCII words of ``text``, lower case, or the text itself (trimmed, lower case) when it
    has none ("öøÊ¦ą"): the encoder refuses a blank text, the search must not."""
    return " ".join(re.findall(r"[a-z0-9]+", text.lower())) or " ".join(text.lower().split())


def resolve_text(
    topomap: TopoMap,
    text: str,
    embed: Embed,
    min_similarity: float = 0.3,
    locate: Locate | None = None,
    from_floor: int | None = None,
) -> TextResolution:
    """The vertices a text names. A text naming a region (a word-exact label) constrains the
    objects to those in such a region; a text naming only a region means that region; an
    object class said in the text narrows to that class; the rest is ranked by the sentence
    similarity of the text with "<class> in the <region>", plus, with ``locate`` (the field's
    text localization) and candidates of more than one description, ``FIELD_WEIGHT`` times the
    best :func:`field_support` of the candidate's description: the field tells apart objects
    the text's words do not. A text naming a storey ("kitchen on the first floor", "the
    bathroom upstairs": :func:`~topofield.topomap.storeys.named_floor`, storeys counted from
    the bottom, "floor 1" the lowest; "upstairs" from ``from_floor``) keeps to the regions and
    objects on it.
    Raises ``PlanningError(reason="unknown_target")`` when nothing matches and
    :class:`InputError` when the text names a storey the map does not have."""
    if not isinstance(text, str) or not text.strip():
        raise InputError("a text target must be a non-empty string")
    phrase = named_floor(text, topomap.floor_count, from_floor)
    floor = phrase.floor
    t = _words(phrase.rest) if phrase.rest.strip() else _words(text)
    regions = topomap.regions()
    objects = topomap.objects()
    room = named_room(regions, t)
    if floor is not None:
        if room is not None and (room.floor or 0) != floor:
            raise PlanningError(
                f"the {room.display_name} is on {floor_name(room.floor or 0)}, not on "
                f"{floor_name(floor)} ({text!r})",
                "unknown_target",
            )
        every = regions
        regions = [r for r in regions if (r.floor or 0) == floor]
        objects = [o for o in objects if (o.floor or 0) == floor]
        room_named = next(
            (
                lab
                for lab in sorted({r.class_name for r in every}, key=lambda s: -len(s))
                if re.search(rf"\b{re.escape(lab.lower())}\b", t)
            ),
            None,
        )
        if (
            room is None
            and room_named is not None
            and not any(r.class_name == room_named for r in regions)
        ):
            where = sorted({floor_name(r.floor or 0) for r in every if r.class_name == room_named})
            raise PlanningError(
                f"the map has no {room_named} on {floor_name(floor)} (it has one on: "
                f"{', '.join(where)})",
                "unknown_target",
            )
        if not regions and not objects:
            raise PlanningError(
                f"the map has nothing on {floor_name(floor)} to match {text!r}", "unknown_target"
            )
    labels = sorted({r.class_name for r in regions}, key=lambda s: -len(s))
    rest = t
    if room is not None:  # "office 2.14": that room
        named: str | None = room.class_name
        rest = re.sub(_phrase(_words(room.display_name)), " ", rest)
    else:
        named = next(
            (lab for lab in labels if re.search(rf"\b{re.escape(lab.lower())}\b", t)), None
        )
        if named is not None:
            rest = re.sub(rf"\b{re.escape(named.lower())}\b", " ", rest)
    rest_words = [w for w in rest.split() if w not in STOP_WORDS]
    if named is None and regions:
        sims = embed([t]) @ embed([r.lower() for r in labels]).T
        k = int(np.argmax(sims[0]))
        if not objects and sims[0, k] >= min_similarity:
            named, rest_words = labels[k], []
    if named is not None and not rest_words:
        cands = [room] if room is not None else [r for r in regions if r.class_name == named]
        return TextResolution(text, "region", cands, [1.0] * len(cands), named, floor)
    pool = objects
    if room is not None:
        pool = [o for o in objects if o.regions and o.regions[0] == room.id]
        if not pool:
            raise PlanningError(
                f"the map has no objects in the {room.display_name} to match {text!r}",
                "unknown_target",
            )
    elif named is not None:
        pool = [
            o for o in objects if o.regions and topomap.vertex(o.regions[0]).class_name == named
        ]
        if not pool:
            raise PlanningError(
                f"the map has no objects in a {named} to match {text!r}", "unknown_target"
            )
    said_in = " ".join(rest_words)
    classes = sorted({o.class_name for o in pool}, key=lambda s: -len(s))
    said = next((c for c in classes if re.search(rf"\b{re.escape(c.lower())}s?\b", said_in)), None)
    if said is None:
        known = sorted({o.class_name for o in objects})
        mentioned = next(
            (c for c in known if re.search(rf"\b{re.escape(c.lower())}s?\b", said_in)), None
        )
        if mentioned is not None and named is not None:
            where = sorted(
                {
                    topomap.vertex(o.regions[0]).class_name
                    for o in objects
                    if o.class_name == mentioned and o.regions
                }
            )
            raise PlanningError(
                f"the map has no {mentioned} in the {named} (it has one in: {', '.join(where) or 'no region'})",
                "unknown_target",
            )
    else:
        pool = [o for o in pool if o.class_name == said]
    if not pool:
        raise PlanningError(f"nothing in the map matches {text!r}", "unknown_target")
    texts = [object_text(topomap, o) for o in pool]
    sims = (embed([t]) @ embed(texts).T)[0]
    best = float(sims.max())
    if said is None and best < min_similarity:
        raise PlanningError(
            f"nothing in the map matches {text!r} (best: {texts[int(np.argmax(sims))]!r}, similarity {best:.2f})",
            "unknown_target",
        )
    scores = [float(s) for s in sims]
    support: list[float] | None = None
    if locate is not None and len(set(texts)) > 1:
        # the field decides between descriptions ("chair in the kitchen" or "... bedroom");
        # objects of one description share its best support (ties stay ties: near breaks them)
        raw = field_support(locate(text), pool)
        best_of: dict[str, float] = {}
        for t_o, f in zip(texts, raw.tolist(), strict=True):
            best_of[t_o] = max(best_of.get(t_o, 0.0), f)
        support = [best_of[t_o] for t_o in texts]
        scores = [s + FIELD_WEIGHT * f for s, f in zip(scores, support, strict=True)]
    return TextResolution(text, "object", pool, scores, named, floor, said, support)


@dataclass
class SearchHit:
    """A vertex a text search found."""

    vertex: Vertex
    score: float
    """Cosine similarity of the text with the vertex's text (or caption), 1.0 for a named
    region."""
    matched: bool
    """Whether the vertex is one the text names (the planner's goal matching) rather than
    only similar to it."""
    distance: float | None = None
    """Distance from ``near`` to its box, metres (when ``near`` was given)."""
    field: float | None = None
    """The field localization's support of a named object (:func:`field_support`), when it
    was asked; ``score`` includes ``FIELD_WEIGHT`` times it."""


@dataclass
class SearchResult:
    """The ranked vertices of a text search."""

    hits: list[SearchHit]
    resolution: TextResolution | None
    """How the text resolved (None when it names nothing in the map)."""
    unresolved: str | None = field(default=None)
    """Why it did not resolve (the goal matching's message)."""


def search(
    topomap: TopoMap,
    text: str,
    embed: Embed,
    node_type: str | None = None,
    near: Sequence[float] | None = None,
    min_similarity: float = 0.3,
    locate: Locate | None = None,
) -> SearchResult:
    """Every vertex (of ``node_type``) ranked for ``text``: first those the text names (by
    :func:`resolve_text`, with the field's localization ``locate`` when given: score, then
    distance to ``near``, then id), then the others by the similarity of the text with their
    text and caption."""
    if node_type is not None and node_type not in NODE_TYPES:
        raise InputError(f"unknown node_type {node_type!r}: one of {', '.join(NODE_TYPES)}")
    if near is not None and (len(near) != 3 or not np.all(np.isfinite(near))):
        raise InputError(f"near must be 3 finite numbers x,y,z, got {near!r}")
    try:
        res: TextResolution | None = resolve_text(topomap, text, embed, min_similarity, locate)
        why = None
    except PlanningError as exc:
        res, why = None, str(exc)
    verts = list(topomap.iter_vertices(node_type))
    storey = named_floor(text, topomap.floor_count).floor
    if storey is not None:  # "... on floor 2": only what stands on it (stairs: on both)
        verts = [v for v in verts if storey in (v.floors or [v.floor or 0])]
    dist = box_distance3(near, verts) if near is not None else None
    dist_of = {v.id: float(d) for v, d in zip(verts, dist, strict=True)} if dist is not None else {}
    hits: list[SearchHit] = []
    seen: set[int] = set()
    if res is not None:
        field_of: list[float | None] = [*res.field] if res.field else [None] * len(res.candidates)
        named = [
            SearchHit(v, s, True, dist_of.get(v.id), f)
            for v, s, f in zip(res.candidates, res.scores, field_of, strict=True)
            if node_type is None or v.node_type == node_type
        ]
        named.sort(key=lambda h: (-round(h.score, 4), h.distance or 0.0, h.vertex.id))
        hits += named
        seen = {h.vertex.id for h in named}
    rest = [v for v in verts if v.id not in seen]
    if rest:
        texts = [object_text(topomap, v) if v.node_type == "object" else v.class_name for v in rest]
        captions = [v.caption or texts[i] for i, v in enumerate(rest)]
        q = embed([_words(text)])
        s = np.maximum(q @ embed(texts).T, q @ embed(captions).T)[0]
        others = [
            SearchHit(v, float(x), False, dist_of.get(v.id))
            for v, x in zip(rest, s.tolist(), strict=True)
        ]
        others.sort(key=lambda h: (-round(h.score, 4), h.distance or 0.0, h.vertex.id))
        hits += others
    return SearchResult(hits, res, why)
