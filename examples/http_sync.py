"""Ask the service over HTTP, synchronously: the room of a position, where an object is, and a
route to it (the sync client of topofield-client; no torch, no core).

    python examples/http_sync.py --url http://127.0.0.1:8000 --scene apt --at 1.0,2.0,1.2 \\
        --text "bed in the bedroom"
"""

from __future__ import annotations

import argparse
import os

from topofield_client import TopoFieldClient


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000", help="the service's base URL")
    ap.add_argument("--scene", default="apt", help="scene id")
    ap.add_argument("--at", default="1.0,2.0,1.2", help="a position x,y,z in metres (map frame)")
    ap.add_argument("--text", default="bed in the bedroom", help="what to look for")
    args = ap.parse_args()
    at = [float(v) for v in args.at.split(",")]
    # a token is needed only for writes; reads work without one unless the service says so
    with TopoFieldClient(args.url, token=os.environ.get("TOPOFIELD_API_TOKEN")) as tf:
        answer = tf.regions(args.scene, [at])
        reason = answer.reason[0] if answer.reason else None
        print(
            f"region of {at}: {answer.region[0] if answer.region else None} ({reason or 'in it'})"
        )
        found = tf.localize_text(args.scene, args.text, top_k=1)
        best = found.clusters[0]
        print(f"{args.text!r}: at {[round(c, 2) for c in best.center]} score {best.score:.2f}")
        plan = tf.plan(args.scene, at, args.text)
        print(f"route: {len(plan.waypoints)} waypoints, {plan.length:.2f} m")


if __name__ == "__main__":
    main()
