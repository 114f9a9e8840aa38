"""Ask the service over zenoh and follow its map: a region query (a zenoh get on the scene's
queryable) and a subscription to the map's revisions (published on every change).

    python examples/zenoh_query_subscribe.py --connect tcp/127.0.0.1:7447 --scene apt \\
        --at 1.0,2.0,1.2 --listen-seconds 10
"""

from __future__ import annotations

import argparse
import threading

from topofield_client.models import TopoMapPublic
from topofield_client.zenoh import ZenohTopoFieldClient


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", action="append", default=[], help="zenoh endpoint (repeatable)")
    ap.add_argument("--scene", default="apt", help="scene id")
    ap.add_argument("--at", default="1.0,2.0,1.2", help="a position x,y,z in metres")
    ap.add_argument("--listen-seconds", type=float, default=10.0, help="how long to follow")
    ap.add_argument("--revisions", type=int, default=0, help="stop after this many (0: time)")
    args = ap.parse_args()
    at = [float(v) for v in args.at.split(",")]
    seen = threading.Event()
    count = 0

    def on_map(tm: TopoMapPublic) -> None:
        nonlocal count
        count += 1
        print(f"map revision {tm.meta.revision}: {len(tm.vertices)} vertices", flush=True)
        if args.revisions and count >= args.revisions:
            seen.set()

    # peer mode, multicast scouting off: talk only to the endpoints named
    with ZenohTopoFieldClient(connect=args.connect, multicast=False, timeout=30) as z:
        answer = z.regions(args.scene, [at])
        print(f"region of {at}: {answer.region[0] if answer.region else None}", flush=True)
        z.subscribe_topomap(args.scene, on_map)
        print("subscribed", flush=True)
        seen.wait(args.listen_seconds)


if __name__ == "__main__":
    main()
