"""The API for dashboards, over real HTTP: ETags and 304s, CORS (off by default, on for the
configured origins), ``/docs`` and ``/redoc`` with local assets only, and the server-sent
events stream (hello, robot poses from zenoh, jobs, heartbeats, the time limit, clean
disconnects, bounded queues)."""

from __future__ import annotations

import asyncio
import json
import re
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.service.live import Live, serving_store, wait_until
from tests.zenoh_wait import wait_for_subscriber
from topofield.store import SceneStore
from topofield_service.etags import bundle_tag
from topofield_service.events import EventHub
from topofield_service.jobs import JobContext
from topofield_service.settings import Settings

ORIGIN = "http://dash.example.org"
TAGGED = [
    "/v1/scenes",
    "/v1/scenes/small",
    "/v1/scenes/small/topomap",
    "/v1/scenes/small/topomap?format=node-link",
    "/v1/scenes/small/topomap.png",
    "/v1/scenes/small/occupancy",
    "/v1/scenes/small/occupancy.png",
]


def sse_events(lines: Iterator[str], until: str, limit: int = 10_000) -> list[dict[str, Any]]:
    """Parse an SSE stream (``event`` / ``data`` / comments) until an event named ``until``."""
    out: list[dict[str, Any]] = []
    cur: dict[str, Any] = {}
    for i, line in enumerate(lines):
        if i > limit:
            break
        if line.startswith(":"):
            out.append({"comment": line[1:].strip()})
        elif line.startswith("event: "):
            cur["event"] = line[7:]
        elif line.startswith("data: "):
            cur["data"] = json.loads(line[6:])
        elif line.startswith("retry: "):
            cur["retry"] = int(line[7:])
        elif line == "" and cur:
            out.append(cur)
            if cur.get("event") == until:
                return out
            cur = {}
    return out


@pytest.fixture(scope="module")
def cors_service(scene_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A second real service with CORS on for ``ORIGIN`` and short event-stream timings."""
    root = tmp_path_factory.mktemp("cors")
    shutil.copytree(scene_store, root / "store")
    events = {"events_heartbeat_s": 0.2, "events_max_seconds": 1.0}
    with serving_store(root, cors_allow_origins=[ORIGIN], **events) as base:
        yield base


@pytest.mark.parametrize("url", TAGGED)
def test_etag_then_304(http: httpx.Client, url: str) -> None:
    r = http.get(url)
    assert r.status_code == 200, r.text
    tag = r.headers["etag"]
    assert re.fullmatch(r'"[0-9a-f]{32}"', tag)
    again = http.get(url, headers={"If-None-Match": tag})
    assert again.status_code == 304 and again.content == b""
    assert again.headers["etag"] == tag
    assert http.get(url, headers={"If-None-Match": f'"x", W/{tag}'}).status_code == 304
    other = http.get(url, headers={"If-None-Match": '"0123"'})
    assert other.status_code == 200 and other.content == r.content


def test_tags_differ_between_representations(http: httpx.Client) -> None:
    tags = [http.get(u).headers["etag"] for u in TAGGED[2:]]
    assert len(set(tags)) == len(tags)


def test_map_tag_changes_with_content_and_with_a_recreated_scene(tmp_path: Path) -> None:
    store = SceneStore(tmp_path / "store")
    first = store.write("s", {"topomap.json": b'{"a": 1}'}, {})
    t1 = bundle_tag(first, (0, 1), "topofield")
    assert bundle_tag(store.open("s"), (0, 1), "topofield") == t1  # stable while unchanged
    assert bundle_tag(first, (0, 2), "topofield") != t1  # the map in memory moved on
    assert bundle_tag(first, (0, 1), "png") != t1
    second = store.write("s", {"topomap.json": b'{"a": 2}'}, {})
    assert bundle_tag(second, (0, 1), "topofield") != t1
    seen = {t1, bundle_tag(second, (0, 1), "topofield")}
    for _ in range(3):  # deleted and written again with the same content, at once
        store.delete("s")
        again = store.write("s", {"topomap.json": b'{"a": 1}'}, {})
        tag = bundle_tag(again, (0, 1), "topofield")
        assert tag not in seen
        seen.add(tag)


def test_cors_is_off_by_default(http: httpx.Client) -> None:
    r = http.get("/v1/scenes", headers={"Origin": ORIGIN})
    assert r.status_code == 200 and "access-control-allow-origin" not in r.headers
    pre = http.options(
        "/v1/scenes",
        headers={"Origin": ORIGIN, "Access-Control-Request-Method": "GET"},
    )
    assert "access-control-allow-origin" not in pre.headers


def test_cors_allows_the_configured_origins_only(cors_service: str) -> None:
    with httpx.Client(base_url=cors_service, timeout=30) as c:
        r = c.get("/v1/scenes/small", headers={"Origin": ORIGIN})
        assert r.headers["access-control-allow-origin"] == ORIGIN
        assert "etag" in r.headers["access-control-expose-headers"].lower()
        pre = c.options(
            "/v1/scenes/small/topomap",
            headers={
                "Origin": ORIGIN,
                "Access-Control-Request-Method": "GET",
                "Access-Control-Request-Headers": "if-none-match, authorization",
            },
        )
        assert pre.status_code == 200
        assert pre.headers["access-control-allow-origin"] == ORIGIN
        denied = c.options(
            "/v1/scenes/small/topomap",
            headers={"Origin": "http://evil.example", "Access-Control-Request-Method": "GET"},
        )
        assert denied.status_code == 400 and "access-control-allow-origin" not in denied.headers
        other = c.get("/v1/scenes", headers={"Origin": "http://evil.example"})
        assert "access-control-allow-origin" not in other.headers


def test_cors_setting_refuses_a_non_origin() -> None:
    with pytest.raises(ValueError, match="not an origin"):
        Settings(cors_allow_origins=["dash.example.org/path"])
    assert Settings(
        cors_allow_origins="http://a.example, https://b.example:8443"
    ).cors_allow_origins == [
        "http://a.example",
        "https://b.example:8443",
    ]


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_work_offline(http: httpx.Client, page: str) -> None:
    r = http.get(page)
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    urls = re.findall(r'(?:src|href)="([^"]+)"', r.text) + re.findall(r"url: '([^']+)'", r.text)
    urls += re.findall(r'spec-url="([^"]+)"', r.text)
    assert urls, r.text
    for u in urls:
        assert u.startswith("/"), f"{page} loads {u} from elsewhere"
        got = http.get(u)
        assert got.status_code == 200, u
        assert len(got.content) > 1000, u
        if u.endswith(".js"):  # the scripts fetch nothing from elsewhere either
            assert not re.findall(rb"https://cdn[\w.-]*/[^\"' )]*\.(?:svg|png|js|css)", got.content)
    assert "cdn" not in r.text.lower() and "fonts.googleapis" not in r.text


def test_events_404_for_an_unknown_scene(http: httpx.Client) -> None:
    r = http.get("/v1/scenes/no-such-scene/events")
    assert r.status_code == 404
    assert r.headers["content-type"].startswith("application/problem+json")


def test_events_deliver_a_robot_pose_and_a_job(
    live: Live, zclient: Any, topomap_doc: dict[str, Any]
) -> None:
    region = next(v for v in topomap_doc["vertices"] if v["node_type"] == "region")
    x, y, z = region["bbox_center"]
    hub = live.state.events
    with (
        httpx.Client(base_url=live.base_url, timeout=30) as c,
        c.stream("GET", "/v1/scenes/small/events") as r,
    ):
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        lines = r.iter_lines()
        hello = sse_events(lines, "hello")
        assert hello[0]["retry"] == 1000
        assert hello[-1]["data"]["scene_id"] == "small"
        assert hello[-1]["data"]["revision"] == live.state.registry.get("small").revision
        wait_for_subscriber(zclient.session, "topofield/small/robot/web1/pose")
        zclient.publish_pose("small", "web1", position=[x, y, z], stamp=3.0)
        robot = sse_events(lines, "robot")[-1]["data"]
        assert robot["robot"] == "web1" and robot["stamp"] == 3.0
        want = c.post("/v1/scenes/small/regions", json={"points": [[x, y, z]]}).json()
        assert robot["region"] == want["region"][0] and robot["vertex"] == want["vertex"][0]

        def work(ctx: JobContext) -> dict[str, Any]:
            ctx.progress("half", 0.5)
            return {"done": True}

        job = live.state.jobs.submit("update", "small", work)
        states: list[str] = []
        while "succeeded" not in states:
            ev = sse_events(lines, "job")[-1]["data"]
            assert ev["id"] == job.id
            states.append(ev["state"])
        assert states[0] in ("queued", "running") and states[-1] == "succeeded"
        assert hub.subscribers("small") >= 1
    # the client went: its stream is gone from the hub
    wait_until(lambda: hub.subscribers("small") == 0, 10)


def test_events_heartbeat_and_time_limit(cors_service: str) -> None:
    with (
        httpx.Client(base_url=cors_service, timeout=30) as c,
        c.stream("GET", "/v1/scenes/small/events") as r,
    ):
        got = sse_events(r.iter_lines(), "bye")
    named = [e["event"] for e in got if "event" in e]
    assert named[0] == "hello" and named[-1] == "bye"
    assert any("comment" in e and e["comment"].startswith("heartbeat") for e in got)
    assert got[-1]["event"] == "bye"


def test_event_queues_are_bounded() -> None:
    async def go() -> tuple[int, int, list[str]]:
        hub = EventHub(queue_size=8)
        hub.bind(asyncio.get_running_loop())
        sub = hub.subscribe("s")
        for i in range(50):
            hub.publish("s", "robot", {"robot": "r", "i": i})
        await asyncio.sleep(0)
        wait = 0
        while hub.published < 50 and wait < 1000:  # the loop delivers them
            await asyncio.sleep(0)
            wait += 1
        size, dropped = sub.queue.qsize(), sub.dropped
        first = [sub.queue.get_nowait() for _ in range(size)]
        return size, dropped, first

    size, dropped, kept = asyncio.run(go())
    assert size == 8 and dropped == 42
    assert '"i":42' in kept[0] and '"i":49' in kept[-1]  # the newest are kept
