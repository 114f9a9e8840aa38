"""The API token (RFC 6750): 401 without it on mutating routes (a bare ``Bearer`` challenge),
401 with ``error="invalid_token"`` when wrong, never in the logs."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.service.live import free_port, serving
from topofield_service.settings import Settings

TOKEN = "test-token-4c9e1a7b2f"


def run(
    store: Path, protect_reads: bool, calls: list[tuple[str, str, dict[str, Any]]]
) -> list[httpx.Response]:
    """``calls`` sent in order to a uvicorn server on loopback (a real socket) with the token."""
    settings = Settings(
        store_path=store, port=free_port(), api_token=TOKEN, protect_reads=protect_reads
    )
    with serving(settings, ready=False) as base, httpx.Client(base_url=base, timeout=60) as c:
        return [c.request(method, path, **kw) for method, path, kw in calls]


def bearer(token: str) -> dict[str, Any]:
    return {"headers": {"Authorization": f"Bearer {token}"}}


MUTATING = [
    ("POST", "/v1/scenes", {"json": {"scene_id": "x"}}),  # no scan: 422 once past the token
    ("DELETE", "/v1/scenes/x", {}),
    ("DELETE", "/v1/jobs/abc", {}),
    ("POST", "/v1/scenes/x/frames", {"json": {"frames": []}}),
]


def test_mutating_routes_need_the_token(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    calls = []
    for method, path, kw in MUTATING:
        calls.append((method, path, kw))
        calls.append((method, path, {**kw, **bearer("wrong-token-123")}))
        calls.append((method, path, {**kw, **bearer(TOKEN)}))
    calls.append(("GET", "/v1/scenes", {}))
    calls.append(("POST", "/v1/scenes/x/regions", {"json": {"points": [[0, 0, 0]]}}))
    responses = run(tmp_path / "store", False, calls)
    for i in range(len(MUTATING)):
        missing, wrong, right = responses[3 * i : 3 * i + 3]
        assert missing.status_code == 401, missing.text
        assert missing.headers["www-authenticate"] == "Bearer"
        assert missing.headers["content-type"].startswith("application/problem+json")
        assert wrong.status_code == 401, wrong.text
        assert wrong.headers["www-authenticate"] == 'Bearer error="invalid_token"'
        assert wrong.json()["type"].endswith("invalid-token")
        assert right.status_code not in (401, 403), right.text  # past the check: 404 / 422
    reads = responses[-2:]
    assert reads[0].status_code == 200
    assert reads[1].status_code == 404  # reads are open: the unknown scene answers
    assert TOKEN not in caplog.text
    assert all(TOKEN not in r.text for r in responses)


def test_protect_reads(tmp_path: Path) -> None:
    a, b, c = run(
        tmp_path / "store",
        True,
        [
            ("GET", "/v1/scenes", {}),
            ("GET", "/v1/scenes", bearer(TOKEN)),
            ("POST", "/v1/scenes/x/regions", {"json": {"points": [[0, 0, 0]]}}),
        ],
    )
    assert a.status_code == 401 and b.status_code == 200 and c.status_code == 401
