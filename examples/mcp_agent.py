"""What an LLM agent does with the service's MCP tools, without the LLM: connect over
streamable HTTP (the service's ``/mcp``, setting ``TOPOFIELD_MCP_HTTP_ENABLED=true``), list the
tools, ask which room a position is in and where a text is (the official ``mcp`` SDK's client;
``pip install mcp``).

    python examples/mcp_agent.py --url http://127.0.0.1:8000/mcp --scene apt --at 1,2,1.2 \\
        --text "bed in the bedroom"
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
from typing import Any

import httpx2
from mcp import Client
from mcp.client.streamable_http import streamable_http_client


def _json(result: Any) -> Any:
    if result.is_error:
        raise SystemExit(f"tool error: {result.content[0].text}")
    if result.structured_content is not None:
        return result.structured_content
    return json.loads(result.content[0].text)


async def run(url: str, scene: str, at: list[float], text: str) -> None:
    token = os.environ.get("TOPOFIELD_API_TOKEN")
    headers = {"Authorization": f"Bearer {token}"} if token else None
    async with (
        httpx2.AsyncClient(headers=headers, timeout=httpx2.Timeout(60.0, read=120.0)) as http,
        # the client takes the transport and opens it
        Client(streamable_http_client(url, http_client=http), read_timeout_seconds=120) as client,
    ):
        info = client.server_info
        print(f"server {info.name} {info.version}" if info else "server ?")
        tools = await client.list_tools()
        print("tools:", ", ".join(sorted(t.name for t in tools.tools)))
        where = _json(await client.call_tool("region_at", {"scene_id": scene, "position": at}))
        print(f"region_at {at}: {where['region']} (vertex {where['vertex']})")
        found = _json(await client.call_tool("locate", {"scene_id": scene, "text": text}))
        best = found["vertices"][0] if found["vertices"] else None
        print(f"locate {text!r}: vertex {best['id'] if best else None}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000/mcp", help="the service's /mcp URL")
    ap.add_argument("--scene", default="apt", help="scene id")
    ap.add_argument("--at", default="1.0,2.0,1.2", help="a position x,y,z in metres")
    ap.add_argument("--text", default="bed in the bedroom", help="what to look for")
    args = ap.parse_args()
    asyncio.run(run(args.url, args.scene, [float(v) for v in args.at.split(",")], args.text))


if __name__ == "__main__":
    main()
