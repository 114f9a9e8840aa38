"""The sans-IO request builder the sync, async and zenoh clients share: bodies, query strings,
paths and answer parsing, without a socket."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError

from topofield_client.models import ScenesPublic
from topofield_client.requests import (
    Requests,
    graph_body,
    graph_search,
    localize_image_body,
    neighbors_options,
    plan_body,
    query_params,
    regions_body,
    vertex_query,
)


def test_plan_body_takes_numpy_start_and_goal() -> None:
    body = plan_body(np.array([1.0, 2.0, 0.5]), np.int64(4))
    assert body == {"start": [1.0, 2.0, 0.5], "goal": 4}
    assert type(body["goal"]) is int and type(body["start"][0]) is float
    assert plan_body(3, "sink in the kitchen") == {"start": 3, "goal": "sink in the kitchen"}


def test_regions_body_keeps_only_what_was_asked() -> None:
    assert regions_body([1.0, 2.0, 3.0], None, False) == {"points": [[1.0, 2.0, 3.0]]}
    assert regions_body([[0, 0, 0]], False, True) == {
        "points": [[0, 0, 0]],
        "probabilities": False,
        "compact": True,
    }


def test_vertex_filters_as_query_string_and_as_zenoh_body() -> None:
    q = vertex_query("object", "chair", "exact", None, (1, 2, 0.5), 2.0, None, None, 100, None)
    # HTTP: wire names, defaults left out, ``near`` as x,y,z
    assert query_params(q) == {
        "node_type": "object",
        "class": "chair",
        "near": "1.0,2.0,0.5",
        "radius": 2.0,
    }
    # zenoh: the JSON body (defaults kept, nulls left out)
    body = graph_body(q)
    assert body["class"] == "chair" and body["near"] == [1.0, 2.0, 0.5]
    assert body["limit"] == 100 and "cursor" not in body
    with pytest.raises(ValidationError):
        vertex_query(None, None, "exact", None, None, None, None, None, 0, None)


def test_search_and_neighbors() -> None:
    q = graph_search("sink", None, [0.0, 1.0, 2.0], 5)
    assert graph_body(q) == {"text": "sink", "near": [0.0, 1.0, 2.0], "limit": 5}
    assert neighbors_options(2, None) == {"depth": 2}
    assert neighbors_options(1, ("adjacent",)) == {"depth": 1, "edge_type": ["adjacent"]}


def test_calls_name_paths_and_bodies() -> None:
    req = Requests()
    call = req.regions("my scene", [[1.0, 2.0, 3.0]], None, True)
    assert (call.method, call.path) == ("POST", "/v1/scenes/my%20scene/regions")
    assert call.content is not None and call.json is None
    assert json.loads(call.content) == {"points": [[1.0, 2.0, 3.0]], "compact": True}

    as_json = req.localize_image("s", b"\x89PNG", 3, True, multipart=False)
    assert as_json.json == localize_image_body(b"\x89PNG", 3, True)
    assert as_json.json == {"image_base64": "iVBORw==", "heatmap": True, "top_k": 3}
    upload = req.localize_image("s", b"\x89PNG", None, False, multipart=True)
    assert upload.json is None and upload.data == {"heatmap": "false"}
    assert upload.files == {"image": ("image", b"\x89PNG", "application/octet-stream")}

    assert req.ready().ok_statuses == (503,)
    assert req.vertex("s", 7).path == "/v1/scenes/s/topomap/vertices/7"
    assert req.get_scan("a/b").path == "/v1/scans/a%2Fb"


def test_calls_parse_answer_bytes() -> None:
    req = Requests()
    doc = ScenesPublic(scenes=[], count=0).model_dump_json().encode()
    assert req.list_scenes().parse(doc) == []
    assert req.topomap_node_link("s").parse(b'{"nodes": []}') == {"nodes": []}
    assert req.topomap_png("s").parse(b"\x89PNG") == b"\x89PNG"
    assert req.delete_scene("s").parse(b"") is None
