"""Graph retrieval on a map whose graph is known (the 5-room apartment built from its ground
truth): filters against brute force, neighbourhoods against ``networkx.ego_graph``, pagination,
region contents, text search, change records replayed exactly."""

from __future__ import annotations

import math
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from topofield.errors import InputError
from topofield.perception.cache import cached
from topofield.store import SceneStore, read_changes, write_topomap
from topofield.topomap import Edge, TopoMap, Vertex
from topofield.topomap.changes import ChangeRecord, diff_maps
from topofield.topomap.retrieval import (
    VertexFilter,
    find_edges,
    find_vertices,
    neighborhood,
    paginate,
    region_contents,
    resolve_region,
    search,
)
from topofield_client.topomap import apply_changes  # the one replay, on plain JSON


@pytest.fixture(scope="module")
def embed(text_encoder):
    enc = cached(text_encoder)
    return enc.encode_texts


@pytest.fixture(scope="module")
def tm(built) -> TopoMap:
    return built[0]


def _box_gap(p: np.ndarray, v: Vertex) -> float:
    lo, hi = v.bbox_min, v.bbox_max
    return math.sqrt(sum(max(0.0, lo[i] - p[i], p[i] - hi[i]) ** 2 for i in range(3)))


def test_each_filter_against_brute_force(tm: TopoMap) -> None:
    verts = list(tm.vertices.values())
    for nt in ("region", "object", "entrance"):
        got = [h.vertex.id for h in find_vertices(tm, VertexFilter(node_type=nt))]
        assert got == [v.id for v in verts if v.node_type == nt]
    obj = tm.objects()[0]
    got = [h.vertex.id for h in find_vertices(tm, VertexFilter(class_name=obj.class_name.upper()))]
    assert got == [v.id for v in verts if v.class_name == obj.class_name] and obj.id in got
    region = tm.regions()[0]
    by_id = [h.vertex.id for h in find_vertices(tm, VertexFilter(region=region.id))]
    assert by_id == [v.id for v in verts if region.id in v.regions]
    by_name = [h.vertex.id for h in find_vertices(tm, VertexFilter(region=region.class_name))]
    same_name = {r.id for r in tm.regions() if r.class_name == region.class_name}
    assert by_name == [v.id for v in verts if same_name & set(v.regions)]
    confs = sorted({v.confidence for v in verts})
    c = confs[len(confs) // 2]
    got = [h.vertex.id for h in find_vertices(tm, VertexFilter(min_confidence=c))]
    assert got == [v.id for v in verts if v.confidence >= c]
    assert 0 < len(got) <= len(verts)


def test_combined_filters_and_near(tm: TopoMap) -> None:
    region = next(r for r in tm.regions() if tm.objects_in_region(r.id))
    p = np.asarray(region.bbox_center) + np.array([0.3, -0.2, 0.1])
    hits = find_vertices(tm, VertexFilter(node_type="object", near=tuple(p)))
    brute = sorted((_box_gap(p, o), o.id) for o in tm.objects())
    assert [h.vertex.id for h in hits] == [i for _, i in brute]
    assert np.allclose([h.distance for h in hits], [d for d, _ in brute], atol=1e-9)
    k3 = find_vertices(tm, VertexFilter(node_type="object", near=tuple(p), k=3))
    assert [h.vertex.id for h in k3] == [i for _, i in brute[:3]]
    r = brute[len(brute) // 2][0]
    within = find_vertices(tm, VertexFilter(node_type="object", near=tuple(p), radius=r))
    assert [h.vertex.id for h in within] == [i for d, i in brute if d <= r]
    both = find_vertices(tm, VertexFilter(node_type="object", region=region.id, near=tuple(p), k=2))
    want = [i for _, i in brute if region.id in tm.vertex(i).regions][:2]
    assert [h.vertex.id for h in both] == want and want


def test_class_similarity(tm: TopoMap, embed) -> None:
    obj = tm.objects()[0]
    exact = {h.vertex.id for h in find_vertices(tm, VertexFilter(class_name=obj.class_name))}
    similar = find_vertices(
        tm,
        VertexFilter(class_name=obj.class_name, class_match="similar", class_similarity=0.99),
        embed,
    )
    assert {h.vertex.id for h in similar} == exact
    assert all(h.similarity is not None and h.similarity >= 0.99 for h in similar)
    loose = find_vertices(
        tm,
        VertexFilter(class_name=obj.class_name, class_match="similar", class_similarity=-1.0),
        embed,
    )
    assert len(loose) == len(tm)


def test_bad_filters_say_what(tm: TopoMap) -> None:
    with pytest.raises(InputError, match="node_type"):
        find_vertices(tm, VertexFilter(node_type="room"))
    with pytest.raises(InputError, match="matches no region"):
        resolve_region(tm, "ballroom")
    obj = tm.objects()[0]
    with pytest.raises(InputError, match="not a region"):
        find_vertices(tm, VertexFilter(region=obj.id))
    with pytest.raises(InputError, match="need near"):
        find_vertices(tm, VertexFilter(k=3))
    with pytest.raises(InputError, match="depth"):
        neighborhood(tm, obj.id, depth=99)
    with pytest.raises(InputError, match="edge_type"):
        find_edges(tm, edge_type="door")


@pytest.mark.parametrize(
    "edge_types", [None, ["region_entrance"], ["object_region", "object_object"]]
)
def test_neighborhood_is_ego_graph(tm: TopoMap, edge_types: list[str] | None) -> None:
    g = tm.graph
    if edge_types is not None:
        g = nx.Graph(
            (u, v, d) for u, v, d in tm.graph.edges(data=True) if d["edge"].edge_type in edge_types
        )
        g.add_nodes_from(tm.graph.nodes)
    for vid in list(tm.vertices)[::3]:
        for depth in (0, 1, 2, 3):
            nb = neighborhood(tm, vid, depth, edge_types)
            ego = nx.ego_graph(g, vid, radius=depth)
            assert [v.id for v in nb.vertices] == sorted(ego.nodes)
            assert {
                (min(e.start_node, e.end_node), max(e.start_node, e.end_node)) for e in nb.edges
            } == {(min(u, v), max(u, v)) for u, v in ego.edges}
            assert nb.hops[vid] == 0 and max(nb.hops.values()) <= depth


def test_edges_filters(tm: TopoMap) -> None:
    e0 = tm.edges[0]
    assert find_edges(tm, edge_type=e0.edge_type) == tm.edges_of_type(e0.edge_type)
    got = find_edges(tm, start=e0.start_node, relationship=e0.relationship.upper())
    assert e0 in got
    assert all(e.start_node == e0.start_node and e.relationship == e0.relationship for e in got)
    assert find_edges(tm, start=e0.start_node, end=e0.end_node) == [e0]
    touching = find_edges(tm, vertex=e0.end_node)
    assert touching == [e for e in tm.edges if e0.end_node in (e.start_node, e.end_node)]


def test_pagination_covers_once_and_binds_cursors(tm: TopoMap) -> None:
    items = list(tm.vertices)
    seen: list[int] = []
    cursor = None
    while True:
        page = paginate(items, 7, cursor, 5, "q")
        seen += page.items
        assert page.total == len(items) and page.revision == 5
        cursor = page.next_cursor
        if cursor is None:
            break
    assert seen == items
    first = paginate(items, 7, None, 5, "q")
    with pytest.raises(InputError, match="revision 5"):
        paginate(items, 7, first.next_cursor, 6, "q")
    with pytest.raises(InputError, match="other filters"):
        paginate(items, 7, first.next_cursor, 5, "other")
    with pytest.raises(InputError, match="not a cursor"):
        paginate(items, 7, "!!nonsense", 5, "q")
    with pytest.raises(InputError, match="limit"):
        paginate(items, 0, None, 5, "q")


def test_region_contents(tm: TopoMap) -> None:
    for r in tm.regions():
        c = region_contents(tm, r.id)
        assert {o.id for o in c.objects} == {
            o.id for o in tm.objects() if tm.edge_between(o.id, r.id) is not None
        }
        for e in c.entrances:
            assert tm.edge_between(r.id, e.id) is not None
        for a in c.adjacent:
            assert a.node_type == "region" and a.id != r.id
            assert any(a.id in e.regions for e in c.entrances) or tm.edge_between(r.id, a.id)
    with pytest.raises(InputError, match="not a region"):
        region_contents(tm, tm.objects()[0].id)


def test_search_finds_the_object_in_its_region(tm: TopoMap, embed) -> None:
    objects = [o for o in tm.objects() if o.regions]
    assert len(objects) >= 10
    good = 0
    for o in objects:
        region = tm.vertex(o.regions[0]).class_name
        res = search(tm, f"{o.class_name} in the {region}", embed, node_type="object")
        top = res.hits[0].vertex
        good += top.class_name == o.class_name and tm.vertex(top.regions[0]).class_name == region
    assert good / len(objects) >= 0.9
    r = tm.regions()[0]
    res = search(tm, f"the {r.class_name}", embed)
    assert res.hits[0].vertex.class_name == r.class_name and res.hits[0].matched
    assert len(res.hits) == len(tm)  # every vertex ranked, named ones first


def _changed_copy(tm: TopoMap) -> TopoMap:
    new = TopoMap.from_json(tm.to_json())
    obj = new.objects()[0]
    new.remove_vertex(obj.id)
    other = new.objects()[0]
    other.caption = "a changed caption"
    region = new.regions()[0]
    v = new.add_vertex(
        Vertex(
            id=new.new_vertex_id() + 100,
            node_type="object",
            **{"class": "lamp"},
            bbox_center=tuple(region.bbox_center),
            bbox_extent=(0.3, 0.3, 0.5),
            regions=[region.id],
        )
    )
    new.add_edge(
        Edge(
            id=max(e.id for e in new.edges) + 1,
            edge_type="object_region",
            start_node=v.id,
            end_node=region.id,
            relationship="belong",
        )
    )
    new.bump_revision()
    return new


def test_changes_replay_exactly(tm: TopoMap) -> None:
    old = tm.to_dict()
    mid = _changed_copy(tm)
    new = _changed_copy(mid)
    r1 = diff_maps(old, mid.to_dict(), 1, 2)
    r2 = diff_maps(mid.to_dict(), new.to_dict(), 2, 3)
    assert r1.vertices_removed and r1.vertices_added and r1.vertices_changed and r1.edges_added
    records = [ChangeRecord.from_dict(r.to_dict()).to_dict() for r in (r1, r2)]
    assert apply_changes(old, records) == new.to_dict()
    assert TopoMap.from_dict(apply_changes(old, records)).to_dict() == new.to_dict()
    assert tm.to_dict() == old  # the old copy is untouched
    with pytest.raises(ValueError, match="follow"):
        apply_changes(old, [r2.to_dict(), r1.to_dict()])


def test_bundle_keeps_change_records(tm: TopoMap, tmp_path: Path) -> None:
    store = SceneStore(tmp_path)
    store.write("s", {"topomap.json": tm.to_json().encode()}, {})
    assert read_changes(store.open("s")) == []
    mid = _changed_copy(tm)
    b1 = write_topomap(store, "s", mid)
    new = _changed_copy(mid)
    b2 = write_topomap(store, "s", new, previous=mid)
    records = read_changes(b2)
    assert [(r["from_revision"], r["to_revision"]) for r in records] == [(1, 2), (2, 3)]
    assert b1.manifest["revision"] == 2 and b2.manifest["revision"] == 3
    replayed = apply_changes(tm.to_dict(), [ChangeRecord.from_dict(r).to_dict() for r in records])
    assert replayed == TopoMap.load(b2.file("topomap.json")).to_dict()
    # a whole rewrite (a rebuild) starts the history afresh
    store.write("s", {"topomap.json": new.to_json().encode()}, {})
    assert read_changes(store.open("s")) == []


def test_search_field_localization_decides_between_regions(tm: TopoMap, embed) -> None:
    """A class said alone ("cabinet") names objects of that class in several regions: the
    words rank them by a small margin, the field's localization (clusters of matching points)
    decides: whichever object the clusters lie in comes first."""
    from topofield.query.localize import Cluster

    by_class: dict[str, list[Vertex]] = {}
    for o in tm.objects():
        if o.regions:
            by_class.setdefault(o.class_name, []).append(o)
    cls, objs = next(
        (c, os_)
        for c, os_ in sorted(by_class.items())
        if len({tm.vertex(o.regions[0]).class_name for o in os_}) > 1
    )
    words = search(tm, cls, embed, node_type="object")
    assert words.hits[0].field is None  # no field asked
    checked = 0
    for target in objs:
        if (
            sum(
                tm.vertex(o.regions[0]).class_name == tm.vertex(target.regions[0]).class_name
                for o in objs
            )
            > 1
        ):
            continue  # the field tells descriptions apart, not twins in one region
        c = np.asarray(target.bbox_center, dtype=np.float64)
        cluster = Cluster(c, c, c, 0.9, 1.0, 10, None, np.arange(10))
        res = search(tm, cls, embed, node_type="object", locate=lambda _t, c=cluster: [c])
        named = [h for h in res.hits if h.matched]
        assert named[0].vertex.id == target.id, (cls, target.id)
        assert named[0].field == pytest.approx(1.0)
        assert all(h.field is not None and h.field < 1.0 for h in named[1:])
        checked += 1
    assert checked >= 2


@pytest.mark.parametrize("text", ["öøÊ¦ą", "日本語", "¦¦"])
def test_search_a_text_of_no_ascii_words_is_ranked_not_refused(
    tm: TopoMap, embed, text: str
) -> None:
    # issue 24 item 13 (schemathesis): a text whose words are all non-ASCII reduced to ""
    # for the goal matching and the encoder refused it ("texts[0] is empty"): a 422 for a
    # valid search. It is matched as it was written instead.
    res = search(tm, text, embed, node_type="entrance")
    entrances = [v for v in tm.vertices.values() if v.node_type == "entrance"]
    assert len(res.hits) == len(entrances) > 0
    assert all(np.isfinite(h.score) for h in res.hits)
