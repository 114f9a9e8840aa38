"""Follow a robot's region over the service's ROS 2 topics (rmw_zenoh layout) from a program
that uses zenoh directly (no ROS install): publish PoseStamped, print each region answer.

    python examples/ros2_follow_region.py --connect tcp/127.0.0.1:7447 --scene small \\
        --robot r1 --from 0,0,0.5 --to 4,3,0.5
"""

from __future__ import annotations

import argparse
import time

import zenoh

from topofield_client.ros2 import Ros2Robot
from topofield_client.zenoh import make_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", action="append", default=[], help="zenoh endpoint (repeatable)")
    ap.add_argument("--scene", default="small")
    ap.add_argument("--robot", default="r1")
    ap.add_argument("--domain", type=int, default=0, help="ROS_DOMAIN_ID")
    ap.add_argument("--from", dest="start", default="0,0,0.5", help="x,y,z in metres")
    ap.add_argument("--to", dest="goal", default="4,3,0.5", help="x,y,z in metres")
    ap.add_argument("--steps", type=int, default=20)
    args = ap.parse_args()
    a = [float(v) for v in args.start.split(",")]
    b = [float(v) for v in args.goal.split(",")]
    with zenoh.open(make_config("peer", connect=args.connect)) as session:
        robot = Ros2Robot(session, args.scene, args.robot, domain_id=args.domain)
        robot.subscribe_region(
            lambda r: print(f"{r.stamp:8.2f}  {r.position}  -> {r.region} (vertex {r.vertex})")
        )
        time.sleep(0.5)  # let the declarations reach the service
        for i in range(args.steps + 1):
            t = i / args.steps
            robot.publish_pose(*(p + t * (q - p) for p, q in zip(a, b, strict=True)))
            time.sleep(0.25)
        time.sleep(0.5)
        robot.close()


if __name__ == "__main__":
    main()
