"""Rooms in text queries (issue 27): a room instance's name searches that room only; a type
that several rooms share returns every such room's best cluster; clusters name their room."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from topofield.query.rooms import RoomIndex, localize_in_rooms
from topofield.scene import Scene
from topofield.store.scene_bundle import read_regions
from topofield.topomap.schema import TopoMap


@pytest.fixture(scope="module")
def named_map(small_scene: Scene) -> TopoMap:
    """The small scene's map with one room given its own name and a second room given the
    first one's type (as if the apartment had two such rooms)."""
    assert small_scene.topomap is not None
    tm = TopoMap.from_dict(copy.deepcopy(small_scene.topomap.to_dict()))
    regions = tm.regions()
    assert all(r.layout_id is not None for r in regions)  # built with its layout
    with_objects = [r for r in regions if tm.objects_in_region(r.id)]
    a = with_objects[0]
    b = next(r for r in regions if r.id != a.id)
    a.name = "Galley 7"
    b.class_name, b.name = a.class_name, f"{a.class_name} 2"
    return tm


def test_clusters_name_the_room_holding_them(small_scene: Scene) -> None:
    rooms = small_scene.rooms()
    o = small_scene.topomap.objects()[0]  # type: ignore[union-attr]
    loc = small_scene.localize_text(o.class_name)
    assert loc.clusters
    layout = read_regions(small_scene.bundle)
    assert layout is not None
    by_layout = {r.layout_id: r for r in small_scene.topomap.regions()}  # type: ignore[union-attr]
    for c in loc.clusters:
        rid = int(layout.region_of(c.center[None, :2])[0])
        if rid >= 0:
            assert c.room_id == by_layout[rid].id and c.room == by_layout[rid].display_name
    assert rooms is small_scene.rooms()  # one index per map revision


def test_a_room_instance_searches_that_room_only(small_scene: Scene, named_map: TopoMap) -> None:
    layout = read_regions(small_scene.bundle)
    rooms = RoomIndex(named_map, layout)
    a = next(r for r in named_map.regions() if r.name == "Galley 7")
    o = named_map.objects_in_region(a.id)[0]
    asked, field_text = rooms.named(f"the {o.class_name} in Galley 7!")
    assert [r.vertex_id for r in asked] == [a.id]
    assert field_text == f"the {o.class_name} in {a.class_name}"
    loc = localize_in_rooms(small_scene.query, rooms, f"{o.class_name} in galley 7")
    assert loc.clusters and loc.query == f"{o.class_name} in galley 7"
    assert {c.room_id for c in loc.clusters} == {a.id}
    holder = rooms.room_of(loc.points.astype(np.float64))
    assert np.all(holder == a.id)  # every ranked point lies in the room


def test_a_shared_type_returns_each_rooms_best_cluster(
    small_scene: Scene, named_map: TopoMap
) -> None:
    rooms = RoomIndex(named_map, read_regions(small_scene.bundle))
    a = next(r for r in named_map.regions() if r.name == "Galley 7")
    twins = sorted(r.id for r in named_map.regions() if r.class_name == a.class_name)
    assert len(twins) == 2
    asked, field_text = rooms.named(f"a chair in the {a.class_name}")
    assert sorted(r.vertex_id for r in asked) == twins and field_text.endswith(a.class_name)
    loc = localize_in_rooms(small_scene.query, rooms, f"a chair in the {a.class_name}")
    got = [c.room_id for c in loc.clusters]
    assert sorted(got) == twins  # one cluster per room of the type
    scores = [c.score for c in loc.clusters]
    assert scores == sorted(scores, reverse=True)
    for c in loc.clusters:  # a cluster's points are its room's
        pts = loc.points[c.point_index].astype(np.float64)
        assert np.all(rooms.room_of(pts) == c.room_id)


def test_a_text_naming_no_room_ranks_the_whole_scene(small_scene: Scene) -> None:
    rooms = small_scene.rooms()
    assert rooms.named("something shiny") == ([], "something shiny")
    plain = small_scene.query.localize_text("something shiny")
    loc = small_scene.localize_text("something shiny")
    np.testing.assert_allclose(loc.scores, plain.scores, rtol=0, atol=1e-6)
