"""Schema: typed accessors, JSON and node-link round trips, strict parsing, JSON Schema."""

from __future__ import annotations

import json

import jsonschema
import networkx as nx
import pytest

from topofield.topomap import (
    Edge,
    TopoMap,
    TopoMapDocument,
    TopoMapFormatError,
    Validation,
    Vertex,
)


def small_map() -> TopoMap:
    tm = TopoMap({"region_labels": ["kitchen", "hallway"], "scan": "toy"})
    # two 4 x 3 m rooms side by side, x 0-4 and 4-8
    room = {"node_type": "region", "bbox_extent": (4, 3, 2.6)}
    k, h = (
        tm.add_vertex(Vertex(id=i, class_name=name, bbox_center=(2 + 4 * i, 1.5, 1.3), **room))
        for i, name in enumerate(("kitchen", "hallway"))
    )
    e = tm.add_vertex(
        Vertex(
            id=2,
            node_type="entrance",
            class_name="entrance",
            bbox_center=(4, 1.5, 1.05),
            bbox_extent=(0.2, 0.9, 2.1),
            regions=[0, 1],
            caption="Entrance connecting kitchen and hallway.",
        )
    )
    s = tm.add_vertex(
        Vertex(
            id=3,
            node_type="object",
            class_name="sink",
            bbox_center=(1, 2.7, 0.45),
            bbox_extent=(0.6, 0.5, 0.9),
            regions=[0],
            observations=7,
            confidence=0.9,
        )
    )
    tm.add_edge(
        Edge(
            id=0,
            edge_type="object_region",
            start_node=s.id,
            end_node=k.id,
            relationship="belong",
            position_relation="a in the northwest of b",
            validation=Validation(source="prior", reason="rule allows a sink in the kitchen"),
        )
    )
    for i, r in enumerate((k, h)):
        tm.add_edge(
            Edge(
                id=1 + i,
                edge_type="region_entrance",
                start_node=r.id,
                end_node=e.id,
                relationship="connected",
            )
        )
    tm.add_edge(
        Edge(id=3, edge_type="region_region", start_node=0, end_node=1, relationship="connected")
    )
    return tm


def test_accessors() -> None:
    tm = small_map()
    assert [v.id for v in tm.regions()] == [0, 1]
    assert [v.id for v in tm.entrances()] == [2]
    assert [v.id for v in tm.objects()] == [3]
    assert tm.region_of_object(3).class_name == "kitchen"
    assert [o.id for o in tm.objects_in_region(0)] == [3]
    assert tm.neighbors(2, "region_entrance") == [0, 1]
    assert tm.counts()["edges"] == 4 and tm.counts()["region"] == 2
    assert tm.new_vertex_id() == 4 and tm.new_edge_id() == 4
    v = tm.vertex(3)
    assert v.bbox_min.tolist() == pytest.approx([0.7, 2.45, 0.0])
    assert v.bbox_max.tolist() == pytest.approx([1.3, 2.95, 0.9])


def test_edge_endpoints_must_fit_the_type() -> None:
    tm = small_map()
    with pytest.raises(ValueError, match="must join object -> region"):
        tm.add_edge(
            Edge(id=9, edge_type="object_region", start_node=0, end_node=1, relationship="x")
        )
    with pytest.raises(ValueError, match="not in the map"):
        tm.add_edge(
            Edge(id=9, edge_type="region_region", start_node=0, end_node=42, relationship="x")
        )


def test_json_round_trip(tmp_path) -> None:
    tm = small_map()
    text = tm.to_json()
    doc = json.loads(text)
    assert doc["schema_version"] == 3
    assert set(doc) == {"schema_version", "vertices", "edges", "meta"}
    assert doc["vertices"][0]["class"] == "kitchen"
    assert doc["meta"]["scan"] == "toy"
    back = TopoMap.from_json(text)
    assert back.to_dict() == tm.to_dict()
    tm.save(tmp_path / "map.json")
    assert TopoMap.load(tmp_path / "map.json").to_dict() == tm.to_dict()


def test_version_1_documents_load_without_room_names() -> None:
    tm = small_map()
    doc = tm.to_dict()
    doc["schema_version"] = 1
    for v in doc["vertices"]:
        v.pop("name", None), v.pop("layout_id", None)
    back = TopoMap.from_dict(doc)
    assert back.to_dict()["schema_version"] == 3
    assert all(r.name is None and r.layout_id is None for r in back.regions())
    assert [r.display_name for r in back.regions()] == [r.class_name for r in back.regions()]
    # a region vertex with a name and a polygon id round-trips
    r = back.regions()[0]
    r.name, r.layout_id = "Kitchen 2.14", 7
    again = TopoMap.from_json(back.to_json())
    assert again.vertex(r.id).name == "Kitchen 2.14" and again.vertex(r.id).layout_id == 7
    assert again.vertex(r.id).display_name == "Kitchen 2.14"


def two_floor_map() -> TopoMap:
    """:func:`small_map` on the ground floor, a bedroom above it, a floor vertex per storey and
    a flight of stairs from the hallway up to the bedroom (every node and edge type)."""
    tm = small_map()
    for v in tm.iter_vertices():
        v.floor = 0
    bed = tm.add_vertex(
        Vertex(
            id=4,
            node_type="region",
            class_name="bedroom",
            name="bedroom",
            bbox_center=(4, 1.5, 4.3),
            bbox_extent=(8, 3, 2.6),
            floor=1,
        )
    )
    floors = [
        tm.add_vertex(
            Vertex(
                id=5 + k,
                node_type="floor",
                class_name="floor",
                name=f"floor {k + 1}",
                bbox_center=(4, 1.5, 1.5 + 3 * k),
                bbox_extent=(8, 3, 3),
                floor=k,
            )
        )
        for k in range(2)
    ]
    stairs = tm.add_vertex(
        Vertex(
            id=7,
            node_type="stairs",
            class_name="stairs",
            name="stairs 1",
            bbox_center=(7, 1.5, 1.5),
            bbox_extent=(1, 3, 3),
            floor=0,
            floors=[0, 1],
        )
    )
    eid = 10
    for f, region in ((floors[0], 0), (floors[0], 1), (floors[1], bed.id)):
        tm.add_edge(Edge(id=eid, edge_type="floor_region", start_node=f.id, end_node=region,
                         relationship="contains"))  # fmt: skip
        eid += 1
    for f in floors:
        tm.add_edge(Edge(id=eid, edge_type="stairs_floor", start_node=stairs.id, end_node=f.id,
                         relationship="connects"))  # fmt: skip
        eid += 1
    for region in (1, bed.id):
        tm.add_edge(Edge(id=eid, edge_type="stairs_region", start_node=stairs.id,
                         end_node=region, relationship="opens into"))  # fmt: skip
        eid += 1
    return tm


def test_floors_round_trip_and_validate() -> None:
    tm = two_floor_map()
    doc = tm.to_dict()
    jsonschema.validate(doc, TopoMap.json_schema())
    back = TopoMap.from_dict(json.loads(json.dumps(doc)))
    assert back.to_dict() == doc
    assert [f.name for f in back.floor_vertices()] == ["floor 1", "floor 2"]
    assert back.floor_count == 2
    assert [s.floors for s in back.stairs()] == [[0, 1]]
    assert [r.id for r in back.regions_on_floor(1)] == [4]
    assert back.floor_of_vertex(4) == 1
    assert back.counts()["floor"] == 2 and back.counts()["stairs_region"] == 2
    assert TopoMap.from_node_link(json.loads(json.dumps(tm.to_node_link()))).to_dict() == doc


def test_version_2_documents_load_as_one_floor() -> None:
    doc = small_map().to_dict()
    doc["schema_version"] = 2
    for v in doc["vertices"]:
        v.pop("floor"), v.pop("floors")
    back = TopoMap.from_dict(doc)
    assert back.to_dict()["schema_version"] == 3
    assert all(v.floor is None for v in back.iter_vertices())
    assert back.floor_vertices() == [] and back.floor_count == 1
    assert [r.id for r in back.regions_on_floor(0)] == [0, 1]
    assert back.floor_of_vertex(3) == 0


def test_stairs_join_two_storeys() -> None:
    doc = two_floor_map().to_dict()
    doc["vertices"][7]["floors"] = [1, 1]
    with pytest.raises(TopoMapFormatError, match="two different storeys"):
        TopoMap.from_dict(doc)


def test_node_link_round_trip() -> None:
    tm = small_map()
    data = tm.to_node_link()
    g = nx.node_link_graph(data, edges="links")  # plain networkx reads it
    assert g.number_of_nodes() == 4 and g.nodes[3]["class"] == "sink"
    back = TopoMap.from_node_link(json.loads(json.dumps(data)))
    assert back.to_dict() == tm.to_dict()


def test_json_schema_accepts_our_documents() -> None:
    schema = TopoMapDocument.model_json_schema()
    assert schema == TopoMap.json_schema()
    jsonschema.validate(small_map().to_dict(), schema)
    bad = small_map().to_dict()
    bad["vertices"][0]["node_type"] = "room"
    with pytest.raises(jsonschema.ValidationError, match="'room' is not one of"):
        jsonschema.validate(bad, schema)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.update(schema_version=4), "unsupported schema_version 4"),
        (lambda d: d.pop("schema_version"), "unsupported schema_version None"),
        (lambda d: d["vertices"][0].update(colour="red"), "vertices.0.colour: Extra inputs"),
        (lambda d: d["vertices"][1].update(id=0), "duplicate vertex id 0"),
        (lambda d: d["vertices"][0].update(bbox_extent=[1, -1, 1]), "bbox_extent must be >= 0"),
        (lambda d: d["vertices"][0].update(bbox_center=[1, 2]), "bbox_center"),
        (lambda d: d["vertices"][3].update(confidence=1.5), "confidence"),
        (lambda d: d["edges"][0].update(end_node=99), "vertex 99 is not in the map"),
        (lambda d: d["edges"][0].update(edge_type="region_region"), "must join region -> region"),
        (lambda d: d["edges"][1].update(id=0), "duplicate edge id 0"),
        (
            lambda d: d["edges"][1].update(start_node=1, id=7),
            "a second edge between vertices 1 and 2",
        ),
        (
            lambda d: d["vertices"][2].update(regions=[0, 3]),
            "regions lists 3, which is not a region",
        ),
        (lambda d: d["vertices"][2].update(regions=[0]), "an entrance connects two regions"),
        (lambda d: d["meta"].update(revision=-1), "meta.revision"),
        (lambda d: d["vertices"][0].update(floor=-1), "vertices.0.floor"),
        (lambda d: d["vertices"][0].update(floors=[0, 1]), "floors lists the two storeys"),
        (lambda d: d["edges"][0].update(edge_type="floor_region"), "must join floor -> region"),
    ],
)
def test_strict_parsing(mutate, message: str) -> None:
    doc = small_map().to_dict()
    mutate(doc)
    with pytest.raises(TopoMapFormatError, match=message):
        TopoMap.from_dict(doc)


def test_bad_json_text() -> None:
    with pytest.raises(TopoMapFormatError, match="not valid JSON"):
        TopoMap.from_json("{nope")
    with pytest.raises(TopoMapFormatError, match="JSON object"):
        TopoMap.from_json("[1, 2]")
    with pytest.raises(TopoMapFormatError, match="not valid JSON"):
        TopoMap.from_json(
            '{"schema_version": 1, "vertices": [{"id": 0, "bbox_center": [NaN, 0, 0]}]}'.replace(
                "NaN", "nan"
            )
        )


def test_nan_is_refused() -> None:
    doc = small_map().to_dict()
    doc["vertices"][0]["bbox_center"] = [float("nan"), 0, 0]
    with pytest.raises(TopoMapFormatError, match="finite"):
        TopoMap.from_dict(doc)


def test_missing_file(tmp_path) -> None:
    with pytest.raises(TopoMapFormatError, match="not found"):
        TopoMap.load(tmp_path / "nope.json")


def test_revision_bump() -> None:
    tm = small_map()
    assert tm.meta.revision == 0
    assert tm.bump_revision() == 1
    assert TopoMap.from_json(tm.to_json()).meta.revision == 1
