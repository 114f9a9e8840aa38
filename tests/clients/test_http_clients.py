"""TopoFieldClient against the real server; AsyncTopoFieldClient against an in-process app
(httpx.ASGITransport) and the real server."""

from __future__ import annotations

import asyncio
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.service.live import Live, find_plannable, frames_payload, free_port
from topofield_client import (
    AsyncTopoFieldClient,
    ConflictError,
    InvalidInputError,
    NotFoundError,
    PayloadTooLargeError,
    PlanningFailedError,
    TopoFieldAPIError,
    TopoFieldClient,
    TopoFieldConnectionError,
)
from topofield_client.models import (
    EdgePublic,
    JobPublic,
    LocalizeResult,
    RegionResult,
    TopoMapPublic,
    VertexPublic,
)


def test_sync_client_reads(live_client: TopoFieldClient, live: Live) -> None:
    assert live_client.health().status == "ok"
    ready = live_client.ready()
    assert ready.ready and ready.checks["zenoh"] == "ok"
    assert "small" in [s.scene_id for s in live_client.list_scenes()]
    scene = live_client.get_scene("small")
    assert scene.mode == "topofield" and scene.size_bytes > 0
    tm = live_client.topomap("small")
    assert isinstance(tm, TopoMapPublic) and tm.vertices and tm.meta.region_labels
    v = live_client.vertex("small", tm.vertices[0].id)
    assert isinstance(v, VertexPublic) and v == tm.vertex(v.id)
    e = live_client.edge("small", tm.edges[0].id)
    assert isinstance(e, EdgePublic) and e.id == tm.edges[0].id
    nl = live_client.topomap_node_link("small")
    assert len(nl["nodes"]) == len(tm.vertices)
    assert live_client.topomap_png("small")[:8] == b"\x89PNG\r\n\x1a\n"


def test_sync_client_queries(
    live_client: TopoFieldClient, live: Live, small_scan_dir: Path
) -> None:
    pts = np.array([[1.0, 1.0, 1.0], [2.0, 3.0, 1.0]])
    res = live_client.regions("small", pts)
    assert isinstance(res, RegionResult) and len(res.region) == 2
    assert res.region == live_client.regions("small", pts.tolist(), probabilities=False).region
    assert live_client.regions("small", [1.0, 1.0, 1.0]).region == res.region[:1]  # one point
    assert len(live_client.objects("small", pts).object) == 2
    loc = live_client.localize_text("small", "bed in the bedroom", top_k=10)
    assert isinstance(loc, LocalizeResult) and len(loc.points) == 10 and loc.clusters
    png = (small_scan_dir / "rgb" / "000005.png").read_bytes()
    a = live_client.localize_image("small", png, top_k=12)
    b = live_client.localize_image("small", png, top_k=12, multipart=True)
    assert a.kind == b.kind == "image" and a.points == b.points
    start, goal, text = find_plannable(live.state.registry.get("small"))
    route = live_client.plan("small", np.array(start), goal)
    assert route.goal_vertex == goal and route.route[-1].class_name == text.split(" in the ")[0]
    assert live_client.plan("small", start, text).goal_match is not None


def test_sync_client_errors(live_client: TopoFieldClient) -> None:
    with pytest.raises(NotFoundError, match="no scene 'nope'") as err:
        live_client.regions("nope", [[0.0, 0.0, 0.0]])
    assert err.value.status == 404 and "nope" in err.value.detail
    assert err.value.problem.instance == "/v1/scenes/nope/regions"
    with pytest.raises(PlanningFailedError, match="start vertex 99999 is not in the map") as perr:
        live_client.plan("small", 99999, 0)
    assert perr.value.reason == "unknown_start"
    with pytest.raises(PayloadTooLargeError, match="too many points: 5001 > 5000"):
        live_client.regions("small", np.zeros((5001, 3)))
    with pytest.raises(
        InvalidInputError, match="text: String should have at least 1 character"
    ) as ierr:
        live_client.localize_text("small", "")
    assert ierr.value.problem.errors
    with pytest.raises(NotFoundError, match="no job 0123abcd"):
        live_client.get_job("0123abcd")
    with pytest.raises(NotFoundError, match="no vertex 99999 in the map of small"):
        live_client.vertex("small", 99999)


def test_sync_client_jobs(live_client: TopoFieldClient, small_scan_dir: Path) -> None:
    frames, labels = frames_payload(small_scan_dir, [13, 15])
    job = live_client.add_frames("small", frames, {int(k): v for k, v in labels.items()})
    assert isinstance(job, JobPublic) and job.kind == "update"
    done = live_client.wait_for_job(job.id, timeout=120)
    assert done.state == "succeeded" and done.result is not None and done.result["frames"] == 2
    assert job.id in [j.id for j in live_client.list_jobs(scene_id="small")]
    with pytest.raises(ConflictError, match=r"job \w+ has finished \(succeeded\)"):
        live_client.cancel_job(job.id)  # it has finished
    with pytest.raises(ConflictError, match="scene small exists; send replace: true"):
        live_client.create_scene("small", synthetic={"rooms": 4})  # exists


def test_connection_errors_are_retried_then_raised() -> None:
    port = free_port()  # nothing listens there
    with TopoFieldClient(f"http://127.0.0.1:{port}", retries=2) as c:
        t0 = time.monotonic()
        with pytest.raises(TopoFieldConnectionError, match=r"cannot reach http://127\.0\.0\.1"):
            c.health()
        assert time.monotonic() - t0 >= 0.3  # backoff 0.1 + 0.2 s: two retries happened


@pytest.fixture(scope="module")
def asgi_store(live: Live, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("asgi") / "store"
    root.mkdir()
    shutil.copytree(live.store / "small", root / "small", ignore=shutil.ignore_patterns(".*"))
    return root


async def _exercise(client: AsyncTopoFieldClient, start: list[float], goal: int) -> dict[str, Any]:
    health = await client.health()
    regions, tm, loc = await asyncio.gather(
        client.regions("small", [[1.0, 1.0, 1.0]]),
        client.topomap("small"),
        client.localize_text("small", "sofa in the living room", top_k=5),
    )
    route = await client.plan("small", start, goal)
    with pytest.raises(NotFoundError, match="no scene 'nope'"):
        await client.get_scene("nope")
    with pytest.raises(
        TopoFieldAPIError, match=r"points\.0: List should have at least 3 items"
    ) as err:
        await client.regions("small", [[1.0, 2.0]])
    return {
        "health": health.status,
        "region": regions.region,
        "vertices": len(tm.vertices),
        "points": len(loc.points),
        "goal": route.goal_vertex,
        "status": err.value.status,
    }


def test_async_client_over_asgi_transport(asgi_store: Path, live: Live) -> None:
    import httpx

    from topofield_service.app import create_app
    from topofield_service.settings import Settings

    start, goal, _ = find_plannable(live.state.registry.get("small"))

    async def go() -> dict[str, Any]:
        app = create_app(Settings(store_path=asgi_store))
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with AsyncTopoFieldClient("http://testserver", transport=transport) as c:
                out = await _exercise(c, start, goal)
                out["scenes"] = [s.scene_id for s in await c.list_scenes()]
                return out

    out = asyncio.run(go())
    assert out["health"] == "ok" and out["scenes"] == ["small"]
    assert out["points"] == 5 and out["goal"] == goal and out["status"] == 422
    assert out["vertices"] > 0 and len(out["region"]) == 1


def test_async_client_against_the_server(live: Live) -> None:
    start, goal, _ = find_plannable(live.state.registry.get("small"))

    async def go() -> dict[str, Any]:
        async with AsyncTopoFieldClient(live.base_url, timeout=60) as c:
            return await _exercise(c, start, goal)

    out = asyncio.run(go())
    assert out["goal"] == goal and out["status"] == 422 and out["points"] == 5
