"""Who may change what: with an API token configured, every mutating route of the app
(enumerated from the app itself, so a new route cannot be forgotten) refuses a missing token
(401 with a bare ``Bearer`` challenge) and a wrong one (401, ``error="invalid_token"``, RFC 6750
§3.1); reads stay open unless ``protect_reads``; the token is compared
with ``hmac.compare_digest`` and appears in no log and no response. Scene ids and scan paths
stay inside the store and the allowed scan root (``..``, absolute paths, symlinks out,
``%2e%2e``, NUL bytes, slashes, unicode, a trailing newline)."""

from __future__ import annotations

import hmac
import json
import logging
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import fastapi.routing
import httpx
import pytest
from fastapi.routing import APIRoute

from tests.robustness.service import STATS, TOKEN, Served, blocked_jobs, start_service
from tests.robustness.test_fuzz_http import OPERATIONS, is_mutating
from topofield.errors import InputError
from topofield.store import validate_scene_id
from topofield_service.app import create_app
from topofield_service.settings import Settings

WRITE_METHODS = {"POST", "PUT", "PATCH", "DELETE"}
QUERY_ROUTES = {
    "/v1/scenes/{scene_id}/regions",
    "/v1/scenes/{scene_id}/regions/npy",
    "/v1/scenes/{scene_id}/objects",
    "/v1/scenes/{scene_id}/localize",
    "/v1/scenes/{scene_id}/localize/image",
    "/v1/scenes/{scene_id}/plan",
    "/v1/scenes/{scene_id}/topomap/search",
}
"""POST routes that only read (queries); every other POST / PUT / PATCH / DELETE mutates."""
OPEN_ALWAYS = {"/healthz", "/readyz"}
WRONG = "wrong-token-0123456789"
FILL = {
    "scene_id": "small",
    "job_id": "0123abcd",
    "vertex_id": "0",
    "edge_id": "0",
    "scan_id": "0123abcd",
}


def app_routes() -> list[tuple[str, str]]:
    """(method, path template) of every API route of the app, included routers' too."""
    app = create_app(Settings(store_path=Path("/nonexistent-store-for-routes")))
    # FastAPI >= 0.16x keeps included routers lazily: resolve them to routes with their prefix
    contexts = getattr(fastapi.routing, "iter_route_contexts", None)
    routes = list(contexts(app.routes)) if contexts is not None else list(app.routes)
    out = []
    for route in routes:
        original = getattr(route, "original_route", route)
        if isinstance(original, APIRoute):
            out += [(m, route.path) for m in sorted(route.methods) if m != "HEAD"]
    return sorted(out)


ROUTES = app_routes()
MUTATING = [
    (m, p) for m, p in ROUTES if m in WRITE_METHODS and not (m == "POST" and p in QUERY_ROUTES)
]
READS = [r for r in ROUTES if r not in MUTATING]


def fill(path: str, **values: str) -> str:
    return re.sub(r"\{(\w+)\}", lambda m: {**FILL, **values}[m.group(1)], path)


def send(http: httpx.Client, method: str, url: str, token: str | None) -> httpx.Response:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    kw: dict[str, Any] = {"json": {}} if method in ("POST", "PUT", "PATCH") else {}
    return http.request(method, url, headers=headers, **kw)


def test_the_mutating_routes_are_the_documented_ones() -> None:
    assert len(ROUTES) >= 18
    documented = {label for label, op in OPERATIONS.items() if is_mutating(op)}
    assert {f"{m} {p}" for m, p in MUTATING} == documented
    assert ("POST", "/v1/scenes") in MUTATING and ("DELETE", "/v1/jobs/{job_id}") in MUTATING


@pytest.mark.parametrize(("method", "path"), MUTATING)
def test_mutating_route_needs_the_token(
    robust: Served, rhttp: httpx.Client, method: str, path: str
) -> None:
    url = fill(path)
    missing = send(rhttp, method, url, None)
    assert missing.status_code == 401, missing.text
    assert missing.headers["www-authenticate"] == "Bearer"
    assert missing.headers["content-type"].startswith("application/problem+json")
    wrong = send(rhttp, method, url, WRONG)
    assert wrong.status_code == 401, wrong.text
    assert wrong.headers["www-authenticate"] == 'Bearer error="invalid_token"'
    near = send(rhttp, method, url, TOKEN[:-1] + ("x" if TOKEN[-1] != "x" else "y"))
    assert near.status_code == 401  # one character off
    longer = send(rhttp, method, url, TOKEN + "0")
    assert longer.status_code == 401  # a prefix match is no match
    basic = rhttp.request(method, url, headers={"Authorization": f"Basic {TOKEN}"})
    assert basic.status_code == 401
    # the right token gets past the check (on a scene that does not exist: nothing changes)
    right = send(rhttp, method, fill(path, scene_id="no-such-scene"), TOKEN)
    assert right.status_code not in (401, 403), right.text
    for r in (missing, wrong, near, longer, basic, right):
        assert TOKEN not in r.text and WRONG not in r.text
    assert "small" in [s["scene_id"] for s in rhttp.get("/v1/scenes").json()["scenes"]]
    STATS["auth: mutating routes refused without / with a wrong token"] += 1


@pytest.mark.parametrize(("method", "path"), READS)
def test_reads_stay_open(rhttp: httpx.Client, method: str, path: str) -> None:
    r = send(rhttp, method, fill(path), None)
    assert r.status_code not in (401, 403), r.text
    assert r.status_code < 500


def _over_a_socket(
    scene_store: Path, root: Path, protect_reads: bool, calls: list[tuple[str, str, str | None]]
) -> list[httpx.Response]:
    """``calls`` (method, url, token) sent in order to a uvicorn server on loopback with the
    robustness token, over a copy of the scene store (scene "small")."""
    served = start_service(scene_store, root, protect_reads=protect_reads, zenoh_enabled=False)
    try:
        with httpx.Client(base_url=served.base_url, timeout=60) as http:
            return [send(http, method, url, token) for method, url, token in calls]
    finally:
        served.stop()


def test_protect_reads_covers_every_read(scene_store: Path, tmp_path: Path) -> None:
    protected = [(m, p) for m, p in READS if p not in OPEN_ALWAYS]
    calls = [(m, fill(p), None) for m, p in protected]
    calls += [(m, fill(p), WRONG) for m, p in protected]
    calls += [(m, fill(p), TOKEN) for m, p in protected]
    calls += [("GET", p, None) for p in sorted(OPEN_ALWAYS)]
    out = _over_a_socket(scene_store, tmp_path, True, calls)
    n = len(protected)
    assert [r.status_code for r in out[:n]] == [401] * n
    assert [r.status_code for r in out[n : 2 * n]] == [401] * n
    assert all(
        r.headers["www-authenticate"] == 'Bearer error="invalid_token"' for r in out[n : 2 * n]
    )
    assert all(r.status_code not in (401, 403) for r in out[2 * n : 3 * n])
    assert all(r.status_code == 200 for r in out[3 * n :])  # liveness / readiness stay open


def test_the_token_is_compared_in_constant_time(
    scene_store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """By behaviour, not by timing: the server's check hands the presented and the configured
    token to ``hmac.compare_digest`` (constant time in the length of the secret), once per
    request, and its answer decides."""
    calls: list[tuple[bytes, bytes]] = []
    real = hmac.compare_digest

    def spy(a: Any, b: Any) -> bool:
        calls.append((a, b))
        return real(a, b)

    monkeypatch.setattr(hmac, "compare_digest", spy)
    out = _over_a_socket(
        scene_store,
        tmp_path,
        False,
        [("DELETE", "/v1/scenes/x", WRONG), ("DELETE", "/v1/scenes/x", TOKEN)],
    )
    assert [r.status_code for r in out] == [401, 404]
    assert calls == [(WRONG.encode(), TOKEN.encode()), (TOKEN.encode(), TOKEN.encode())]


@pytest.fixture
def all_logs() -> Iterator[list[str]]:
    """Every log record of the process (root and uvicorn's own loggers) at DEBUG."""
    lines: list[str] = []

    class Capture(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(self.format(record))

    handler = Capture(logging.DEBUG)
    handler.setFormatter(logging.Formatter("%(name)s %(levelname)s %(message)s %(args)s"))
    names = ["", "uvicorn", "uvicorn.error", "uvicorn.access", "topofield_service", "fastapi"]
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.addHandler(handler)
        lg.setLevel(logging.DEBUG)
    try:
        yield lines
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.removeHandler(handler)
            lg.setLevel(level)


def test_the_token_is_never_logged_nor_echoed(
    robust: Served, rhttp: httpx.Client, all_logs: list[str]
) -> None:
    responses = [
        send(rhttp, "POST", "/v1/scenes", None),
        send(rhttp, "POST", "/v1/scenes", WRONG),
        send(rhttp, "DELETE", "/v1/jobs/0123abcd", TOKEN),
        send(rhttp, "POST", "/v1/scenes", TOKEN),  # 422: no source
    ]
    with blocked_jobs(robust) as jobs:
        body = {"scene_id": "logged", "synthetic": {"frames": 4}, "build": {"max_seconds": 1}}
        r = rhttp.post("/v1/scenes", json=body, headers={"Authorization": f"Bearer {TOKEN}"})
        assert r.status_code == 202, r.text
        jobs.append(r.json()["id"])
        responses.append(r)
    assert [x.status_code for x in responses] == [401, 401, 404, 422, 202]
    assert all_logs  # the capture works (requests and jobs log)
    text = "\n".join(all_logs)
    assert TOKEN not in text and WRONG not in text
    for x in responses:
        assert TOKEN not in x.text and TOKEN not in json.dumps(dict(x.headers))
    records = "".join(p.read_text() for p in (robust.store / ".jobs").glob("*.json"))
    assert TOKEN not in records


# --- confinement ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scan_tree(robust: Served) -> dict[str, Path]:
    """Inside the scan root: a scan folder, a symlink to it, a symlink out of the root."""
    root = robust.settings.effective_scan_root
    outside = robust.root / "outside"
    (outside / "scan").mkdir(parents=True, exist_ok=True)
    (root / "ok").mkdir(exist_ok=True)
    for name, target in (("link-in", root / "ok"), ("link-out", outside / "scan")):
        link = root / name
        if not link.is_symlink():
            link.symlink_to(target, target_is_directory=True)
    return {"root": root, "outside": outside}


SCAN_PATHS = {
    "../outside/scan": 403,
    "ok/../../outside/scan": 403,
    "link-out": 403,
    "link-out/../link-out": 403,
    "/etc": 403,
    "%2e%2e/outside/scan": 404,  # not decoded: no such folder in the root
    "ok\x00/x": 422,  # the schema's pattern: no NUL
    "x" * 300: 404,  # a name too long: no scan can be there
    ("y" * 200 + "/") * 30: 422,  # longer than the schema's 4096
    "no/such/scan": 404,
    "ok": 202,
    "link-in": 202,  # a symlink that stays inside is fine
}


def test_scan_paths_are_confined_to_the_scan_root(
    robust: Served, rhttp: httpx.Client, auth: dict[str, str], scan_tree: dict[str, Path]
) -> None:
    scan_paths = {**SCAN_PATHS, str(scan_tree["outside"] / "scan"): 403}
    with blocked_jobs(robust) as jobs:
        for i, (raw, status) in enumerate(scan_paths.items()):
            body = {"scene_id": f"confined{i}", "scan_path": raw, "build": {"evaluate": False}}
            r = rhttp.post("/v1/scenes", json=body, headers=auth)
            assert r.status_code == status, (raw, r.text)
            if status == 202:
                jobs.append(r.json()["id"])
                assert r.json()["state"] == "queued"
            else:
                assert r.headers["content-type"].startswith("application/problem+json")
            STATS["confinement: scan paths"] += 1


BAD_IDS = ["../x", "a/b", "..", ".", ".hidden", "ü", "x\n", "x" * 65, "", "a..b", "sp ace", "a\\b"]


@pytest.mark.parametrize("scene_id", BAD_IDS)
def test_scene_ids_that_could_leave_the_store(
    robust: Served, rhttp: httpx.Client, auth: dict[str, str], scene_id: str
) -> None:
    before = sorted(p.name for p in robust.store.parent.iterdir())
    store_before = sorted(p.name for p in robust.store.iterdir() if p.name != ".jobs")
    body = {"scene_id": scene_id, "synthetic": {"frames": 4}}
    assert rhttp.post("/v1/scenes", json=body, headers=auth).status_code == 422
    with pytest.raises(InputError, match=f"invalid scene id {re.escape(repr(scene_id))}"):
        validate_scene_id(scene_id)
    assert sorted(p.name for p in robust.store.parent.iterdir()) == before
    assert sorted(p.name for p in robust.store.iterdir() if p.name != ".jobs") == store_before
    STATS["confinement: scene ids"] += 1


RAW_PATHS = [
    "/v1/scenes/%2e%2e",
    "/v1/scenes/%2E%2E%2F%2E%2E%2Fetc",
    "/v1/scenes/..%2f..%2fstore",
    "/v1/scenes/%C3%BC",
    "/v1/scenes/a%00b",
    "/v1/scenes/small%0a",
    "/v1/scenes/%2fetc%2fpasswd",
]


@pytest.mark.parametrize("raw", RAW_PATHS)
def test_encoded_scene_ids_in_urls(
    robust: Served, rhttp: httpx.Client, auth: dict[str, str], raw: str
) -> None:
    store_before = sorted(p.name for p in robust.store.iterdir() if p.name != ".jobs")
    for method in ("GET", "DELETE"):
        url = httpx.URL(robust.base_url).copy_with(raw_path=raw.encode())
        r = rhttp.request(method, url, headers=auth)
        assert r.request.url.raw_path == raw.encode()  # sent as written, not normalised
        assert r.status_code in (404, 405, 422), (method, raw, r.text)
        assert r.headers["content-type"].startswith("application/problem+json")
    assert sorted(p.name for p in robust.store.iterdir() if p.name != ".jobs") == store_before
    assert rhttp.get("/v1/scenes/small").status_code == 200


@pytest.mark.parametrize("scene_id", [s for s in BAD_IDS if s != "a..b"])
def test_zenoh_keys_refuse_the_same_ids(scene_id: str) -> None:
    """zenoh keys have no ``..`` semantics, but a slash, a wildcard or a trailing newline would
    change the key expression: the client refuses them before building one."""
    from topofield_client.zenoh import key

    with pytest.raises(ValueError, match="invalid scene id"):
        key(scene_id, "regions")
    with pytest.raises(ValueError, match="invalid scene id"):
        key("*", "regions")


@pytest.mark.parametrize(
    "setting",
    [
        {"zenoh_listen": ["tcp/127.0.0.1:7447\n"]},
        {"device": "cpu\n"},
        {"llm_url": "http://127.0.0.1:8001/v1\n", "llm_model": "m"},
    ],
)
def test_settings_refuse_a_trailing_newline(tmp_path: Path, setting: dict[str, Any]) -> None:
    from pydantic import ValidationError

    field = next(iter(setting))  # the refusal names the setting, then why
    with pytest.raises(ValidationError, match=rf"for Settings\n{field}\n\s+Value error"):
        Settings(store_path=tmp_path / "s", **setting)
