"""Operability over real HTTP: ``/metrics`` (Prometheus text format), request ids, JSON logs,
scene preloading at start and readiness, per-scene loading that never blocks other scenes,
the 500 / 503 responses in the OpenAPI document, and no open mutations beyond loopback."""

from __future__ import annotations

import asyncio
import json
import logging
import os
import shutil
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families
from pydantic import ValidationError

from tests.service.live import (
    Live,
    free_port,
    serve_refused,
    serving,
    serving_store,
    wait_process_ready,
    wait_until,
)
from topofield_service.app import create_app
from topofield_service.logs import REQUEST_ID, JsonFormatter, RequestIdFilter
from topofield_service.settings import Settings

REPO = Path(__file__).resolve().parents[2]


def scrape(http: httpx.Client) -> dict[str, dict[tuple[tuple[str, str], ...], float]]:
    """``/metrics`` parsed: sample name -> labels -> value."""
    r = http.get("/metrics")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/plain")
    out: dict[str, dict[tuple[tuple[str, str], ...], float]] = {}
    for family in text_string_to_metric_families(r.text):
        for s in family.samples:
            out.setdefault(s.name, {})[tuple(sorted(s.labels.items()))] = s.value
    return out


def labels(**kw: str) -> tuple[tuple[str, str], ...]:
    return tuple(sorted(kw.items()))


# --- /metrics --------------------------------------------------------------------------------
def test_metrics_count_requests_by_route_template(live: Live, http: httpx.Client) -> None:
    key = labels(method="POST", route="/v1/scenes/{scene_id}/regions", status="200")
    before = scrape(http).get("topofield_http_requests_total", {}).get(key, 0.0)
    for _ in range(3):
        assert (
            http.post("/v1/scenes/small/regions", json={"points": [[1, 1, 1]]}).status_code == 200
        )
    assert http.get("/v1/scenes/no-such-scene").status_code == 404
    assert http.get("/no/such/path/123").status_code == 404
    m = scrape(http)
    counts = m["topofield_http_requests_total"]
    assert counts[key] == before + 3
    # route templates, never raw paths: the unknown scene counts under its template
    assert counts[labels(method="GET", route="/v1/scenes/{scene_id}", status="404")] >= 1
    assert counts[labels(method="GET", route="<unmatched>", status="404")] >= 1
    assert not any("small" in dict(k)["route"] or "123" in dict(k)["route"] for k in counts)
    lat = labels(method="POST", route="/v1/scenes/{scene_id}/regions")
    assert m["topofield_http_request_duration_seconds_count"][lat] >= 3
    inf = tuple(sorted((*lat, ("le", "+Inf"))))
    assert m["topofield_http_request_duration_seconds_bucket"][inf] >= 3
    # the service's state
    assert m["topofield_scenes_loaded"][()] >= 1
    assert m["topofield_scene_memory_bytes"][labels(scene="small")] > 0
    assert m["process_resident_memory_bytes"][()] > 10e6
    jobs = m["topofield_jobs"]
    assert set(jobs) == {
        labels(state=s) for s in ("queued", "running", "succeeded", "failed", "cancelled")
    }
    assert sum(jobs.values()) == len(live.state.jobs.list())


def test_metrics_count_zenoh_queries(zclient: Any, http: httpx.Client) -> None:
    before = scrape(http).get("topofield_zenoh_queries_total", {}).get(labels(kind="regions"), 0)
    zclient.regions("small", [[1.0, 1.0, 1.0]])
    after = scrape(http)["topofield_zenoh_queries_total"][labels(kind="regions")]
    assert after == before + 1


def test_each_app_has_its_own_metrics(tmp_path: Path) -> None:
    a = create_app(Settings(store_path=tmp_path / "a"))
    b = create_app(Settings(store_path=tmp_path / "b"))
    assert a.state.metrics.registry is not b.state.metrics.registry
    a.state.metrics.observe("GET", "/healthz", 200, 0.001)
    text = b.state.metrics.render().decode()
    assert 'route="/healthz"' not in text


# --- request ids -----------------------------------------------------------------------------
def test_request_id_is_echoed_or_generated(http: httpx.Client) -> None:
    sent = http.get("/healthz", headers={"X-Request-ID": "client-id-42"})
    assert sent.headers["x-request-id"] == "client-id-42"
    made = http.get("/healthz")
    rid = made.headers["x-request-id"]
    assert len(rid) == 32 and int(rid, 16) >= 0  # uuid4 hex
    assert http.get("/healthz").headers["x-request-id"] != rid
    for bad in ("x" * 129, "has space", "tab\there"):
        r = http.get("/healthz", headers={"X-Request-ID": bad})
        assert r.headers["x-request-id"] != bad and len(r.headers["x-request-id"]) == 32
    # errors carry it too
    err = http.get("/v1/scenes/no-such-scene", headers={"X-Request-ID": "err-1"})
    assert err.status_code == 404 and err.headers["x-request-id"] == "err-1"


def test_request_id_reaches_the_query_workers(live: Live) -> None:
    async def go() -> str | None:
        REQUEST_ID.set("worker-check")
        return await live.state.run(REQUEST_ID.get)

    assert asyncio.run(go()) == "worker-check"


@pytest.fixture
def records() -> Iterator[list[logging.LogRecord]]:
    """Records of the topofield_service loggers, with the request id filter applied."""
    got: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            got.append(record)

    handler = Keep(logging.DEBUG)
    handler.addFilter(RequestIdFilter())
    lg = logging.getLogger("topofield_service")
    level = lg.level
    lg.addHandler(handler)
    lg.setLevel(logging.INFO)
    try:
        yield got
    finally:
        lg.removeHandler(handler)
        lg.setLevel(level)


def test_lazy_load_log_lines_carry_the_request_id(
    scene_store: Path, tmp_path: Path, records: list[logging.LogRecord]
) -> None:
    """A scene loaded by a request (preloading off) logs on the load thread, with the id."""
    shutil.copytree(scene_store, tmp_path / "store")
    with serving_store(tmp_path) as base, httpx.Client(base_url=base, timeout=60) as c:
        port = int(base.rsplit(":", 1)[1])
        r = c.post(
            "/v1/scenes/small/regions",
            json={"points": [[1, 1, 1]]},
            headers={"X-Request-ID": "lazy-load-7"},
        )
        assert r.status_code == 200, r.text
    loaded = [x for x in records if x.getMessage().startswith("loaded scene small")]
    # logged on a worker thread (not the event loop's), where the request's context was copied
    assert len(loaded) == 1 and loaded[0].threadName != f"uvicorn-{port}"
    assert loaded[0].request_id == "lazy-load-7"  # type: ignore[attr-defined]
    line = json.loads(JsonFormatter().format(loaded[0]))
    assert line["request_id"] == "lazy-load-7" and line["logger"] == "topofield_service.registry"


def test_serve_json_logs(scene_store: Path, tmp_path: Path) -> None:
    """``topofield serve`` with TOPOFIELD_LOG_FORMAT=json: every line on stderr is a JSON
    object; the access line and the lazy load's line carry the request's id."""
    store = tmp_path / "store"
    shutil.copytree(scene_store, store)
    port = free_port()
    env = {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "TOPOFIELD_LOG_FORMAT": "json",
        "TOPOFIELD_PRELOAD_SCENES": "",
    }
    cmd = [sys.executable, "-m", "topofield.cli", "serve", "--store", str(store)]
    cmd += ["--port", str(port), "--access-log"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    base = f"http://127.0.0.1:{port}"

    def alive() -> None:
        assert proc.poll() is None, proc.communicate()

    try:
        wait_process_ready(base, alive)
        r = httpx.post(
            f"{base}/v1/scenes/small/regions",
            json={"points": [[1, 1, 1]]},
            headers={"X-Request-ID": "json-log-1"},
            timeout=240,  # the scene and its encoders load on this request (a loaded machine)
        )
        assert r.status_code == 200, r.text
        assert httpx.get(f"{base}/nope", timeout=10).status_code == 404
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=60)
    lines = [json.loads(line) for line in err.decode().splitlines() if line.strip()]
    assert lines and all(
        {"time", "level", "logger", "message", "request_id"} <= set(x) for x in lines
    )
    access = [x for x in lines if x["logger"] == "topofield_service.access"]
    mine = [x for x in access if x["request_id"] == "json-log-1"]
    assert len(mine) == 1
    assert mine[0]["method"] == "POST" and mine[0]["path"] == "/v1/scenes/small/regions"
    assert mine[0]["status"] == 200 and mine[0]["duration_ms"] > 0
    assert any(x["status"] == 404 and len(x["request_id"]) == 32 for x in access)
    load = [x for x in lines if x["message"].startswith("loaded scene small")]
    assert [x["request_id"] for x in load] == ["json-log-1"]
    assert any(x["logger"].startswith("uvicorn") for x in lines)  # uvicorn's own lines too


# --- preload and readiness -------------------------------------------------------------------
def _store_of(scene_store: Path, root: Path, updated: dict[str, str]) -> Path:
    """A store with copies of "small" under the ids of ``updated``, with those timestamps."""
    store = root / "store"
    store.mkdir(parents=True)
    for sid, when in updated.items():
        shutil.copytree(scene_store / "small", store / sid)
        m = json.loads((store / sid / "manifest.json").read_text())
        m["scene_id"], m["updated"] = sid, when
        (store / sid / "manifest.json").write_text(json.dumps(m))
    return store


@pytest.fixture(scope="module")
def three_scenes(scene_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _store_of(
        scene_store,
        tmp_path_factory.mktemp("three"),
        {
            "old": "2024-01-01T00:00:00+00:00",
            "newest": "2026-03-01T00:00:00+00:00",
            "middle": "2025-06-01T00:00:00+00:00",
        },
    )


@contextmanager
def _served(store: Path, **kw: Any) -> Iterator[tuple[Any, httpx.Client]]:
    """The app over ``store`` served (not waiting to be ready) and a client of it."""
    app = create_app(Settings(store_path=store, port=free_port(), **kw))
    with serving(app, ready=False) as base, httpx.Client(base_url=base, timeout=60) as c:
        yield app, c


def test_preload_most_recent_scenes_within_the_count(three_scenes: Path) -> None:
    with _served(three_scenes, max_loaded_scenes=2) as (app, c):
        body = wait_until(lambda: (r := c.get("/readyz")).status_code == 200 and r.json(), 120)
        assert body["checks"]["preload"] == "ok"
        # no query was made: the preload loaded the two most recently updated scenes
        assert list(app.state.topofield.registry.loaded()) == ["newest", "middle"]
        listed = {s["scene_id"]: s["loaded"] for s in c.get("/v1/scenes").json()["scenes"]}
        assert listed == {"newest": True, "middle": True, "old": False}


def test_preload_stops_at_the_memory_budget(three_scenes: Path) -> None:
    files = json.loads((three_scenes / "old" / "manifest.json").read_text())["files"]
    one = sum(files[n]["size"] for n in ("field.safetensors", "index.safetensors"))
    with _served(three_scenes, memory_budget_mb=1.5 * one / (1 << 20)) as (app, c):
        wait_until(lambda: c.get("/readyz").status_code == 200, 120)
        assert list(app.state.topofield.registry.loaded()) == ["newest"]


def test_readyz_says_what_failed_to_preload(three_scenes: Path) -> None:
    with _served(three_scenes, preload_scenes="middle,missing") as (app, c):
        r = wait_until(
            lambda: (x := c.get("/readyz")).json()["checks"]["preload"].startswith("cannot") and x,
            120,
        )
        assert r.status_code == 503 and r.json()["ready"] is False
        assert "missing" in r.json()["checks"]["preload"]
        assert "middle" in app.state.topofield.registry.loaded()


def test_preloading_off(three_scenes: Path) -> None:
    with _served(three_scenes, preload_scenes="") as (app, c):
        r = c.get("/readyz")
        assert r.status_code == 200 and "preload" not in r.json()["checks"]
        assert app.state.topofield.registry.loaded() == {}


class _WatchedLock:
    """An RLock that records when a thread other than its holder starts to wait for it."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self.waited = threading.Event()

    def acquire(self, blocking: bool = True, timeout: float = -1) -> bool:
        if self._lock.acquire(blocking=False):
            return True
        if not blocking:
            return False
        self.waited.set()  # held by another thread: this one now blocks on it
        return self._lock.acquire(True, timeout)

    def release(self) -> None:
        self._lock.release()

    def __enter__(self) -> bool:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def test_loading_one_scene_does_not_block_another(three_scenes: Path) -> None:
    """While scene "old" loads (its per-scene guard held, as a load or a rebuild's swap holds
    it), queries on the loaded scene "newest" answer."""
    pts = {"points": [[1, 1, 1]]}
    done: dict[str, httpx.Response] = {}
    with _served(three_scenes, preload_scenes="newest") as (app, c):
        state, url = app.state.topofield, c.base_url  # the blocked request: a client of its own
        wait_until(lambda: c.get("/readyz").status_code == 200, 120)
        guard = _WatchedLock()  # the guard the registry's load of "old" takes
        with state.store._guards_lock:
            assert "old" not in state.store._guards
            state.store._guards["old"] = guard  # type: ignore[assignment]
        assert state.store.guard("old") is guard
        with guard:
            waiting = threading.Thread(
                target=lambda: done.update(
                    old=httpx.post(url.join("/v1/scenes/old/regions"), json=pts, timeout=120)
                )
            )
            waiting.start()
            # the request for "old" is blocked on the held guard before "newest" is asked
            wait_until(guard.waited.is_set, 120)
            assert "old" not in done and "old" not in state.registry.loaded()
            for _ in range(3):
                r = c.post("/v1/scenes/newest/regions", json=pts, timeout=30)
                assert r.status_code == 200, r.text
                assert c.get("/v1/scenes/newest/topomap", timeout=30).status_code == 200
            assert "old" not in done  # still waiting for its load
        waiting.join(120)
        assert done["old"].status_code == 200
        assert "old" in state.registry.loaded()


# --- the OpenAPI document --------------------------------------------------------------------
def test_every_operation_documents_500_and_503(http: httpx.Client) -> None:
    doc = http.get("/openapi.json").json()
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            for status in ("500", "503"):
                content = op["responses"].get(status, {}).get("content", {})
                assert "application/problem+json" in content, (method, path, status)


# --- no open mutations beyond loopback -------------------------------------------------------
@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.20", "example.org"])
def test_open_mutations_beyond_loopback_are_refused(host: str, tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="TOPOFIELD_ALLOW_OPEN_MUTATIONS"):
        Settings(store_path=tmp_path / "s", host=host)
    assert Settings(store_path=tmp_path / "s", host=host, api_token="a-long-token-1234")
    assert Settings(store_path=tmp_path / "s", host=host, allow_open_mutations=True)


@pytest.mark.parametrize("host", ["127.0.0.1", "127.3.4.5", "::1", "[::1]", "localhost"])
def test_loopback_needs_no_token(host: str, tmp_path: Path) -> None:
    assert Settings(store_path=tmp_path / "s", host=host).loopback


def test_serve_refuses_open_mutations(tmp_path: Path) -> None:
    env = {**os.environ, "TOPOFIELD_STORE_PATH": str(tmp_path)}
    env.pop("TOPOFIELD_API_TOKEN", None)
    env.pop("TOPOFIELD_ALLOW_OPEN_MUTATIONS", None)
    err = serve_refused("--host", "0.0.0.0", env=env)
    assert "no api_token is set" in err and "TOPOFIELD_ALLOW_OPEN_MUTATIONS" in err


def test_open_mutations_opt_in_warns(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Opted in: the service starts (here served on loopback) and warns at start."""
    caplog.set_level(logging.WARNING, logger="topofield_service")
    settings = Settings(
        store_path=tmp_path / "s", host="0.0.0.0", port=free_port(), allow_open_mutations=True
    )
    with serving(settings, ready=False) as base:
        r = httpx.post(f"{base}/v1/scenes", json={"scene_id": "x"}, timeout=30)
        assert r.status_code == 422  # no token needed: past auth, refused for having no source
    assert any("without an API token" in r.getMessage() for r in caplog.records)
