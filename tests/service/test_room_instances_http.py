"""Rooms as instances over HTTP (issue 27): the map's region vertices are the layout's rooms,
named; a position answers with its room's vertex; text clusters name their room."""

from __future__ import annotations

import httpx
import numpy as np

from tests.service.live import Live


def _inside(poly: np.ndarray) -> np.ndarray:
    """A point well inside a room polygon (the cell of a fine grid farthest from its edges)."""
    from matplotlib.path import Path as MplPath

    lo, hi = poly.min(axis=0), poly.max(axis=0)
    xs, ys = np.meshgrid(np.linspace(lo[0], hi[0], 41), np.linspace(lo[1], hi[1], 41))
    grid = np.column_stack([xs.ravel(), ys.ravel()])
    inside = MplPath(poly).contains_points(grid)
    edges = np.stack([poly, np.roll(poly, -1, axis=0)], axis=1)  # (K, 2, 2)
    a, b = edges[:, 0], edges[:, 1]
    ab = b - a
    t = np.clip(
        np.einsum("nkd,kd->nk", grid[:, None] - a[None], ab) / np.sum(ab * ab, axis=1), 0, 1
    )
    d = np.linalg.norm(grid[:, None] - (a[None] + t[..., None] * ab[None]), axis=2).min(axis=1)
    d[~inside] = -1
    return grid[int(np.argmax(d))]


def test_every_room_of_the_layout_is_a_named_vertex(http: httpx.Client) -> None:
    layout = http.get("/v1/scenes/small/regions.json").json()
    doc = http.get("/v1/scenes/small/topomap").json()
    assert doc["schema_version"] == 3
    regions = [v for v in doc["vertices"] if v["node_type"] == "region"]
    assert sorted(v["layout_id"] for v in regions) == sorted(r["id"] for r in layout["regions"])
    names = [v["name"] for v in regions]
    assert all(names) and len(set(names)) == len(names)


def test_a_position_answers_with_its_rooms_vertex(http: httpx.Client, live: Live) -> None:
    layout = http.get("/v1/scenes/small/regions.json").json()
    tm = live.state.registry.get("small").topomap
    vertex_of = {r.layout_id: r.id for r in tm.regions()}
    z = float(tm.regions()[0].bbox_min[2]) + 1.0
    pts = [[*_inside(np.asarray(r["polygon"])).tolist(), z] for r in layout["regions"]]
    ans = http.post("/v1/scenes/small/regions", json={"points": pts}).json()
    assert ans["vertex"] == [vertex_of[r["id"]] for r in layout["regions"]]
    assert ans["region"] == [r["label"] for r in layout["regions"]]


def test_text_clusters_name_their_room(http: httpx.Client, live: Live) -> None:
    from topofield.store.scene_bundle import read_regions

    scene = live.state.registry.get("small")
    tm = scene.topomap
    layout = read_regions(scene.bundle)
    o = next(o for o in tm.objects() if o.regions)
    room = tm.vertex(o.regions[0])
    r = http.post("/v1/scenes/small/localize", json={"text": f"{o.class_name} in {room.name}"})
    assert r.status_code == 200, r.text
    clusters = r.json()["clusters"]
    assert clusters
    vertex_of = {v.layout_id: v for v in tm.regions()}
    for c in clusters:  # the room whose polygon holds the cluster's centre, by id and name
        rid = int(layout.region_of(np.asarray([c["center"][:2]]))[0])
        want = vertex_of.get(rid)
        assert c["room_id"] == (want.id if want else None)
        assert c["room"] == (want.name if want else None)
