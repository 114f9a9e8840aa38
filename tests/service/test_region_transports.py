"""Pose -> region over zenoh and over ROS 2 gives HTTP's answers (issue 25): the rooms' free
space at a robot's heights, and points outside with their reasons, through the live service."""

from __future__ import annotations

import threading
from typing import Any

import httpx
import numpy as np
import pytest
import zenoh

from tests.service.live import Live, wait_until
from tests.service.test_ros2 import (  # the ROS 2 robot peer and its messages
    Regions,
    attachment,
    pose_cdr,
    pose_key,
    robot,  # noqa: F401 (a fixture)
)
from tests.zenoh_wait import wait_for_subscriber
from topofield_client.models import RobotRegion

KEYS = ("region", "index", "vertex", "confidence", "reason")


@pytest.fixture(scope="module")
def points(http: httpx.Client) -> list[list[float]]:
    """Each room's middle at 0.1, 1.2 and 1.8 m, a point beyond the scan, one below the
    floor and one above the ceiling."""
    layout = http.get("/v1/scenes/small/regions.json").json()["regions"]
    out = []
    for r in layout:
        c = np.asarray(r["polygon"], dtype=float).mean(axis=0)
        out += [[float(c[0]), float(c[1]), z] for z in (0.1, 1.2, 1.8)]
    lo = np.min([np.min(r["polygon"], axis=0) for r in layout], axis=0)
    c = np.asarray(layout[0]["polygon"], dtype=float).mean(axis=0)
    out += [
        [float(lo[0]) - 3.0, float(c[1]), 1.0],
        [float(c[0]), float(c[1]), -1.0],
        [float(c[0]), float(c[1]), 4.0],
    ]
    return out


@pytest.fixture(scope="module")
def expected(http: httpx.Client, points: list[list[float]]) -> list[dict[str, Any]]:
    doc = http.post("/v1/scenes/small/regions", json={"points": points}).json()
    reasons = doc.get("reason") or [None] * len(points)
    out = [
        {
            "region": doc["region"][i],
            "index": doc["index"][i],
            "vertex": doc["vertex"][i],
            "confidence": doc["confidence"][i],
            "reason": reasons[i],
        }
        for i in range(len(points))
    ]
    # the answers cover rooms and outside alike
    assert any(e["region"] is None for e in out) and any(e["region"] for e in out)
    return out


def test_zenoh_pose_answers_are_https(
    zclient: Any, live: Live, points: list[list[float]], expected: list[dict[str, Any]]
) -> None:
    answers: dict[float, RobotRegion] = {}
    cond = threading.Condition()

    def on_region(a: RobotRegion) -> None:
        with cond:
            assert a.stamp is not None
            answers[a.stamp] = a

    zclient.subscribe_region("small", "free-z", on_region)
    wait_for_subscriber(live.state.bridge.session, "topofield/small/robot/free-z/region")
    wait_for_subscriber(zclient.session, "topofield/small/robot/free-z/pose")
    for i, p in enumerate(points):
        stamp = 100.0 + i
        zclient.publish_pose("small", "free-z", position=p, stamp=stamp)
        got = wait_until(lambda s=stamp: answers.get(s), 20)
        assert got.position == p
        assert {k: getattr(got, k) for k in KEYS} == expected[i], p


def test_ros2_pose_answers_are_https(
    robot: zenoh.Session,  # noqa: F811
    live: Live,
    points: list[list[float]],
    expected: list[dict[str, Any]],
) -> None:
    regions = Regions(robot, live, "free_r")
    try:
        for i, (x, y, z) in enumerate(points):
            stamp = 200.0 + i
            robot.put(pose_key("free_r"), pose_cdr(x, y, z, stamp=stamp), attachment=attachment(i))
            got = wait_until(lambda s=stamp: regions.stamped(s), 20)[0]
            assert got["position"] == pytest.approx([x, y, z])
            assert {k: got.get(k) for k in KEYS} == expected[i], (x, y, z)
    finally:
        regions.sub.undeclare()
