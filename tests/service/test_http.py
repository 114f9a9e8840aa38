"""Every query endpoint of the live service, and its error statuses (problem+json)."""

from __future__ import annotations

import base64
import io
import json
import socket
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from PIL import Image

from tests.local_http import read_response
from tests.service.live import MAX_BODY_BYTES, MAX_IMAGE_BYTES, MAX_POINTS, Live, find_plannable

PROBLEM = "application/problem+json"


def assert_problem(r: httpx.Response, status: int) -> dict[str, Any]:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    assert body["status"] == status
    assert body["title"] and body["detail"] and body["type"].startswith("urn:topofield:problem:")
    assert body["instance"] == r.request.url.path
    return body


def region_centres(doc: dict[str, Any]) -> list[dict[str, Any]]:
    return [v for v in doc["vertices"] if v["node_type"] == "region"]


def png_bytes(rgb: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    return buf.getvalue()


@pytest.fixture(scope="module")
def view_png(small_scan_dir: Path) -> bytes:
    return (small_scan_dir / "rgb" / "000001.png").read_bytes()


# --- health and scenes ----------------------------------------------------------------------
def test_health_and_readiness(http: httpx.Client) -> None:
    assert http.get("/healthz").json() == {"status": "ok", "version": "0.1.0"}
    r = http.get("/readyz")
    assert r.status_code == 200
    checks = {"store": "ok", "jobs": "ok", "zenoh": "ok", "ros2": "ok", "preload": "ok"}
    assert r.json() == {"ready": True, "checks": checks}


def test_list_and_read_scenes(http: httpx.Client, live: Live) -> None:
    listed = http.get("/v1/scenes").json()
    assert listed["count"] == len(listed["scenes"]) >= 1
    assert "small" in [s["scene_id"] for s in listed["scenes"]]
    s = http.get("/v1/scenes/small").json()
    manifest = json.loads((live.store / "small" / "manifest.json").read_text())
    assert s["mode"] == "topofield" and s["preset"] == "cpu"
    assert s["revision"] >= 1 and s["created"] and s["updated"]
    assert s["size_bytes"] == sum(f["size"] for f in manifest["files"].values()) > 0
    assert s["encoders"]["text"]["name"] == manifest["encoders"]["text"]["name"]
    assert s["metrics"]["topomap"]["vertices"] == manifest["metrics"]["topomap"]["vertices"]
    assert s["region_labels"] == manifest["region_labels"]


def test_unknown_scene_and_bad_id(http: httpx.Client) -> None:
    assert_problem(http.get("/v1/scenes/nope"), 404)
    assert_problem(http.post("/v1/scenes/nope/regions", json={"points": [[0, 0, 1]]}), 404)
    body = assert_problem(http.get("/v1/scenes/-bad"), 422)
    assert body["errors"][0]["loc"] == ["path", "scene_id"]
    assert_problem(http.get("/v1/no/such/route"), 404)
    assert_problem(http.put("/v1/scenes"), 405)


# --- position inference ---------------------------------------------------------------------
def test_regions(http: httpx.Client, live: Live, topomap_doc: dict[str, Any]) -> None:
    regions = region_centres(topomap_doc)
    pts = [r["bbox_center"] for r in regions]
    r = http.post("/v1/scenes/small/regions", json={"points": pts})
    assert r.status_code == 200, r.text
    assert float(r.headers["server-timing"].removeprefix("compute;dur=")) > 0
    res = r.json()
    n, labels = len(pts), res["labels"]
    assert (
        len(res["region"]) == len(res["index"]) == len(res["vertex"]) == len(res["confidence"]) == n
    )
    assert np.asarray(res["probabilities"]).shape == (n, len(labels))
    np.testing.assert_allclose(np.sum(res["probabilities"], axis=1), 1.0, atol=1e-3)
    by_id = {v["id"]: v for v in topomap_doc["vertices"]}
    for i in range(n):
        assert res["region"][i] == labels[res["index"][i]]
        assert res["confidence"][i] == pytest.approx(res["probabilities"][i][res["index"][i]])
        if res["vertex"][i] is not None:  # the vertex carries the predicted label
            assert by_id[res["vertex"][i]]["class"] == res["region"][i]
    # what the library answers in-process (the scene's locator: layout, field, none outside)
    pred = live.state.registry.get("small").region_locator().locate(np.asarray(pts))
    assert res["region"] == pred.label
    np.testing.assert_allclose(res["probabilities"], pred.probabilities, atol=1e-4)
    no_p = http.post("/v1/scenes/small/regions", json={"points": pts[:1], "probabilities": False})
    assert no_p.json()["probabilities"] is None


def test_objects(http: httpx.Client, live: Live, topomap_doc: dict[str, Any]) -> None:
    objs = [v for v in topomap_doc["vertices"] if v["node_type"] == "object"]
    pts = [o["bbox_center"] for o in objs]
    res = http.post("/v1/scenes/small/objects", json={"points": pts, "scores": True}).json()
    assert len(res["object"]) == len(pts)
    assert np.asarray(res["scores"]).shape == (len(pts), len(res["labels"]))
    for name, i in zip(res["object"], res["index"], strict=True):
        assert (name is None and i == -1) or res["labels"][i] == name
    assert res["object"] == live.state.registry.get("small").query.objects(np.asarray(pts)).label


@pytest.mark.parametrize(
    ("body", "status"),
    [
        (b'{"points": [[NaN, 1, 1]]}', 422),
        (b'{"points": [[Infinity, 1, 1]]}', 422),
        (b'{"points": [[1, 2]]}', 422),
        (b'{"points": []}', 422),
        (b'{"points": [["a", 1, 1]]}', 422),
        (b'{"points": [[1, 1, 1]], "extra": 1}', 422),
        (b"not json", 422),
    ],
)
def test_regions_bad_input(http: httpx.Client, body: bytes, status: int) -> None:
    r = http.post(
        "/v1/scenes/small/regions", content=body, headers={"content-type": "application/json"}
    )
    problem = assert_problem(r, status)
    assert problem["errors"]


def test_too_many_points(http: httpx.Client) -> None:
    pts = np.zeros((MAX_POINTS + 1, 3)).tolist()
    body = assert_problem(http.post("/v1/scenes/small/regions", json={"points": pts}), 413)
    assert str(MAX_POINTS) in body["detail"]
    ok = http.post(
        "/v1/scenes/small/regions", json={"points": pts[:MAX_POINTS], "probabilities": False}
    )
    assert ok.status_code == 200 and len(ok.json()["region"]) == MAX_POINTS


# --- localization ---------------------------------------------------------------------------
def test_localize_text(http: httpx.Client, topomap_doc: dict[str, Any]) -> None:
    by_id = {v["id"]: v for v in topomap_doc["vertices"]}
    obj = next(v for v in topomap_doc["vertices"] if v["node_type"] == "object" and v["regions"])
    text = f"{obj['class']} in the {by_id[obj['regions'][0]]['class']}"
    r = http.post("/v1/scenes/small/localize", json={"text": text, "top_k": 64, "heatmap": True})
    assert r.status_code == 200, r.text
    res = r.json()
    assert res["kind"] == "text" and res["query"] == text
    assert len(res["points"]) == len(res["scores"]) == 64
    assert res["scores"] == sorted(res["scores"], reverse=True)
    assert res["clusters"] and sum(c["n_points"] for c in res["clusters"]) <= 64
    for c in res["clusters"]:
        assert all(
            lo <= x <= hi
            for lo, x, hi in zip(c["bbox_min"], c["center"], c["bbox_max"], strict=True)
        )
    hm = res["heatmap"]
    assert len(hm["values"]) == hm["height"] and len(hm["values"][0]) == hm["width"]
    assert any(v is not None for row in hm["values"] for v in row)
    assert http.post("/v1/scenes/small/localize", json={"text": text}).json()["heatmap"] is None


@pytest.mark.parametrize(
    "body",
    [
        {"text": ""},
        {"text": "   "},
        {},
        {"text": "a", "image_base64": "aGk="},
        {"text": "a", "top_k": 0},
        {"image_base64": "!!!not base64"},
        {"image_base64": base64.b64encode(b"definitely not an image").decode()},
    ],
)
def test_localize_bad_input(http: httpx.Client, body: dict[str, Any]) -> None:
    assert_problem(http.post("/v1/scenes/small/localize", json=body), 422)


def test_localize_image_json_and_multipart(http: httpx.Client, view_png: bytes) -> None:
    as_json = http.post(
        "/v1/scenes/small/localize",
        json={"image_base64": base64.b64encode(view_png).decode(), "top_k": 32},
    )
    assert as_json.status_code == 200, as_json.text
    res = as_json.json()
    assert res["kind"] == "image" and len(res["points"]) == 32
    assert res["view_region"] in http.get("/v1/scenes/small").json()["region_labels"]
    assert res["region_scores"][res["view_region"]] == max(res["region_scores"].values())
    upload = http.post(
        "/v1/scenes/small/localize",
        files={"image": ("view.png", view_png, "image/png")},
        data={"top_k": "32"},
    )
    assert upload.status_code == 200, upload.text
    assert upload.json()["points"] == res["points"]


def test_localize_limits(http: httpx.Client) -> None:
    big = b"\x89PNG" + bytes(MAX_IMAGE_BYTES)
    assert_problem(
        http.post("/v1/scenes/small/localize", files={"image": ("big.png", big, "image/png")}), 413
    )
    assert_problem(
        http.post(
            "/v1/scenes/small/localize", json={"image_base64": base64.b64encode(big).decode()}
        ),
        413,
    )
    assert_problem(
        http.post("/v1/scenes/small/localize", files={"file": ("x.png", b"x", "image/png")}), 422
    )
    assert_problem(
        http.post(
            "/v1/scenes/small/localize", content=b"text", headers={"content-type": "text/plain"}
        ),
        415,
    )
    assert_problem(
        http.post(
            "/v1/scenes/small/localize",
            content=b'{"text": "x", "top_k": NaN}',
            headers={"content-type": "application/json"},
        ),
        422,
    )


# --- the map --------------------------------------------------------------------------------
def test_topomap_formats(http: httpx.Client, live: Live, topomap_doc: dict[str, Any]) -> None:
    on_disk = json.loads((live.store / "small" / "topomap.json").read_text())
    assert topomap_doc["schema_version"] == 3
    assert {v["id"] for v in topomap_doc["vertices"]} == {v["id"] for v in on_disk["vertices"]}
    assert {e["id"] for e in topomap_doc["edges"]} == {e["id"] for e in on_disk["edges"]}
    nl = http.get("/v1/scenes/small/topomap", params={"format": "node-link"}).json()
    assert {n["id"] for n in nl["nodes"]} == {v["id"] for v in topomap_doc["vertices"]}
    assert len(nl["links"]) == len(topomap_doc["edges"])
    assert_problem(http.get("/v1/scenes/small/topomap", params={"format": "xml"}), 422)


def test_vertex_and_edge(http: httpx.Client, topomap_doc: dict[str, Any]) -> None:
    v = topomap_doc["vertices"][-1]
    got = http.get(f"/v1/scenes/small/topomap/vertices/{v['id']}").json()
    assert got["class"] == v["class"] and got["bbox_center"] == v["bbox_center"]
    e = topomap_doc["edges"][0]
    got = http.get(f"/v1/scenes/small/topomap/edges/{e['id']}").json()
    assert (got["start_node"], got["end_node"], got["edge_type"]) == (
        e["start_node"],
        e["end_node"],
        e["edge_type"],
    )
    assert_problem(http.get("/v1/scenes/small/topomap/vertices/99999"), 404)
    assert_problem(http.get("/v1/scenes/small/topomap/edges/99999"), 404)
    assert_problem(http.get("/v1/scenes/small/topomap/vertices/-1"), 422)


def test_topomap_png(http: httpx.Client) -> None:
    r = http.get("/v1/scenes/small/topomap.png")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    img = Image.open(io.BytesIO(r.content))
    assert img.size[0] > 100 and img.size[1] > 100


# --- planning -------------------------------------------------------------------------------
def _components(doc: dict[str, Any]) -> dict[int, int]:
    """Region vertex -> component id of the region-entrance graph."""
    adj: dict[int, set[int]] = {
        v["id"]: set() for v in doc["vertices"] if v["node_type"] != "object"
    }
    for e in doc["edges"]:
        if e["edge_type"] == "region_entrance":
            adj[e["start_node"]].add(e["end_node"])
            adj[e["end_node"]].add(e["start_node"])
    comp: dict[int, int] = {}
    for start in adj:
        if start in comp:
            continue
        stack = [start]
        while stack:
            n = stack.pop()
            if n not in comp:
                comp[n] = start
                stack.extend(adj[n])
    return comp


@pytest.fixture(scope="module")
def plannable(live: Live) -> tuple[list[float], int, str]:
    """(start, goal object id, goal text) that the library plans in-process."""
    return find_plannable(live.state.registry.get("small"))


def test_plan_success(
    http: httpx.Client,
    live: Live,
    topomap_doc: dict[str, Any],
    plannable: tuple[list[float], int, str],
) -> None:
    start, goal, text = plannable
    r = http.post("/v1/scenes/small/plan", json={"start": start, "goal": goal})
    assert r.status_code == 200, r.text
    res = r.json()
    assert res["goal_vertex"] == goal and res["route"][-1]["id"] == goal
    assert res["route"][-1]["class"] == next(
        v["class"] for v in topomap_doc["vertices"] if v["id"] == goal
    )
    wps = np.array([[w["x"], w["y"]] for w in res["waypoints"]])
    assert len(wps) >= 2
    assert res["length"] == pytest.approx(
        float(np.linalg.norm(np.diff(wps, axis=0), axis=1).sum()), rel=1e-6, abs=1e-9
    )
    labels = topomap_doc["meta"]["region_labels"]
    assert all(w["region"] is None or w["region"] in labels for w in res["waypoints"])
    lib = live.state.registry.get("small").planner().plan(start, goal)
    assert res["length"] == pytest.approx(lib.length) and [s["id"] for s in res["route"]] == [
        s.id for s in lib.route
    ]
    by_text = http.post("/v1/scenes/small/plan", json={"start": start[:2], "goal": text})
    assert by_text.status_code == 200, by_text.text
    assert by_text.json()["goal_match"]["kind"] == "object"


def test_plan_errors(http: httpx.Client, topomap_doc: dict[str, Any]) -> None:
    regions = region_centres(topomap_doc)
    comp = _components(topomap_doc)
    pair = next(
        (
            (a, b)
            for a in regions
            for b in regions
            if comp[a["id"]] != comp[b["id"]] and a["class"] != b["class"]
        ),
        None,
    )
    if pair is not None:  # two regions no entrance joins
        body = assert_problem(
            http.post(
                "/v1/scenes/small/plan",
                json={"start": pair[0]["bbox_center"], "goal": pair[1]["id"]},
            ),
            422,
        )
        assert body["reason"] == "unreachable"
    start = regions[0]["bbox_center"]
    body = assert_problem(
        http.post("/v1/scenes/small/plan", json={"start": start, "goal": 99999}), 422
    )
    assert body["reason"] == "unknown_target"
    body = assert_problem(http.post("/v1/scenes/small/plan", json={"start": 99999, "goal": 0}), 422)
    assert body["reason"] == "unknown_start"
    assert_problem(
        http.post(
            "/v1/scenes/small/plan",
            content=b'{"start": [NaN, 0, 0], "goal": 0}',
            headers={"content-type": "application/json"},
        ),
        422,
    )
    assert_problem(http.post("/v1/scenes/small/plan", json={"start": [1, 2, 3, 4], "goal": 0}), 422)
    assert_problem(http.post("/v1/scenes/small/plan", json={"start": start, "goal": " "}), 422)


# --- body limits ----------------------------------------------------------------------------
def _raw_request(live: Live, head: bytes, body: bytes = b"") -> bytes:
    with socket.create_connection(("127.0.0.1", live.settings.port), timeout=10) as s:
        s.sendall(head + body)
        return read_response(s)


def test_413_before_the_body_is_read(live: Live) -> None:
    """Content-Length over the limit: 413 comes back although no byte of the body was sent."""
    head = (
        b"POST /v1/scenes/small/regions HTTP/1.1\r\nHost: x\r\n"
        b"Content-Type: application/json\r\n"
        + f"Content-Length: {MAX_BODY_BYTES + 1}\r\n\r\n".encode()
    )
    reply = _raw_request(live, head)
    status_line, _, rest = reply.partition(b"\r\n")
    assert status_line.split()[1] == b"413", reply[:200]
    assert b"application/problem+json" in rest
    assert json.loads(rest.split(b"\r\n\r\n", 1)[1])["status"] == 413


def test_413_for_a_streamed_body(http: httpx.Client) -> None:
    def chunks() -> Any:
        for _ in range(MAX_BODY_BYTES // 1_000_000 + 2):
            yield b" " * 1_000_000

    r = http.post(
        "/v1/scenes/small/regions", content=chunks(), headers={"content-type": "application/json"}
    )
    assert_problem(r, 413)
