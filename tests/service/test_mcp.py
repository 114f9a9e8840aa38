"""The MCP server with the SDK's own client over stdio (``topofield mcp --store DIR`` as a
subprocess): it lists the tools, calls each, and its answers agree with REST's."""

from __future__ import annotations

import asyncio
import json
import os
import sys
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
        tools = await client.list_tools()
        out = [await client.call_tool(name, args) for name, args in calls]
        return tools, out


def test_mcp_over_stdio_agrees_with_rest(
    live: Live, http: httpx.Client, topomap_doc: dict[str, Any]
) -> None:
    from mcp.client.stdio import StdioServerParameters

    by_id = {v["id"]: v for v in topomap_doc["vertices"]}
    obj = next(v for v in topomap_doc["vertices"] if v["node_type"] == "object" and v["regions"])
    region = by_id[obj["regions"][0]]
    calls = [
        ("list_scenes", {}),
        ("find_objects", {"scene": "small", "near": obj["bbox_center"], "limit": 3}),
        ("describe_region", {"scene": "small", "region": str(region["id"])}),
        ("neighbors", {"scene": "small", "vertex": obj["id"], "depth": 2}),
        ("locate", {"scene": "small", "text": f"{obj['class']} in the {region['class']}"}),
        ("plan_route", {"scene": "small", "start": region["bbox_center"], "goal": obj["id"]}),
        ("region_at", {"scene": "small", "position": region["bbox_center"]}),
        ("describe_region", {"scene": "small", "region": "ballroom"}),
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    server = StdioServerParameters(
        command=str(Path(sys.executable).with_name("topofield")),
        args=["mcp", "--store", str(live.store)],
        env=env,
    )
    tools, results = asyncio.run(_session_calls(server, calls))
    listed = {t.name: t for t in tools.tools}
    assert set(listed) >= TOOLS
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
