"""The contract says what the server does (issue 24, item 13), on the real server: a 405 lists
every method of the path in ``Allow`` (RFC 9110 §15.5.6), ``HEAD`` answers on every GET route
with the GET's headers and no body (§9.3.2), ``DELETE`` of a finished job is a 409 every time,
and the limits the server enforces are in the OpenAPI document (so schema-valid requests are
not refused with 422 for reasons the schema hides)."""

from __future__ import annotations

import json
import re
import threading
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.service.live import Live, wait_until

OPENAPI = json.loads((Path(__file__).resolve().parents[2] / "openapi" / "openapi.json").read_text())
SCENE = "small"


def _methods(path: str) -> set[str]:
    ops = OPENAPI["paths"][path]
    return {m.upper() for m in ops if m in ("get", "post", "put", "delete", "patch")}


def _concrete(path: str, topomap_doc: dict[str, Any]) -> str:
    region = next(v["id"] for v in topomap_doc["vertices"] if v["node_type"] == "region")
    values = {
        "scene_id": SCENE,
        "vertex_id": str(region),
        "edge_id": str(topomap_doc["edges"][0]["id"]),
        "job_id": "abc123",
        "scan_id": "scan-nope",
    }
    return re.sub(r"\{(\w+)\}", lambda m: values[m.group(1)], path)


def test_405_lists_every_method_of_the_path(
    http: httpx.Client, topomap_doc: dict[str, Any]
) -> None:
    # the case: GET and POST /v1/scenes are two routes; OPTIONS said "Allow: GET"
    r = http.options("/v1/scenes")
    assert r.status_code == 405
    assert set(r.headers["allow"].split(", ")) == {"GET", "HEAD", "POST"}
    assert r.headers["content-type"].startswith("application/problem+json")
    assert r.json()["status"] == 405 and "POST" in r.json()["detail"]
    for path in OPENAPI["paths"]:
        documented = _methods(path)
        url = _concrete(path, topomap_doc)
        r = http.request("PATCH", url)
        assert r.status_code == 405, (path, r.status_code)
        allowed = set(r.headers["allow"].split(", "))
        want = documented | ({"HEAD"} if "GET" in documented else set())
        assert allowed == want, (path, allowed, want)


def test_head_works_on_every_get_route(http: httpx.Client, topomap_doc: dict[str, Any]) -> None:
    for path, ops in OPENAPI["paths"].items():
        if "get" not in ops or path.endswith("/events"):
            continue  # the event stream is checked below
        params = {"since": "0"} if path.endswith("/changes") else None
        url = _concrete(path, topomap_doc)
        got = http.get(url, params=params)
        head = http.head(url, params=params)
        assert head.status_code == got.status_code, (path, head.status_code, got.status_code)
        assert head.content == b"", path
        assert head.headers.get("content-type") == got.headers.get("content-type"), path
        if "etag" in got.headers:
            assert head.headers["etag"] == got.headers["etag"], path


def test_head_of_an_event_stream_ends(http: httpx.Client) -> None:
    """HEAD of the SSE route answers its headers and ends (no body, no hang)."""
    events = [p for p in OPENAPI["paths"] if p.endswith("/events") and "get" in OPENAPI["paths"][p]]
    assert events
    for path in events:
        r = http.head(path.replace("{scene_id}", SCENE), timeout=30)
        assert r.status_code == 200 and r.content == b""
        assert r.headers["content-type"].startswith("text/event-stream")


def test_delete_of_a_finished_job_is_409_each_time(live: Live, http: httpx.Client) -> None:
    jobs = live.state.jobs
    done = jobs.submit("build", "zz-contract-done", lambda ctx: {})
    wait_until(lambda: jobs.get(done.id).state == "succeeded", 30)
    for _ in range(2):
        r = http.delete(f"/v1/jobs/{done.id}")
        assert r.status_code == 409, r.text
        assert r.json()["state"] == "succeeded" and "finished" in r.json()["detail"]

    release = threading.Event()

    def wait(ctx: Any) -> dict[str, Any]:
        while not release.wait(0.05):
            ctx.check()
        return {}

    running = jobs.submit("build", "zz-contract-run", wait)
    try:
        wait_until(lambda: jobs.get(running.id).state == "running", 30)
        assert http.delete(f"/v1/jobs/{running.id}").status_code == 202
        wait_until(lambda: jobs.get(running.id).state == "cancelled", 30)
        again = http.delete(f"/v1/jobs/{running.id}")  # was 202 again and again
        assert again.status_code == 409 and again.json()["state"] == "cancelled"
    finally:
        release.set()
    doc = OPENAPI["paths"]["/v1/jobs/{job_id}"]["delete"]["responses"]
    assert "409" in doc and "finished" in doc["409"]["description"]


def _param(path: str, method: str, name: str) -> dict[str, Any]:
    for p in OPENAPI["paths"][path][method]["parameters"]:
        if p["name"] == name:
            return p["schema"]
    raise AssertionError(f"{method} {path} has no parameter {name}")


def _schema(name: str) -> dict[str, Any]:
    return OPENAPI["components"]["schemas"][name]


def _branches(s: dict[str, Any]) -> list[dict[str, Any]]:
    return s.get("anyOf", [s])


def test_the_limits_are_in_the_schema() -> None:
    depth = _param("/v1/scenes/{scene_id}/topomap/vertices/{vertex_id}/neighbors", "get", "depth")
    assert depth["maximum"] == 5
    cursor = next(
        b
        for b in _branches(_param("/v1/scenes/{scene_id}/topomap/vertices", "get", "cursor"))
        if b.get("type") == "string"
    )
    assert "pattern" in cursor
    plan = _schema("PlanRequest")["properties"]
    goal_int = next(b for b in _branches(plan["goal"]) if b.get("type") == "integer")
    assert goal_int["minimum"] == 0
    goal_text = next(b for b in _branches(plan["goal"]) if b.get("type") == "string")
    assert goal_text["minLength"] == 1 and goal_text["pattern"]
    image = next(
        b
        for b in _branches(_schema("LocalizeRequest")["properties"]["image_base64"])
        if b.get("type") == "string"
    )
    assert image["minLength"] >= 4 and image["contentEncoding"] == "base64"
    frame = _schema("FrameIn")["properties"]
    assert "pattern" in frame["rgb_base64"] and "pattern" in frame["depth_base64"]
    k = _param("/v1/scenes/{scene_id}/topomap/vertices", "get", "k")
    assert k  # described below: only with near
    vq = OPENAPI["paths"]["/v1/scenes/{scene_id}/topomap/vertices"]["get"]["parameters"]
    k_doc = next(p for p in vq if p["name"] == "k").get("description", "")
    assert "near" in k_doc


@pytest.mark.parametrize(
    ("url", "status"),
    [
        ("/v1/scenes/small/topomap/vertices/0/neighbors?depth=8140724", 422),  # schema: max 5
        ("/v1/scenes/small/topomap/changes?since=98", 409),  # ahead of the map's revision
        ("/v1/scenes/small/topomap/vertices?cursor=garbage", 404),  # a page we never issued
        ("/v1/scenes/small/topomap/edges?cursor=garbage", 404),
        ("/v1/scenes/small/topomap/vertices?region=ballroom", 404),  # no such region
    ],
)
def test_schema_valid_but_impossible_requests_get_a_documented_status(
    http: httpx.Client, url: str, status: int
) -> None:
    r = http.get(url)
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")


def test_contents_of_a_vertex_that_is_not_a_region_is_404(
    http: httpx.Client, topomap_doc: dict[str, Any]
) -> None:
    for kind in ("entrance", "object"):
        v = next((v for v in topomap_doc["vertices"] if v["node_type"] == kind), None)
        if v is None:
            continue
        r = http.get(f"/v1/scenes/{SCENE}/regions/{v['id']}/contents")
        assert r.status_code == 404 and f"is a {kind}" in r.json()["detail"], r.text


def test_plan_goal_below_zero_and_empty_base64_are_refused_by_the_schema(
    http: httpx.Client,
) -> None:
    r = http.post(f"/v1/scenes/{SCENE}/plan", json={"start": [1.0, 1.0, 1.0], "goal": -3})
    assert r.status_code == 422  # schema: minimum 0 (a generated client knows it)
    for bad in ("", "not base64!", "abc"):
        r = http.post(f"/v1/scenes/{SCENE}/localize", json={"image_base64": bad})
        assert r.status_code == 422 and r.json()["errors"][0]["loc"][-1] == "image_base64"
