"""Run by Python 3.10 (ROS 2 Humble's) with only topofield-client installed: every module
imports, and the sync, async and zenoh clients answer against the live service. Prints one
JSON line of what they answered, for the test in the service's Python to compare."""

import asyncio
import json
import sys

import topofield_client
import topofield_client.errors
import topofield_client.http
import topofield_client.models
import topofield_client.ros2
import topofield_client.zenoh  # noqa: F401  (every module imports on 3.10)
from topofield_client import AsyncTopoFieldClient, TopoFieldClient
from topofield_client.zenoh import ZenohTopoFieldClient

base_url, endpoint, point, goal = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), sys.argv[4]
assert sys.version_info[:2] == (3, 10), sys.version
with TopoFieldClient(base_url, timeout=60) as c:
    regions = c.regions("small", [point])
    located = c.localize_text("small", "bed in the bedroom", top_k=1)
    plan = c.plan("small", point, int(goal))


async def aio() -> list:
    async with AsyncTopoFieldClient(base_url, timeout=60) as a:
        return (await a.regions("small", [point])).index


with ZenohTopoFieldClient(connect=[endpoint], multicast=False, timeout=30) as z:
    zregions = z.regions("small", [point])
print(
    json.dumps(
        {
            "version": list(sys.version_info[:2]),
            "modules": sorted(m for m in sys.modules if m.startswith("topofield")),
            "http": regions.index,
            "async": asyncio.run(aio()),
            "zenoh": zregions.index,
            "localized": len(located.clusters),
            "plan_waypoints": len(plan.waypoints),
        }
    )
)
