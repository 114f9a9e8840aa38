"""The built map's structure: vertices, edges, captions, metadata, JSON."""

from __future__ import annotations

import re

import jsonschema

from topofield.topomap import MapConfig, TopoMap, TopoMapDocument, Vertex


def test_structure(built) -> None:
    tm, state = built
    counts = tm.counts()
    assert (
        counts["region"] >= 4
        and counts["entrance"] >= counts["region"] - 1
        and counts["object"] >= 10
    )
    for e in tm.entrances():
        assert len(e.regions) == 2 and all(tm.vertex(r).node_type == "region" for r in e.regions)
        sides = tm.neighbors(e.id, "region_entrance")
        assert sides == sorted(e.regions)
        assert tm.edge_between(*e.regions).edge_type == "region_region"
        assert e.bbox_extent[2] == MapConfig().entrance_height
    for o in tm.objects():
        assert o.observations >= MapConfig().min_observations
        assert 0.0 < o.confidence <= 1.0
        assert o.regions and tm.region_of_object(o.id).id == o.regions[0]
    for r in tm.regions():
        assert r.bbox_extent[0] > 1.0 and r.bbox_extent[1] > 1.0 and r.bbox_extent[2] >= 2.0
    assert state.labels is not None and state.tracker is not None


def test_words(built) -> None:
    tm, _ = built
    for r in tm.regions():
        assert re.fullmatch(
            r"An? [a-z ]+ (at the [a-z]+|in the center) of the apartment\.( Main objects include .+\.)?",
            r.caption,
        ), r.caption
    for e in tm.edges:
        if e.edge_type == "object_region":
            assert e.relationship == "belong"
            assert re.fullmatch(
                r"a (in the [a-z]+|outside b, to the [a-z]+)( of b)?", e.position_relation
            )
        elif e.edge_type in ("region_entrance", "region_region"):
            assert e.relationship == "connected"
            assert re.fullmatch(r"b (to the [a-z]+ of a|at a)", e.position_relation)
            assert e.caption.startswith("The pathway from ")
        else:
            assert e.relationship in ("on", "under", "next to", "near")
    sources = {e.validation.source for e in tm.edges}
    assert sources <= {"prior", "geometry"}


def test_metadata_and_json(built) -> None:
    tm, _ = built
    meta = tm.meta
    assert meta.revision == 0 and meta.region_labels
    assert set(meta.build_seconds) >= {"objects", "regions", "entrances", "edges"}
    assert meta.validator == "prior" and isinstance(meta.rejected_edges, list)
    doc = tm.to_dict()
    jsonschema.validate(doc, TopoMapDocument.model_json_schema())
    back = TopoMap.from_json(tm.to_json())
    assert back.to_dict() == doc
    assert TopoMap.from_node_link(tm.to_node_link()).to_dict() == doc


def test_vertex_summary_for_prompts(built) -> None:
    tm, _ = built
    v: Vertex = tm.objects()[0]
    s = v.summary()
    assert set(s) == {"id", "node_type", "class", "bbox_center", "bbox_extent", "caption"}
