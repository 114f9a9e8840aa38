"""One topomap document: the clients' models read the document the core writes, field for field.

The core's ``TopoMapDocument`` (``openapi/topomap.schema.json``) is the document; the clients'
``TopoMapPublic`` reads it as a response is read (unknown keys ignored, bounds left to the
writer). Their JSON Schemas are compared after taking away only what makes a reader more
lenient than the writer, so any field, type, enum, default or required key that differs fails.
"""

from __future__ import annotations

import copy
from typing import Any

import pytest

from tests.topomap.test_schema import two_floor_map
from topofield.topomap.changes import ChangeRecord, diff_maps
from topofield.topomap.schema import TopoMap, Validation, Vertex
from topofield_client.models import ChangeRecordPublic, TopoMapPublic
from topofield_client.models import apply_changes as models_apply_changes
from topofield_client.topomap import apply_changes

LENIENT_KEYWORDS = frozenset(
    {
        # annotations: the reader names its models itself
        "title",
        "description",
        # bounds and exact values the writer guarantees and the reader does not check again
        "minimum",
        "maximum",
        "exclusiveMinimum",
        "exclusiveMaximum",
        "minLength",
        "maxLength",
        "minItems",
        "maxItems",
        "const",
    }
)
"""JSON Schema keywords that only narrow what a document may hold (JSON Schema 2020-12
validation vocabulary, §6): a reader without them accepts every document the writer's
schema accepts."""


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    if isinstance(node, dict):
        if "$ref" in node:
            return _inline(defs[node["$ref"].rsplit("/", 1)[-1]], defs)
        return {k: _inline(v, defs) for k, v in node.items() if k != "$defs"}
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    return node


def _reading(node: Any) -> Any:
    """What a lenient reader of ``node`` checks: refs inlined before, then without
    :data:`LENIENT_KEYWORDS`, without ``additionalProperties: false`` (unknown keys ignored),
    a nullable ``X`` as ``X`` with its null default dropped (null read as absent), and a tuple
    of one item type as an array of it."""
    if isinstance(node, list):
        return [_reading(v) for v in node]
    if not isinstance(node, dict):
        return node
    out = {k: _reading(v) for k, v in node.items() if k not in LENIENT_KEYWORDS}
    if out.get("additionalProperties") is False:
        del out["additionalProperties"]
    branches = out.get("anyOf")
    if isinstance(branches, list) and {"type": "null"} in branches and len(branches) == 2:
        (kept,) = [b for b in branches if b != {"type": "null"}]
        del out["anyOf"]
        out.update(kept)
        if out.get("default", ...) is None:
            del out["default"]
    items = out.pop("prefixItems", None)
    if items is not None:
        assert all(i == items[0] for i in items), "a tuple of mixed items has no array reading"
        out["items"] = items[0]
    return out


def _shape(schema: dict[str, Any]) -> Any:
    return _reading(_inline(schema, schema.get("$defs", {})))


def test_the_clients_read_the_cores_document_field_for_field() -> None:
    core = _shape(TopoMap.json_schema())
    client = _shape(TopoMapPublic.model_json_schema(by_alias=True))
    assert client == core


def test_the_comparison_sees_a_difference() -> None:
    """The normalisation keeps what matters: a renamed field, a changed default, a dropped
    enum value and a changed type each make the shapes differ."""
    core = TopoMap.json_schema()
    vertex = core["$defs"]["Vertex"]["properties"]
    for change in (
        lambda v: v.update(klass=v.pop("class")),
        lambda v: v["caption"].update(default="x"),
        lambda v: v["node_type"]["enum"].pop(),
        lambda v: v["observations"].update(type="number"),
    ):
        changed = copy.deepcopy(core)
        change(changed["$defs"]["Vertex"]["properties"])
        assert _shape(changed) != _shape(core)
    assert vertex == TopoMap.json_schema()["$defs"]["Vertex"]["properties"]


def _map() -> TopoMap:
    """Every node and edge type, an edge validated by a fallback, a meta key of its own."""
    tm = two_floor_map()
    tm.meta.revision = 3
    tm.vertex(3).caption = "a sink in the kitchen"
    tm.edge_between(3, 0).validation = Validation(  # type: ignore[union-attr]
        source="prior (llm fallback: timeout)", fallback="timeout"
    )
    return tm


def test_a_document_the_core_writes_reads_back_unchanged() -> None:
    doc = _map().to_dict()
    assert TopoMapPublic.model_validate(doc).model_dump(mode="json") == doc
    assert (
        TopoMap.from_dict(TopoMapPublic.model_validate(doc).model_dump(mode="json")).to_dict()
        == doc
    )


@pytest.mark.parametrize("as_models", [False, True])
def test_core_change_records_replay_with_the_one_apply_changes(as_models: bool) -> None:
    old = _map()
    new = TopoMap.from_dict(old.to_dict())
    new.remove_vertex(3)  # the sink and its edge
    new.vertex(2).confidence = 0.9
    chair = {"id": 40, "node_type": "object", "class": "chair", "bbox_center": (4, 2.5, 0.45)}
    new.add_vertex(Vertex.model_validate({**chair, "bbox_extent": (0.5, 0.5, 0.9)}))
    new.bump_revision()
    mid = new.to_dict()
    newer = TopoMap.from_dict(mid)
    newer.remove_edge(1, 2)
    newer.meta.frames_seen = 12
    records: list[Any] = [
        diff_maps(old.to_dict(), mid, 5, 6).to_dict(),
        diff_maps(mid, newer.to_dict(), 6, 7).to_dict(),
    ]
    assert records == [ChangeRecord.from_dict(r).to_dict() for r in records]
    if as_models:
        records = [ChangeRecordPublic.model_validate(r) for r in records]
    before = old.to_dict()
    assert apply_changes(before, records) == newer.to_dict()
    assert before == old.to_dict()  # left as it was
    with pytest.raises(ValueError, match="do not follow each other: 7 then 5"):
        apply_changes(before, records[::-1])
    assert models_apply_changes is apply_changes  # topofield_client.models re-exports it
