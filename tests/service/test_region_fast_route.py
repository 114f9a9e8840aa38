"""The region routes' fast route (``routers/queries.py: RegionFastRoute``): a request to a
loaded scene is answered without FastAPI's routing and dependencies, byte for byte as the
documented route answers it; anything else is handed to the documented route, which answers
as it always did (loading the scene, 404, 422, 401)."""

from __future__ import annotations

import io
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from tests.service.live import free_port, serving
from topofield_service.app import create_app
from topofield_service.routers.queries import RegionFastRoute
from topofield_service.settings import Settings

TOKEN = "fast-route-token-5d1c9e"
POINTS = [[1.0, 1.0, 1.0], [2.0, 1.5, 0.5], [40.0, 40.0, 1.0]]


def _npy(points: list[list[float]]) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(points, dtype=np.float64))
    return buf.getvalue()


REQUESTS: dict[str, dict[str, Any]] = {
    "json": {"url": "/v1/scenes/small/regions", "json": {"points": POINTS}},
    "json compact": {
        "url": "/v1/scenes/small/regions",
        "json": {"points": POINTS, "compact": True},
    },
    "json in, npy out": {
        "url": "/v1/scenes/small/regions",
        "json": {"points": POINTS},
        "headers": {"Accept": "application/x-npy"},
    },
    "npy in": {
        "url": "/v1/scenes/small/regions/npy",
        "content": _npy(POINTS),
        "headers": {"Content-Type": "application/x-npy"},
    },
    "npy in, npy out": {
        "url": "/v1/scenes/small/regions/npy",
        "content": _npy(POINTS),
        "headers": {"Content-Type": "application/x-npy", "Accept": "application/x-npy"},
    },
}


def _fast_routes(app: Any) -> list[RegionFastRoute]:
    return [r for r in app.router.routes if isinstance(r, RegionFastRoute)]


@pytest.fixture()
def lazy(scene_store: Path, tmp_path: Path) -> Iterator[tuple[Any, httpx.Client]]:
    """A service over a copy of the store with nothing preloaded, and a client of it."""
    shutil.copytree(scene_store, tmp_path / "store")
    app = create_app(Settings(store_path=tmp_path / "store", port=free_port(), preload_scenes=[]))
    with serving(app) as base, httpx.Client(base_url=base, timeout=240) as c:
        yield app, c


def _answer(r: httpx.Response) -> tuple[int, str, bytes, str | None]:
    return r.status_code, r.headers["content-type"], r.content, r.headers.get("x-region-labels")


@pytest.mark.parametrize("name", list(REQUESTS))
def test_the_fast_route_answers_as_the_documented_route(
    lazy: tuple[Any, httpx.Client], name: str
) -> None:
    app, c = lazy
    routes = _fast_routes(app)
    assert [r.path for r in routes] == [
        "/v1/scenes/{scene_id}/regions",
        "/v1/scenes/{scene_id}/regions/npy",
    ]
    first = c.post(**REQUESTS[name])  # the scene is not loaded: the documented route loads it
    assert first.status_code == 200, first.text
    assert app.state.topofield.registry.loads == 1
    assert sum(r.served for r in routes) == 0
    again = c.post(**REQUESTS[name])  # loaded now: the fast route answers
    assert sum(r.served for r in routes) == 1
    assert _answer(again) == _answer(first)
    assert again.headers["x-request-id"] and "server-timing" in again.headers
    # both counted under the route's template
    metrics = c.get("/metrics").text
    path = REQUESTS[name]["url"].replace("small", "{scene_id}")
    assert f'route="{path}",status="200"}} 2.0' in metrics.replace('method="POST",', "")


@pytest.mark.parametrize(
    ("url", "status", "slug"),
    [
        ("/v1/scenes/no-such-scene/regions", 404, "not-found"),
        ("/v1/scenes/-bad-id/regions", 422, "validation"),
        ("/v1/scenes/no-such-scene/regions/npy", 404, "not-found"),
    ],
)
def test_what_it_cannot_answer_goes_to_the_documented_route(
    lazy: tuple[Any, httpx.Client], url: str, status: int, slug: str
) -> None:
    app, c = lazy
    kw = {"content": _npy(POINTS), "headers": {"Content-Type": "application/x-npy"}}
    r = c.post(url, **(kw if url.endswith("/npy") else {"json": {"points": POINTS}}))
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == "application/problem+json"
    assert slug in r.json()["type"]
    assert sum(route.served for route in _fast_routes(app)) == 0


def test_errors_of_a_loaded_scene_are_the_documented_routes(
    lazy: tuple[Any, httpx.Client],
) -> None:
    """Bad bodies on the fast route: the same problem documents as on the documented one."""
    app, c = lazy
    bad = [
        {"url": "/v1/scenes/small/regions", "content": b"{not json"},
        {"url": "/v1/scenes/small/regions", "json": {"points": [[1, 2]]}},
        {
            "url": "/v1/scenes/small/regions",
            "content": b"x",
            "headers": {"Content-Type": "text/plain"},
        },
        {"url": "/v1/scenes/small/regions/npy", "json": {"points": POINTS}},
        {
            "url": "/v1/scenes/small/regions/npy",
            "content": b"\x93NUMPY garbage",
            "headers": {"Content-Type": "application/x-npy"},
        },
    ]
    before = [c.post(**kw) for kw in bad]  # the scene is not loaded yet for the first
    assert app.state.topofield.registry.loads == 1
    served = sum(r.served for r in _fast_routes(app))
    after = [c.post(**kw) for kw in bad]
    assert sum(r.served for r in _fast_routes(app)) == served + len(bad)
    for a, b in zip(before, after, strict=True):
        assert a.status_code in (415, 422), a.text
        assert (b.status_code, b.headers["content-type"], b.json()) == (
            a.status_code,
            a.headers["content-type"],
            a.json(),
        )


def test_protected_reads_need_the_token_on_the_fast_route(
    scene_store: Path, tmp_path: Path
) -> None:
    shutil.copytree(scene_store, tmp_path / "store")
    settings = Settings(
        store_path=tmp_path / "store",
        port=free_port(),
        api_token=TOKEN,
        protect_reads=True,
        preload_scenes=["small"],
    )
    app = create_app(settings)
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with serving(app) as base, httpx.Client(base_url=base, timeout=240) as c:
        for wrong in ({}, {"Authorization": "Bearer not-the-token"}):
            r = c.post("/v1/scenes/small/regions", json={"points": POINTS}, headers=wrong)
            assert r.status_code == 401 and "www-authenticate" in r.headers
        r = c.post("/v1/scenes/small/regions", json={"points": POINTS}, headers=auth)
        assert r.status_code == 200, r.text
        assert sum(route.served for route in _fast_routes(app)) == 1
