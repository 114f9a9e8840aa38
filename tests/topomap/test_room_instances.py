"""Rooms are instances (issue 27, item 1): with a region layout, one region vertex per room
polygon, named and tied to its polygon, however many rooms share a type; text naming a room
instance means that room."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from tests.scenes import made_once, write_scan
from tests.topomap.conftest import Apartment
from topofield.evaluation.topomap import LayoutOracle, evaluate_topomap
from topofield.scan import GroundTruth, RegionLayout, open_scan
from topofield.scan.regions import Region
from topofield.topomap import MapConfig, build_topomap
from topofield.topomap.retrieval import resolve_region, resolve_text
from topofield.topomap.room_vertices import uses_layout

# 7 rooms, 3 of them repeating a type; seed 97 has a door between two bedrooms and one
# between two bathrooms
SPEC = {
    "seed": 97,
    "rooms": 7,
    "frames": 72,
    "width": 128,
    "height": 96,
    "duplicate_rooms": 3,
}


@pytest.fixture(scope="module")
def twins(tmp_path_factory: pytest.TempPathFactory) -> Apartment:
    path = made_once(tmp_path_factory, "topomap-twins", lambda d: write_scan(d / "twins", SPEC))
    return Apartment(path, open_scan(path), GroundTruth.load(path))


@pytest.fixture(scope="module")
def twin_maps(twins: Apartment, prior):
    oracle = LayoutOracle(twins.gt.regions)
    by_layout = build_topomap(
        twins.scan, oracle, twins.occupancy, validator=prior, config=MapConfig()
    )
    by_labels = build_topomap(
        twins.scan,
        oracle,
        twins.occupancy,
        validator=prior,
        config=MapConfig(regions_from_layout=False),
    )
    return by_layout, by_labels


def test_the_apartment_repeats_room_types(twins: Apartment) -> None:
    counts = Counter(r.label for r in twins.gt.regions)
    assert max(counts.values()) >= 2, counts


def test_one_region_vertex_per_polygon_with_its_name(twins: Apartment, twin_maps) -> None:
    topomap, _ = twin_maps
    layout = twins.gt.regions
    regions = topomap.regions()
    assert uses_layout(topomap)
    assert sorted(r.layout_id for r in regions) == sorted(layout.ids)
    for r in regions:
        assert r.class_name == layout[r.layout_id].label
    names = [r.name for r in regions]
    assert len(set(names)) == len(names), names
    counts = Counter(r.label for r in layout)
    for label, n in counts.items():
        mine = sorted(r.name for r in regions if r.class_name == label)
        assert mine == ([label] if n == 1 else [f"{label} {k}" for k in range(1, n + 1)])
    ev = evaluate_topomap(topomap, twins.gt, scan=twins.scan)
    assert ev["one_vertex_per_room"] == 1.0, ev["failures"]
    assert ev["entrance_recall"] >= 5 / 6, ev["failures"]
    assert ev["entrances_through_walls"] == 0, ev["failures"]
    # objects belong to the room whose polygon holds them
    assert ev["object_region_edge_accuracy"] >= 0.9, ev["failures"]


def test_the_labels_path_stays_for_maps_without_a_layout(twin_maps) -> None:
    by_layout, by_labels = twin_maps
    assert by_labels.regions() and not uses_layout(by_labels)
    assert all(r.name is None and r.layout_id is None for r in by_labels.regions())
    assert len(by_layout.regions()) >= len(by_labels.regions())


def test_entrances_join_rooms_of_one_type(twins: Apartment, twin_maps) -> None:
    """A door between two rooms of one type is an entrance between their two vertices."""
    topomap, _ = twin_maps
    layout = twins.gt.regions
    vertex_of = {r.layout_id: r.id for r in topomap.regions()}
    same_type_doors = [
        d for d in twins.gt.entrances if layout[d.regions[0]].label == layout[d.regions[1]].label
    ]
    assert same_type_doors  # the seed has doors between rooms of one type
    joined = {tuple(sorted(e.regions)) for e in topomap.entrances()}
    for d in same_type_doors:
        pair = tuple(sorted((vertex_of[d.regions[0]], vertex_of[d.regions[1]])))
        assert pair in joined, (d, joined)


def test_text_naming_a_room_instance_means_that_room(twin_maps, text_encoder) -> None:
    topomap, _ = twin_maps

    def embed(texts: list[str]) -> np.ndarray:
        return np.asarray(text_encoder.encode_texts(texts))

    counts = Counter(r.class_name for r in topomap.regions())
    label = next(lab for lab, n in counts.items() if n >= 2)
    rooms = [r for r in topomap.regions() if r.class_name == label]
    second = next(r for r in rooms if r.name == f"{label} 2")
    res = resolve_text(topomap, f"go to the {label} 2", embed)
    assert res.kind == "region" and [c.id for c in res.candidates] == [second.id]
    # the type alone: every room of the type
    res = resolve_text(topomap, label, embed)
    assert sorted(c.id for c in res.candidates) == sorted(r.id for r in rooms)
    # region filters of graph search: a room's name is that room, its type every such room
    assert resolve_region(topomap, f"{label.upper()}  2") == [second.id]
    assert sorted(resolve_region(topomap, label)) == sorted(r.id for r in rooms)
    # an object in a named room: only that room's objects
    inside = [o for o in topomap.objects() if o.regions and o.regions[0] == second.id]
    if inside:
        o = inside[0]
        res = resolve_text(topomap, f"{o.class_name} in {second.name}", embed)
        assert res.kind == "object"
        assert {c.regions[0] for c in res.candidates} == {second.id}


def test_layout_names_number_shared_labels_and_keep_own_names() -> None:
    def box(i: int, label: str, name: str | None = None) -> Region:
        x = 3.0 * i
        poly = np.array([[x, 0], [x + 3, 0], [x + 3, 3], [x, 3]], dtype=np.float64)
        return Region(i, label, poly, name=name)

    layout = RegionLayout(
        [box(0, "office"), box(1, "office", "Office 2.14"), box(2, "office"), box(3, "kitchen")]
    )
    assert layout.names() == {0: "office 1", 1: "Office 2.14", 2: "office 2", 3: "kitchen"}
    back = RegionLayout.from_dict(layout.to_dict())
    assert back[1].name == "Office 2.14" and back[0].name is None
    # a name that clashes with a generated one is told apart by its id
    clash = RegionLayout([box(0, "office"), box(1, "office"), box(2, "lab", "office 1")])
    names = clash.names()
    assert len({n.casefold() for n in names.values()}) == 3
    with pytest.raises(ValueError, match="empty name"):
        box(0, "office", "  ")


def test_plans_go_to_a_named_room(twins: Apartment, twin_maps, text_encoder) -> None:
    from topofield.topomap.planning import Planner

    topomap, _ = twin_maps
    layout = twins.gt.regions
    planner = Planner(topomap, twins.occupancy, LayoutOracle(layout), text_encoder, layout=layout)
    counts = Counter(r.class_name for r in topomap.regions())
    label = next(lab for lab, n in counts.items() if n >= 2)
    first, second = (next(r for r in topomap.regions() if r.name == f"{label} {k}") for k in (1, 2))
    # a start inside the first room's polygon is in the first room's vertex, whatever the
    # boxes of other rooms of the type hold
    start = twins.scan.poses[0, :3, 3]
    start_room = int(layout.region_of(start[None, :2])[0])
    res = planner.plan(tuple(start.tolist()), f"the {label} 2")
    assert res.goal_vertex == second.id
    assert res.start_vertex == next(r.id for r in topomap.regions() if r.layout_id == start_room)
    assert layout.region_of(np.asarray(res.goal_position)[None, :2])[0] == second.layout_id
    assert first.id != second.id
