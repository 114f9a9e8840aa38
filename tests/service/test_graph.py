"""Graph retrieval over REST against the live service: every filter and combination against
brute force on the served map, pagination while the map changes, ``depth`` against
``networkx.ego_graph``, text search, change records replayed exactly, and the 422s.

The map-changing tests work on ``graphmut``, a copy of scene "small" in the live store, so the
other tests' scene stays as it was."""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import networkx as nx
import numpy as np
import pytest

from tests.service.live import Live, wait_until
from tests.zenoh_wait import wait_for_subscriber
from topofield.store import write_topomap
from topofield.topomap import TopoMap
from topofield.topomap.retrieval import encode_cursor
from topofield_client import TopoFieldClient
from topofield_client.errors import InvalidInputError, NotFoundError
from topofield_client.models import TopoMapChanges, apply_changes

BASE = "/v1/scenes/small"
MUT = "graphmut"


def _gap(p: list[float], v: dict[str, Any]) -> float:
    c, e = v["bbox_center"], v["bbox_extent"]
    return math.sqrt(
        sum(max(0.0, c[i] - e[i] / 2 - p[i], p[i] - c[i] - e[i] / 2) ** 2 for i in range(3))
    )


def _ids(r: httpx.Response) -> list[int]:
    assert r.status_code == 200, r.text
    return [v["id"] for v in r.json()["vertices"]]


def test_vertex_filters(http: httpx.Client, topomap_doc: dict[str, Any]) -> None:
    verts = topomap_doc["vertices"]
    url = f"{BASE}/topomap/vertices"
    assert _ids(http.get(url, params={"limit": 1000})) == sorted(v["id"] for v in verts)
    for nt in ("region", "object", "entrance"):
        assert _ids(http.get(url, params={"node_type": nt})) == [
            v["id"] for v in verts if v["node_type"] == nt
        ]
    objs = [v for v in verts if v["node_type"] == "object" and v["regions"]]
    assert objs
    o = objs[0]
    assert _ids(http.get(url, params={"class": o["class"].upper()})) == [
        v["id"] for v in verts if v["class"] == o["class"]
    ]
    rid = o["regions"][0]
    region = next(v for v in verts if v["id"] == rid)
    assert _ids(http.get(url, params={"region": rid})) == [
        v["id"] for v in verts if rid in v["regions"]
    ]
    same = {v["id"] for v in verts if v["node_type"] == "region" and v["class"] == region["class"]}
    assert _ids(http.get(url, params={"region": region["class"], "node_type": "object"})) == [
        v["id"] for v in objs if same & set(v["regions"])
    ]
    c = sorted(v["confidence"] for v in verts)[len(verts) // 2]
    assert _ids(http.get(url, params={"min_confidence": c})) == [
        v["id"] for v in verts if v["confidence"] >= c
    ]
    sim = http.get(url, params={"class": o["class"], "class_match": "similar"}).json()
    assert {v["id"] for v in sim["vertices"]} >= {
        v["id"] for v in verts if v["class"] == o["class"]
    }
    assert all(v["similarity"] >= 0.6 for v in sim["vertices"])


def test_near_against_brute_force(http: httpx.Client, topomap_doc: dict[str, Any]) -> None:
    verts = topomap_doc["vertices"]
    p = [a + d for a, d in zip(verts[0]["bbox_center"], (0.4, -0.3, 0.2), strict=True)]
    near = ",".join(str(x) for x in p)
    brute = sorted((_gap(p, v), v["id"]) for v in verts if v["node_type"] == "object")
    url = f"{BASE}/topomap/vertices"
    r = http.get(url, params={"near": near, "node_type": "object", "k": 5})
    assert _ids(r) == [i for _, i in brute[:5]]
    assert [v["distance"] for v in r.json()["vertices"]] == pytest.approx([d for d, _ in brute[:5]])
    radius = brute[len(brute) // 2][0]
    r = http.get(url, params={"near": near, "node_type": "object", "radius": radius, "limit": 1000})
    assert _ids(r) == [i for d, i in brute if d <= radius]


def test_bad_filters_are_422(http: httpx.Client, topomap_doc: dict[str, Any]) -> None:
    url = f"{BASE}/topomap/vertices"
    cases: list[tuple[dict[str, Any], str]] = [
        ({"colour": "red"}, "colour"),
        ({"node_type": "room"}, "node_type"),
        ({"k": 3}, "need near"),
        ({"near": "1,2"}, "near"),
        ({"cursor": "garbage!"}, "cursor"),
    ]
    for params, words in cases:
        r = http.get(url, params=params)
        assert r.status_code == 422, (params, r.text)
        assert r.headers["content-type"].startswith("application/problem+json")
        assert words in r.json()["detail"], (params, r.json()["detail"])
    # schema-valid but impossible: a documented 404 / 409 (issue 24 item 13)
    for params, status, words in (
        ({"region": "ballroom"}, 404, "matches no region"),
        ({"cursor": "Z2FyYmFnZQ"}, 404, "not a cursor"),
        ({"cursor": encode_cursor(999, 3, "x")}, 409, "revision 999"),
    ):
        r = http.get(url, params=params)
        assert r.status_code == status, (params, r.text)
        assert r.headers["content-type"].startswith("application/problem+json")
        assert words in r.json()["detail"], (params, r.json()["detail"])
    first = http.get(url, params={"limit": 2}).json()
    r = http.get(url, params={"limit": 2, "node_type": "object", "cursor": first["next_cursor"]})
    assert r.status_code == 409 and "other filters" in r.json()["detail"]
    vid = topomap_doc["vertices"][0]["id"]
    r = http.get(f"{BASE}/topomap/vertices/{vid}/neighbors", params={"depth": 6})
    assert r.status_code == 422 and "depth" in r.json()["detail"]
    r = http.get(f"{BASE}/topomap/edges", params={"edge_type": "door"})
    assert r.status_code == 422 and "edge_type" in r.json()["detail"]
    assert http.get(f"{BASE}/topomap/vertices/99999/neighbors").status_code == 404


def test_neighbors_are_ego_graphs(http: httpx.Client, topomap_doc: dict[str, Any]) -> None:
    tm = TopoMap.from_dict(topomap_doc)
    for vid in list(tm.vertices)[::4]:
        for depth in (0, 1, 2):
            r = http.get(f"{BASE}/topomap/vertices/{vid}/neighbors", params={"depth": depth})
            assert r.status_code == 200, r.text
            body = r.json()
            ego = nx.ego_graph(tm.graph, vid, radius=depth)
            assert [v["id"] for v in body["vertices"]] == sorted(ego.nodes)
            got = {frozenset((e["start_node"], e["end_node"])) for e in body["edges"]}
            assert got == {frozenset(e) for e in ego.edges}
    g = nx.Graph(
        (u, v) for u, v, d in tm.graph.edges(data=True) if d["edge"].edge_type == "region_entrance"
    )
    region = tm.regions()[0].id
    g.add_node(region)
    r = http.get(
        f"{BASE}/topomap/vertices/{region}/neighbors",
        params={"depth": 2, "edge_type": "region_entrance"},
    )
    assert [v["id"] for v in r.json()["vertices"]] == sorted(nx.ego_graph(g, region, 2).nodes)


def test_edges_and_region_contents(http: httpx.Client, topomap_doc: dict[str, Any]) -> None:
    edges = topomap_doc["edges"]
    e0 = edges[0]
    r = http.get(
        f"{BASE}/topomap/edges",
        params={"edge_type": e0["edge_type"], "start": e0["start_node"], "limit": 1000},
    )
    assert [e["id"] for e in r.json()["edges"]] == [
        e["id"]
        for e in edges
        if e["edge_type"] == e0["edge_type"] and e["start_node"] == e0["start_node"]
    ]
    r = http.get(
        f"{BASE}/topomap/edges", params={"relationship": e0["relationship"], "end": e0["end_node"]}
    )
    assert e0["id"] in [e["id"] for e in r.json()["edges"]]
    by_id = {v["id"]: v for v in topomap_doc["vertices"]}
    for rv in (v for v in topomap_doc["vertices"] if v["node_type"] == "region"):
        c = http.get(f"{BASE}/regions/{rv['id']}/contents").json()
        belong = {
            e["start_node"]
            for e in edges
            if e["edge_type"] == "object_region" and e["end_node"] == rv["id"]
        }
        assert {o["id"] for o in c["objects"]} == belong
        doors = {
            e["end_node"]
            for e in edges
            if e["edge_type"] == "region_entrance" and e["start_node"] == rv["id"]
        }
        assert {x["id"] for x in c["entrances"]} == doors
        assert all(by_id[a["id"]]["node_type"] == "region" for a in c["adjacent"])
    obj = next(v for v in topomap_doc["vertices"] if v["node_type"] == "object")
    assert http.get(f"{BASE}/regions/{obj['id']}/contents").status_code == 404


def test_search_names_the_object(http: httpx.Client, topomap_doc: dict[str, Any]) -> None:
    by_id = {v["id"]: v for v in topomap_doc["vertices"]}
    objs = [v for v in topomap_doc["vertices"] if v["node_type"] == "object" and v["regions"]]
    good = 0
    for o in objs:
        region = by_id[o["regions"][0]]["class"]
        r = http.post(
            f"{BASE}/topomap/search",
            json={"text": f"{o['class']} in the {region}", "node_type": "object", "limit": 3},
        )
        assert r.status_code == 200, r.text
        top = r.json()["hits"][0]
        good += top["class"] == o["class"] and by_id[top["regions"][0]]["class"] == region
    assert good / len(objs) >= 0.9
    r = http.post(f"{BASE}/topomap/search", json={"text": "x", "colour": 1})
    assert r.status_code == 422


# --- a map that changes ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def mut(live: Live, http: httpx.Client) -> Iterator[str]:
    shutil.copytree(live.store / "small", live.store / MUT, ignore=shutil.ignore_patterns(".*"))
    assert http.get(f"/v1/scenes/{MUT}").status_code == 200
    yield MUT
    assert http.delete(f"/v1/scenes/{MUT}").status_code == 204  # the other tests' store again


def _edit(live: Live, scene_id: str, change: Callable[[TopoMap], None]) -> int:
    """A new revision of the scene's map (as a map update writes one): returns the revision."""
    state = live.state
    with state.store.guard(scene_id):
        scene = state.registry.get(scene_id)
        new = TopoMap.from_dict(scene.topomap.to_dict())
        change(new)
        new.bump_revision()
        bundle = write_topomap(state.store, scene_id, new, previous=scene.topomap)
        scene.replace_map(new, bundle)
    state.registry.notify("changed", scene_id, scene)
    return int(bundle.manifest["revision"])


def _drop_object(tm: TopoMap) -> None:
    tm.remove_vertex(tm.objects()[0].id)


def _touch(tm: TopoMap) -> None:
    for v in tm.objects()[:2]:
        v.caption = f"{v.caption} (seen again)"
    tm.remove_edge(tm.edges[-1].start_node, tm.edges[-1].end_node)


def test_pages_have_no_duplicates_or_gaps_while_the_map_changes(
    http: httpx.Client, live: Live, mut: str
) -> None:
    url = f"/v1/scenes/{mut}/topomap/vertices"
    whole = http.get(url, params={"limit": 1000}).json()
    first = http.get(url, params={"limit": 4}).json()
    seen = [v["id"] for v in first["vertices"]]
    cursor = first["next_cursor"]
    _edit(live, mut, _drop_object)  # the map changes between pages
    while cursor is not None:
        page = http.get(url, params={"limit": 4, "cursor": cursor}).json()
        assert page["revision"] == first["revision"]
        seen += [v["id"] for v in page["vertices"]]
        cursor = page["next_cursor"]
        if cursor is not None and len(seen) == 8:
            _edit(live, mut, _touch)
    assert seen == [v["id"] for v in whole["vertices"]]  # the listing of the first revision
    fresh = http.get(url, params={"limit": 1000}).json()
    assert fresh["revision"] > first["revision"] and fresh["total"] == whole["total"] - 1


def test_changes_replay_onto_an_old_copy(http: httpx.Client, live: Live, mut: str) -> None:
    base = f"/v1/scenes/{mut}"
    old = http.get(f"{base}/topomap")
    old_rev = http.get(base).json()["revision"]
    _edit(live, mut, _drop_object)
    _edit(live, mut, _touch)
    r = http.get(f"{base}/topomap/changes", params={"since": old_rev})
    assert r.status_code == 200, r.text
    changes = TopoMapChanges.model_validate_json(r.content)
    assert changes.changes[0].from_revision == old_rev and not changes.too_old
    assert any(c.vertices.removed for c in changes.changes)
    assert any(c.vertices.changed for c in changes.changes)
    new = http.get(f"{base}/topomap").json()
    assert apply_changes(old.json(), changes.changes) == new
    same = http.get(f"{base}/topomap/changes", params={"since": changes.revision}).json()
    assert same["changes"] == [] and not same["too_old"]
    too_old = http.get(f"{base}/topomap/changes", params={"since": 0}).json()
    assert too_old["too_old"] and "fetch the whole map" in too_old["detail"]
    r = http.get(f"{base}/topomap/changes", params={"since": changes.revision + 5})
    assert r.status_code == 409


# --- the same over zenoh, and the typed HTTP client ------------------------------------------
def test_zenoh_graph_queryables_answer_as_rest(
    zclient: Any, http: httpx.Client, topomap_doc: dict[str, Any]
) -> None:
    obj = next(v for v in topomap_doc["vertices"] if v["node_type"] == "object" and v["regions"])
    near = obj["bbox_center"]
    rest = http.get(
        f"{BASE}/topomap/vertices", params={"near": ",".join(map(str, near)), "k": 4}
    ).json()
    z = zclient.vertices("small", near=near, k=4)
    assert z.model_dump(mode="json", by_alias=True) == rest
    rid = obj["regions"][0]
    assert zclient.region_contents("small", rid).model_dump(mode="json", by_alias=True) == (
        http.get(f"{BASE}/regions/{rid}/contents").json()
    )
    nb = zclient.neighbors("small", obj["id"], depth=2)
    assert nb.model_dump(mode="json", by_alias=True) == (
        http.get(f"{BASE}/topomap/vertices/{obj['id']}/neighbors", params={"depth": 2}).json()
    )
    text = "something to sit on"
    assert zclient.search("small", text, limit=5).model_dump(mode="json", by_alias=True) == (
        http.post(f"{BASE}/topomap/search", json={"text": text, "limit": 5}).json()
    )
    assert (
        zclient.edges("small", edge_type="object_region").total
        == (
            http.get(f"{BASE}/topomap/edges", params={"edge_type": "object_region"}).json()["total"]
        )
    )
    rev = http.get(BASE).json()["revision"]
    assert zclient.changes("small", rev).changes == []
    with pytest.raises(NotFoundError, match="matches no region"):
        zclient.vertices("small", region="ballroom")
    with pytest.raises(InvalidInputError, match="depth"):
        zclient.neighbors("small", obj["id"], depth=9)
    with pytest.raises(InvalidInputError, match="colour: Extra inputs are not permitted"):
        zclient.get_json("small", "graph/vertices", {"colour": "red"})


def test_changes_stream_on_zenoh(zclient: Any, live: Live, mut: str) -> None:
    got: list[TopoMapChanges] = []
    zclient.subscribe_changes(mut, got.append)
    wait_for_subscriber(live.state.bridge.session, f"topofield/{mut}/topomap/changes")
    before = zclient.topomap(mut).model_dump(mode="json", by_alias=True)
    rev = _edit(live, mut, _drop_object)
    assert wait_until(lambda: any(c.revision == rev for c in got), 20)
    record = next(c for c in got if c.revision == rev)
    after = zclient.topomap(mut).model_dump(mode="json", by_alias=True)
    assert apply_changes(before, record.changes) == after


def test_typed_http_client(live: Live, topomap_doc: dict[str, Any]) -> None:
    with TopoFieldClient(live.base_url) as tf:
        page = tf.vertices("small", node_type="object", limit=3)
        assert page.total == sum(v["node_type"] == "object" for v in topomap_doc["vertices"])
        ids = [v.id for v in page.vertices]
        while page.next_cursor:
            page = tf.vertices("small", node_type="object", limit=3, cursor=page.next_cursor)
            ids += [v.id for v in page.vertices]
        assert ids == [v["id"] for v in topomap_doc["vertices"] if v["node_type"] == "object"]
        hit = tf.search("small", "chair", node_type="object").hits
        assert all(h.node_type == "object" for h in hit)
        v0 = topomap_doc["vertices"][0]["id"]
        assert tf.neighbors("small", v0, depth=1).center == v0
        assert tf.edges("small", vertex=v0).total == sum(
            v0 in (e["start_node"], e["end_node"]) for e in topomap_doc["edges"]
        )
        region = next(v for v in topomap_doc["vertices"] if v["node_type"] == "region")
        assert tf.region_contents("small", region["id"]).region.id == region["id"]
        assert tf.changes("small", tf.get_scene("small").revision).too_old is False
        with pytest.raises(NotFoundError, match="matches no region"):
            tf.vertices("small", region="ballroom")


def test_search_uses_the_field_localization(
    http: httpx.Client, topomap_doc: dict[str, Any]
) -> None:
    """A class said alone names its objects in every region: the search adds the field's
    text localization, so the object nearest the best cluster of ``/localize`` comes first,
    with the most ``field`` support."""
    by_id = {v["id"]: v for v in topomap_doc["vertices"]}
    regions_of: dict[str, set[str]] = {}
    for o in topomap_doc["vertices"]:
        if o["node_type"] == "object" and o["regions"]:
            regions_of.setdefault(o["class"], set()).add(by_id[o["regions"][0]]["class"])
    cls = next(c for c, rs in sorted(regions_of.items()) if len(rs) > 1)
    r = http.post(f"{BASE}/topomap/search", json={"text": cls, "node_type": "object"})
    assert r.status_code == 200, r.text
    named = [h for h in r.json()["hits"] if h["matched"]]
    assert len(named) >= 2 and all(h["field"] is not None for h in named)
    assert named[0]["field"] == max(h["field"] for h in named) > named[1]["field"]
    loc = http.post(f"{BASE}/localize", json={"text": cls}).json()
    best = np.asarray(loc["clusters"][0]["center"])

    def gap(h: dict[str, Any]) -> float:
        c, half = np.asarray(h["bbox_center"]), np.asarray(h["bbox_extent"]) / 2
        lo, hi = c - half, c + half
        return float(np.linalg.norm(np.maximum(0.0, np.maximum(lo - best, best - hi))))

    assert gap(named[0]) == min(gap(h) for h in named)
