"""The region query's array path: the raw body read straight into numpy must accept exactly
what the ``RegionQuery`` model accepts (and leave every refusal to the model's errors), the
answer written from the arrays must be the model's answer, and the compact answer the same
numbers without the label strings."""

from __future__ import annotations

import gc
import json
import threading
from typing import Any

import httpx
import numpy as np
import pytest
from pydantic import ValidationError

from tests.service.live import Live
from topofield_client import TopoFieldClient
from topofield_client.models import RegionQuery, RegionResult
from topofield_service import operations as ops

ACCEPTED = [
    b'{"points": [[1, 2, 1]]}',
    b'{"points": [[1.5, -0.0, 1e-3], [2E0, 3, 0.5]], "probabilities": false}',
    b'{"points": [[1000000, -1000000, 0]], "compact": true}',
    b'{"points": [[1, 2, 3]], "probabilities": null, "compact": false}',
    b'{"compact": true, "probabilities": true, "points": [[0.1, 0.2, 0.3]]}',
    b' {\n "points" : [ [ 1 , 2 , 1 ] ] } ',
    b'{"\\u0070oints": [[1, 2, 1]]}',  # an escaped key is the same key
]
REFUSED = [  # (body, what pydantic says: the field's location, then why)
    (b'{"points": [[true, 2, 1]]}', r"points\.0\.0\n.*valid number"),  # numpy: true is 1.0
    (b'{"points": [[1, 2, 1]], "compact": true, "x": [false]}', r"\nx\n.*Extra inputs"),
    (b'{"points": [["1", 2, 1]]}', r"points\.0\.0\n.*valid number"),  # numpy parses "1"
    (b'{"points": [[null, 2, 1]]}', r"points\.0\.0\n.*valid number"),
    (b'{"points": [[1, 2]]}', r"points\.0\n.*at least 3 items"),
    (b'{"points": [[1, 2, 3, 4]]}', r"points\.0\n.*at most 3 items"),
    (b'{"points": [[[1, 2, 3]]]}', r"points\.0\.0\n.*valid number"),
    (b'{"points": [[1, 2, 3], [1, 2]]}', r"points\.1\n.*at least 3 items"),
    (b'{"points": []}', r"points\n.*at least 1 item"),
    (b'{"points": [[1000000.5, 0, 0]]}', r"points\.0\.0\n.*less than or equal to 1000000"),
    (b'{"points": [[1e400, 0, 0]]}', r"points\.0\.0\n.*finite number"),
    (b'{"points": [[NaN, 0, 0]]}', r"points\.0\.0\n.*finite number"),
    (b'{"points": [[1, 2, 3]], "probabilities": 1}', r"probabilities\n.*valid boolean"),
    (b'{"points": [[1, 2, 3]], "compact": "yes"}', r"compact\n.*valid boolean"),
    (b'{"points": [[1, 2, 3]], "extra": 1}', r"extra\n.*Extra inputs"),
    (b'{"points": {"0": [1, 2, 3]}}', r"points\n.*valid array"),
    (b"[[1, 2, 3]]", "Input should be an object"),
    (b"not json", "Invalid JSON"),
    (b"", "Invalid JSON: EOF"),
]


@pytest.mark.parametrize("raw", ACCEPTED)
def test_the_array_path_reads_what_the_model_reads(raw: bytes) -> None:
    fast = ops._fast_region_query(raw)
    assert fast is not None, raw
    pts, probabilities, compact = fast
    model = RegionQuery.model_validate_json(raw)
    np.testing.assert_array_equal(pts, np.asarray(model.points, dtype=np.float64))
    assert probabilities == model.wants_probabilities and compact == model.compact
    assert ops.parse_region_query(raw)[0].dtype == np.float64


@pytest.mark.parametrize(("raw", "why"), REFUSED)
def test_what_the_model_refuses_goes_to_the_model(raw: bytes, why: str) -> None:
    assert ops._fast_region_query(raw) is None, raw
    with pytest.raises(ValidationError, match=why):
        ops.parse_region_query(raw)


def test_the_parse_keeps_its_lists_from_the_collector(monkeypatch: pytest.MonkeyPatch) -> None:
    """20k points are 20k lists: no collection runs while they are made (one would every 700
    containers, a full one of the whole heap now and then), and the collector is left as it
    was found, after refusals too; of two parses at once, the first one ending leaves it off
    for the other."""
    raw = json.dumps({"points": [[1.0, 2.0, 1.0]] * 20_000}).encode()
    assert gc.isenabled()
    # collections this thread runs while the lists are made (a callback runs in the thread that
    # collects: the process's other threads — a test server's, a live scene's listener — may
    # collect meanwhile; and this thread may just before the parse's block, the young
    # generation's count being the process's)
    me, mine, reading = threading.get_ident(), [], [False]
    read = ops._read_region_query

    def reading_query(body: bytes) -> Any:
        reading[0] = True
        try:
            return read(body)
        finally:
            reading[0] = False

    def note(phase: str, info: dict[str, int]) -> None:
        if phase == "start" and threading.get_ident() == me and reading[0]:
            mine.append(info["generation"])

    monkeypatch.setattr(ops, "_read_region_query", reading_query)
    gc.callbacks.append(note)
    try:
        pts, _, _ = ops.parse_region_query(raw)
        assert not mine and pts.shape == (20_000, 3)
    finally:
        gc.callbacks.remove(note)
    assert gc.isenabled()
    with pytest.raises(ValidationError):
        ops.parse_region_query(b'{"points": [[1, 2]]}')
    assert gc.isenabled()
    gc.disable()
    try:
        ops.parse_region_query(raw)
        assert not gc.isenabled()  # someone else's choice stays
    finally:
        gc.enable()
    first, second = ops._collector_paused(), ops._collector_paused()  # two threads' parses
    first.__enter__()
    second.__enter__()
    first.__exit__(None, None, None)
    assert not gc.isenabled()  # the second still parses
    second.__exit__(None, None, None)
    assert gc.isenabled()


def test_the_written_answer_is_the_models(live: Live) -> None:
    """The orjson answer validates as RegionResult and equals the library's answer (the
    scene's region locator: its layout, the field, none outside)."""
    scene = live.state.registry.get("small")
    lo, hi = (np.array(b) for b in scene.manifest.scan.bounds)
    pts = np.random.default_rng(4).uniform(lo - 0.5, hi + 0.5, size=(257, 3))
    raw = json.dumps({"points": pts.tolist()}).encode()
    res = RegionResult.model_validate_json(ops.regions_json(scene, raw, ops.Limits(1000, 1)))
    pred = scene.region_locator().locate(pts)
    assert res.region == pred.label and res.index == pred.index.tolist()
    assert None in pred.label and res.reason == pred.reason  # some points lie outside
    assert res.labels == pred.labels and res.revision == scene.revision
    assert res.probabilities is not None
    np.testing.assert_allclose(res.probabilities, pred.probabilities, atol=5e-6)
    np.testing.assert_allclose(res.confidence, pred.confidence, atol=5e-6)
    assert len(res.vertex) == len(pts)
    assert all(v is None for v, i in zip(res.vertex, res.index, strict=True) if i < 0)


def test_compact_answer(http: httpx.Client, topomap_doc: dict[str, Any]) -> None:
    pts = [v["bbox_center"] for v in topomap_doc["vertices"] if v["node_type"] == "region"]
    full = http.post("/v1/scenes/small/regions", json={"points": pts}).json()
    r = http.post("/v1/scenes/small/regions", json={"points": pts, "compact": True})
    assert r.status_code == 200, r.text
    compact = r.json()
    assert compact["region"] is None and compact["probabilities"] is None
    for key in ("labels", "index", "vertex", "confidence", "revision"):
        assert compact[key] == full[key]
    assert RegionResult.model_validate(compact).region_labels() == full["region"]
    asked = http.post(
        "/v1/scenes/small/regions", json={"points": pts, "compact": True, "probabilities": True}
    ).json()
    assert asked["region"] is None and asked["probabilities"] == full["probabilities"]
    assert len(r.content) < len(json.dumps(full))


def test_region_queries_refuse_other_media_types(http: httpx.Client) -> None:
    r = http.post(
        "/v1/scenes/small/regions",
        content=b'{"points": [[1, 2, 1]]}',
        headers={"content-type": "text/plain"},
    )
    assert r.status_code == 415 and "application/json" in r.json()["detail"]
    ok = http.post(
        "/v1/scenes/small/regions",
        content=b'{"points": [[1, 2, 1]]}',
        headers={"content-type": "application/json; charset=utf-8"},
    )
    assert ok.status_code == 200, ok.text


def test_client_sends_arrays_and_lists_alike(live: Live) -> None:
    scene = live.state.registry.get("small")
    lo, hi = (np.array(b) for b in scene.manifest.scan.bounds)
    pts = np.random.default_rng(5).uniform(lo, hi, size=(40, 3))
    with TopoFieldClient(live.base_url, timeout=60) as c:
        as_array = c.regions("small", pts, compact=True)
        as_f32 = c.regions("small", pts.astype(np.float32)[::1], compact=True)
        as_lists = c.regions("small", pts.tolist(), compact=True)
        one = c.regions("small", pts[0])  # one (x, y, z): a 1-point query (the event loop's)
        strided = c.regions("small", np.asfortranarray(pts), compact=True)
    assert as_array.index == as_lists.index == strided.index
    assert as_array.region_labels() == scene.region_locator().locate(pts).label
    assert len(as_f32.index) == 40
    assert one.region == [as_array.region_labels()[0]] and one.probabilities is not None
