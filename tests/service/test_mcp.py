"""The MCP server with the SDK's own client over stdio (``topofield mcp --store DIR`` as a
subprocess) and over streamable HTTP (the service's ``/mcp``): it lists the tools, calls each,
and its answers agree with REST's; the endpoint's bearer-token rules."""

from __future__ import annotations

import asyncio
import json
import os
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.service.live import Live

mcp = pytest.importorskip("mcp")

TOOLS = {
    "list_scenes",
    "find_objects",
    "describe_region",
    "neighbors",
    "locate",
    "plan_route",
    "region_at",
}


def _json(result: Any) -> Any:
    assert not result.is_error, result
    if result.structured_content is not None:
        return result.structured_content
    return json.loads(result.content[0].text)


async def _session_calls(
    server: Any, calls: list[tuple[str, dict[str, Any]]]
) -> tuple[Any, list[Any]]:
    from mcp import Client

    async with Client(server, read_timeout_seconds=120) as client:
        info = client.server_info
        assert info is not None and info.name == "topofield" and info.version, info
        tools = await client.list_tools()
        out = [await client.call_tool(name, args) for name, args in calls]
        return tools, out


def _calls(topomap_doc: dict[str, Any]) -> tuple[list[tuple[str, dict[str, Any]]], Any, Any]:
    """A call of each tool on the "small" scene (and one bad region), with the object and region
    they are about."""
    by_id = {v["id"]: v for v in topomap_doc["vertices"]}
    obj = next(v for v in topomap_doc["vertices"] if v["node_type"] == "object" and v["regions"])
    region = by_id[obj["regions"][0]]
    calls = [
        ("list_scenes", {}),
        ("find_objects", {"scene_id": "small", "near": obj["bbox_center"], "limit": 3}),
        ("describe_region", {"scene_id": "small", "region": str(region["id"])}),
        ("neighbors", {"scene_id": "small", "vertex": obj["id"], "depth": 2}),
        ("locate", {"scene_id": "small", "text": f"{obj['class']} in the {region['class']}"}),
        ("plan_route", {"scene_id": "small", "start": region["bbox_center"], "goal": obj["id"]}),
        ("region_at", {"scene_id": "small", "position": region["bbox_center"]}),
        ("describe_region", {"scene_id": "small", "region": "ballroom"}),
    ]
    return calls, obj, region


def _check_agrees_with_rest(
    http: httpx.Client, tools: Any, results: list[Any], obj: Any, region: Any
) -> None:
    listed = {t.name: t for t in tools.tools}
    assert set(listed) >= TOOLS
    for t in listed.values():  # what an agent reads: plain sentences, REST's argument names
        assert t.description and "``" not in t.description and "\n " not in t.description, t
        assert "scene" not in t.input_schema.get("properties", {}), t.name
        if t.name not in ("list_scenes", "list_jobs", "cancel_job"):
            assert "scene_id" in t.input_schema["required"], t.name
        assert t.annotations is not None and t.annotations.read_only_hint is (
            t.name != "cancel_job"
        ), t.name
    assert listed["find_objects"].input_schema["properties"]["near"]
    scenes, found, contents, nb, located, plan, where, bad = results
    assert "small" in [s["scene_id"] for s in _json(scenes)["scenes"]]
    near = ",".join(map(str, obj["bbox_center"]))
    rest = http.get(
        "/v1/scenes/small/topomap/vertices",
        params={"near": near, "node_type": "object", "limit": 3},
    ).json()
    assert [v["id"] for v in _json(found)["vertices"]] == [v["id"] for v in rest["vertices"]]
    rest_c = http.get(f"/v1/scenes/small/regions/{region['id']}/contents").json()
    assert [o["id"] for o in _json(contents)["objects"]] == [o["id"] for o in rest_c["objects"]]
    rest_nb = http.get(
        f"/v1/scenes/small/topomap/vertices/{obj['id']}/neighbors", params={"depth": 2}
    ).json()
    assert [v["id"] for v in _json(nb)["vertices"]] == [v["id"] for v in rest_nb["vertices"]]
    rest_s = http.post(
        "/v1/scenes/small/topomap/search",
        json={"text": f"{obj['class']} in the {region['class']}", "limit": 5},
    ).json()
    assert [h["id"] for h in _json(located)["vertices"]] == [h["id"] for h in rest_s["hits"]]
    rest_p = http.post(
        "/v1/scenes/small/plan", json={"start": region["bbox_center"], "goal": obj["id"]}
    ).json()
    assert [s["id"] for s in _json(plan)["route"]] == [s["id"] for s in rest_p["route"]]
    rest_r = http.post("/v1/scenes/small/regions", json={"points": [region["bbox_center"]]}).json()
    assert _json(where)["region"] == rest_r["region"][0]
    assert _json(where)["vertex"] == rest_r["vertex"][0]
    assert bad.is_error and "matches no region" in bad.content[0].text


def test_mcp_over_stdio_agrees_with_rest(
    live: Live, http: httpx.Client, topomap_doc: dict[str, Any]
) -> None:
    from mcp.client.stdio import StdioServerParameters

    calls, obj, region = _calls(topomap_doc)
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    server = StdioServerParameters(
        command=str(Path(sys.executable).with_name("topofield")),
        args=["mcp", "--store", str(live.store)],
        env=env,
    )
    tools, results = asyncio.run(_session_calls(server, calls))
    _check_agrees_with_rest(http, tools, results, obj, region)


@asynccontextmanager
async def _http_transport(url: str, token: str | None = None) -> AsyncIterator[Any]:
    """The SDK's streamable-HTTP client transport, with a bearer token when given."""
    import httpx2
    from mcp.client.streamable_http import streamable_http_client

    headers = {"Authorization": f"Bearer {token}"} if token is not None else None
    timeout = httpx2.Timeout(60.0, read=120.0)
    async with (
        httpx2.AsyncClient(headers=headers, timeout=timeout) as client,
        streamable_http_client(url, http_client=client) as streams,
    ):
        yield streams


def test_mcp_over_http_agrees_with_rest(
    live: Live, http: httpx.Client, topomap_doc: dict[str, Any]
) -> None:
    """The service's own ``/mcp`` endpoint (``mcp_http_enabled``): the same tools, the same
    answers as REST; ``cancel_job`` refused on a service without an API token (read-only)."""
    calls, obj, region = _calls(topomap_doc)
    calls.append(("cancel_job", {"job_id": "abc"}))
    tools, results = asyncio.run(_session_calls(_http_transport(f"{live.base_url}/mcp"), calls))
    *same, cancel = results
    _check_agrees_with_rest(http, tools, same, obj, region)
    assert {"list_jobs", "cancel_job"} <= {t.name for t in tools.tools}
    assert cancel.is_error and "read-only" in cancel.content[0].text


TOKEN = "mcp-test-token-1"


def test_mcp_http_token(tmp_path: Path) -> None:
    """On a service with an API token: a wrong token is a 401 (``invalid_token``) before MCP
    sees the request; without a token the tools read but ``cancel_job`` is refused; with it,
    ``cancel_job`` runs (and answers that there is no such job). With ``protect_reads`` every
    request needs the token (a bare ``Bearer`` challenge)."""
    from tests.service.live import serving_store

    init = {"jsonrpc": "2.0", "id": 1, "method": "initialize", "params": {}}
    with serving_store(tmp_path, TOKEN, mcp_http_enabled=True) as base:
        url = f"{base}/mcp"
        wrong = httpx.post(url, json=init, headers={"Authorization": "Bearer not-the-token"})
        assert wrong.status_code == 401
        assert wrong.headers["www-authenticate"] == 'Bearer error="invalid_token"'
        assert wrong.headers["content-type"].startswith("application/problem+json")

        calls = [("list_scenes", {}), ("cancel_job", {"job_id": "abc"})]
        _, (scenes, refused) = asyncio.run(_session_calls(_http_transport(url), calls))
        assert _json(scenes) == {"scenes": []}
        assert refused.is_error and "401 Unauthorized" in refused.content[0].text
        _, (_, allowed) = asyncio.run(_session_calls(_http_transport(url, TOKEN), calls))
        assert allowed.is_error and "no job abc" in allowed.content[0].text

    # protect_reads, over a real socket too
    with serving_store(tmp_path, TOKEN, mcp_http_enabled=True, protect_reads=True) as base:
        r = httpx.post(f"{base}/mcp", json=init)
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        assert r.headers["content-type"].startswith("application/problem+json")


def test_the_handshake_waits_for_no_model_import() -> None:
    """``initialize`` is answered before torch, the core's scenes or the query bodies load:
    importing the server module (what ``topofield mcp`` does before it serves) loads none."""
    import subprocess

    code = (
        "import sys, topofield_service.mcp_server as m\n"
        "m.build_mcp_server(lambda s: None, list, None)\n"
        "print(sorted(n for n in ('torch', 'numpy', 'topofield.scene', 'topofield_service.operations')"
        " if n in sys.modules))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip() == "[]"
