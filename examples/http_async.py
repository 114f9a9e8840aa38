"""Ask the service over HTTP from asyncio: many positions at once, each answered while the
others are in flight (the async client of topofield-client).

    python examples/http_async.py --url http://127.0.0.1:8000 --scene apt --at 1,2,1.2 --at 3,1,0.5
"""

from __future__ import annotations

import argparse
import asyncio
import os

from topofield_client import AsyncTopoFieldClient


async def run(url: str, scene: str, points: list[list[float]]) -> None:
    async with AsyncTopoFieldClient(url, token=os.environ.get("TOPOFIELD_API_TOKEN")) as tf:
        # one request per point, all in flight together (a robot fleet, say)
        answers = await asyncio.gather(*(tf.regions(scene, [p]) for p in points))
        for p, a in zip(points, answers, strict=True):
            print(f"{p} -> {a.region[0] if a.region else None} (confidence {a.confidence[0]:.2f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000", help="the service's base URL")
    ap.add_argument("--scene", default="apt", help="scene id")
    ap.add_argument("--at", action="append", default=[], help="x,y,z in metres (repeatable)")
    args = ap.parse_args()
    points = [[float(v) for v in a.split(",")] for a in args.at or ["1.0,2.0,1.2"]]
    asyncio.run(run(args.url, args.scene, points))


if __name__ == "__main__":
    main()
