"""The service as a ROS 2 node (rmw_zenoh layout), seen from a plain zenoh session that knows
nothing of our code: the keys and tokens are written out here from rmw_zenoh's
``docs/design.md``, payloads are (de)serialised with ``rosbags``' own typestore."""

from __future__ import annotations

import logging
import math
import struct
import time
from collections import Counter
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from tests.service.live import Live, find_plannable, wait_until
from tests.zenoh_wait import wait_for_subscriber
from topofield_client.zenoh import make_config

TS = get_typestore(Stores.ROS2_JAZZY)
# rosbags' store has no services: their request / response messages, from the .srv files
# (ros2/common_interfaces nav_msgs; PlanToText as README documents it), registered here
SRV = {
    # an empty request: rosidl gives it one uint8 member (and Fast CDR writes it)
    "nav_msgs/srv/GetMap": (
        "uint8 structure_needs_at_least_one_member",
        "nav_msgs/OccupancyGrid map",
    ),
    "nav_msgs/srv/GetPlan": (
        "geometry_msgs/PoseStamped start\ngeometry_msgs/PoseStamped goal\nfloat32 tolerance",
        "nav_msgs/Path plan",
    ),
    "topofield_msgs/srv/PlanToText": (
        "geometry_msgs/PoseStamped start\nstring goal",
        "nav_msgs/Path plan\nstring result",
    ),
}
for _srv, (_req, _resp) in SRV.items():
    _pkg, _, _name = _srv.split("/")
    TS.register(get_types_from_msg(_req, f"test_srv/msg/{_pkg}_{_name}_Request"))
    TS.register(get_types_from_msg(_resp, f"test_srv/msg/{_pkg}_{_name}_Response"))


def srv_type(srv: str, part: str) -> str:
    pkg, _, name = srv.split("/")
    return f"test_srv/msg/{pkg}_{name}_{part}"


# Published type hashes, copied from outside our code:
# - std_msgs/String and example_interfaces/srv/AddTwoInts: ros2/rmw_zenoh docs/design.md (its
#   key-expression examples);
# - the messages: what `ros2 topic info -v` reports on Jazzy (captured in public projects,
#   e.g. an rviz subscription to nav_msgs/msg/OccupancyGrid; podomy/weld's Jazzy captures);
# - the two nav_msgs services: no ROS-captured value found in the reference corpus; these are
#   an independent generator's (a msgspec code generator's RIHS01 constants), not ROS itself.
PUBLISHED = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "geometry_msgs/msg/PoseStamped": (
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    ),
    "nav_msgs/msg/OccupancyGrid": (
        "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7"
    ),
    "visualization_msgs/msg/MarkerArray": (
        "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf"
    ),
    "nav_msgs/msg/Odometry": "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "nav_msgs/msg/Path": "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b",
    "nav_msgs/srv/GetMap": "RIHS01_c8ae77c9995b3554b5ba80e4d4d443f970ac65143102a1d893ec24fc07b31147",
    "nav_msgs/srv/GetPlan": "RIHS01_234f7aff100f5edb8150366601687b027bcdc253db47decb88fff846193fe5e8",
}
ADD_TWO_INTS = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"
H = PUBLISHED

# The keys, per design.md: <domain_id>/<fully qualified name>/<type name>/<type hash>
NS = "0/topofield/small"
OCCUPANCY_KEY = (
    f"{NS}/occupancy/nav_msgs::msg::dds_::OccupancyGrid_/{H['nav_msgs/msg/OccupancyGrid']}"
)
MARKERS_KEY = (
    f"{NS}/topomap_markers/visualization_msgs::msg::dds_::MarkerArray_/"
    f"{H['visualization_msgs/msg/MarkerArray']}"
)
TOPOMAP_KEY = f"{NS}/topomap/std_msgs::msg::dds_::String_/{H['std_msgs/msg/String']}"
GET_MAP_KEY = f"{NS}/get_map/nav_msgs::srv::dds_::GetMap_/{H['nav_msgs/srv/GetMap']}"
PLAN_KEY = f"{NS}/plan/nav_msgs::srv::dds_::GetPlan_/{H['nav_msgs/srv/GetPlan']}"


def pose_key(robot: str) -> str:
    return f"{NS}/robot/{robot}/pose/geometry_msgs::msg::dds_::PoseStamped_/{H['geometry_msgs/msg/PoseStamped']}"


def region_key(robot: str) -> str:
    return f"{NS}/robot/{robot}/region/std_msgs::msg::dds_::String_/{H['std_msgs/msg/String']}"


def cdr(msg: Any, ros_type: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, ros_type))


def attachment(seq: int, gid: bytes = b"robot-gid-16byte") -> bytes:
    """design.md: seq (int64 LE), source timestamp ns (int64 LE), GID length (1 byte), GID."""
    return struct.pack("<qqB16s", seq, time.time_ns(), 16, gid)


def pose_cdr(x: float, y: float, z: float, frame: str = "map", stamp: float = 1.0) -> bytes:
    m = TS.types
    sec = math.floor(stamp)
    header = m["std_msgs/msg/Header"](
        stamp=m["builtin_interfaces/msg/Time"](sec=sec, nanosec=int((stamp - sec) * 1e9)),
        frame_id=frame,
    )
    pose = m["geometry_msgs/msg/Pose"](
        position=m["geometry_msgs/msg/Point"](x=x, y=y, z=z),
        orientation=m["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    msg = m["geometry_msgs/msg/PoseStamped"](header=header, pose=pose)
    return bytes(TS.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


@pytest.fixture(scope="module")
def robot(live: Live) -> Iterator[zenoh.Session]:
    """A "ROS 2 robot": a plain zenoh peer connected to the service (multicast off)."""
    session = zenoh.open(make_config("peer", connect=[live.zenoh_endpoint], multicast=False))
    # the service's pose subscriber is known here
    wait_for_subscriber(session, pose_key("probe"))
    yield session
    session.close()


def test_type_hashes_are_the_published_ones() -> None:
    from topofield_service.ros2.types import register_service, type_hash

    for ros_type, published in PUBLISHED.items():
        assert type_hash(ros_type) == published, ros_type
    register_service("example_interfaces/srv/AddTwoInts", "int64 a\nint64 b", "int64 sum")
    assert type_hash("example_interfaces/srv/AddTwoInts") == ADD_TWO_INTS


def tokens(session: zenoh.Session) -> list[str]:
    return [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**") if r.ok]


def test_liveliness_tokens_per_design_doc(robot: zenoh.Session, live: Live) -> None:
    zid = str(live.state.ros2.session.zid())
    found = wait_until(lambda: (t := tokens(robot)) and any("/SS/" in k for k in t) and t, 20)
    ours = [k.split("/") for k in found if k.split("/")[2] == zid]
    node = [p for p in ours if p[5] == "NN"]
    # @ros2_lv/<domain>/<zid>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<node_name>
    assert node == [["@ros2_lv", "0", zid, "0", "0", "NN", "%", "%topofield", "topofield"]]
    by_topic = {(p[5], p[9]): p for p in ours if len(p) == 13}
    # .../<entity_id>/<kind>/<enclave>/<ns>/<node>/<topic>/<type>/<hash>/<qos>
    occ = by_topic[("MP", "%topofield%small%occupancy")]
    assert occ[3] == "0" and occ[4].isdigit() and occ[6:9] == ["%", "%topofield", "topofield"]
    assert occ[10:12] == ["nav_msgs::msg::dds_::OccupancyGrid_", H["nav_msgs/msg/OccupancyGrid"]]
    assert occ[12] == ":1:,1:,:,:,,"  # reliable (default), transient local, keep last 1
    assert by_topic[("MP", "%topofield%small%topomap_markers")][10] == (
        "visualization_msgs::msg::dds_::MarkerArray_"
    )
    assert by_topic[("MP", "%topofield%small%topomap")][10] == "std_msgs::msg::dds_::String_"
    for srv, type_name in (
        ("get_map", "nav_msgs::srv::dds_::GetMap_"),
        ("plan", "nav_msgs::srv::dds_::GetPlan_"),
        ("plan_to_text", "topofield_msgs::srv::dds_::PlanToText_"),
    ):
        assert by_topic[("SS", f"%topofield%small%{srv}")][10] == type_name
    ids = [p[4] for p in ours if p[5] != "NN"]
    assert len(ids) == len(set(ids))  # entity ids unique within the node


def grid_cells(live: Live) -> tuple[Any, np.ndarray]:
    from topofield.scan.occupancy import FREE, OCCUPIED

    occ = live.state.registry.get("small").occupancy
    want = np.full(occ.cells.shape, -1, dtype=np.int8)
    want[occ.cells == FREE] = 0
    want[occ.cells == OCCUPIED] = 100
    return occ, want


def test_late_joiner_gets_the_occupancy_grid(live: Live) -> None:
    """A transient-local subscription declared after the publication (an advanced subscriber
    querying the publisher's cache, as rmw_zenoh does) still gets the grid."""
    got: list[Any] = []
    session = zenoh.open(make_config("peer", connect=[live.zenoh_endpoint], multicast=False))
    try:
        sub = zenoh.ext.declare_advanced_subscriber(
            session,
            OCCUPANCY_KEY,
            lambda s: got.append(s),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
            subscriber_detection=True,
        )
        sample = wait_until(lambda: got and got[0], 20)
        msg = TS.deserialize_cdr(sample.payload.to_bytes(), "nav_msgs/msg/OccupancyGrid")
        occ, want = grid_cells(live)
        h, w = occ.cells.shape
        assert (msg.info.width, msg.info.height) == (w, h)
        assert msg.info.resolution == pytest.approx(occ.resolution, rel=1e-6)  # float32 on the wire
        assert (msg.info.origin.position.x, msg.info.origin.position.y) == occ.origin
        assert msg.info.origin.orientation.w == 1.0 and msg.header.frame_id == "map"
        # Nav2 layout: row-major from the origin corner (row 0 = lowest y)
        assert np.array_equal(np.asarray(msg.data).reshape(h, w), want)
        sub.undeclare()
    finally:
        session.close()


def test_markers_and_topomap_json(live: Live, topomap_doc: dict[str, Any]) -> None:
    got: dict[str, Any] = {}
    session = zenoh.open(make_config("peer", connect=[live.zenoh_endpoint], multicast=False))
    try:
        for key, name in ((MARKERS_KEY, "markers"), (TOPOMAP_KEY, "topomap")):
            zenoh.ext.declare_advanced_subscriber(
                session,
                key,
                lambda s, name=name: got.setdefault(name, s),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
            )
        wait_until(lambda: len(got) == 2, 20)
        att = got["markers"].attachment.to_bytes()
        seq, stamp, n, _gid = struct.unpack("<qqB16s", att)
        assert n == 16 and seq >= 1 and abs(stamp - time.time_ns()) < 3600 * 10**9
        markers = TS.deserialize_cdr(
            got["markers"].payload.to_bytes(), "visualization_msgs/msg/MarkerArray"
        ).markers
        per_ns = Counter(m.ns for m in markers if m.action == 0)
        kinds = Counter(v["node_type"] for v in topomap_doc["vertices"])
        assert per_ns["regions"] == kinds["region"] and per_ns["objects"] == kinds["object"]
        assert per_ns["entrances"] == kinds["entrance"]
        assert per_ns["labels"] == kinds["region"] + kinds["object"]
        edges = [m for m in markers if m.ns == "edges"]
        assert len(edges[0].points) == 2 * len(topomap_doc["edges"])
        region = next(v for v in topomap_doc["vertices"] if v["node_type"] == "region")
        box = next(m for m in markers if m.ns == "regions" and m.id == region["id"])
        c = box.pose.position
        assert [c.x, c.y, c.z] == region["bbox_center"]
        assert [box.scale.x, box.scale.y, box.scale.z] == pytest.approx(region["bbox_extent"])
        doc = TS.deserialize_cdr(got["topomap"].payload.to_bytes(), "std_msgs/msg/String").data
        import json

        assert [v["id"] for v in json.loads(doc)["vertices"]] == [
            v["id"] for v in topomap_doc["vertices"]
        ]
    finally:
        session.close()


class Regions:
    """The String answers on a robot's region topic."""

    def __init__(self, session: zenoh.Session, live: Live, robot: str) -> None:
        self.answers: list[dict[str, Any]] = []
        self.attachments: list[bytes] = []
        self.sub = session.declare_subscriber(region_key(robot), self._on)
        wait_for_subscriber(live.state.ros2.session, region_key(robot))

    def _on(self, sample: zenoh.Sample) -> None:
        import json

        text = TS.deserialize_cdr(sample.payload.to_bytes(), "std_msgs/msg/String").data
        self.answers.append(json.loads(text))
        self.attachments.append(sample.attachment.to_bytes() if sample.attachment else b"")

    def stamped(self, stamp: float) -> list[dict[str, Any]]:
        return [a for a in self.answers if a["stamp"] == pytest.approx(stamp, abs=1e-6)]


def test_pose_gets_its_region_and_a_wrong_frame_is_refused(
    robot: zenoh.Session, live: Live, http: httpx.Client, topomap_doc: dict[str, Any]
) -> None:
    region = next(v for v in topomap_doc["vertices"] if v["node_type"] == "region")
    x, y, z = region["bbox_center"]
    regions = Regions(robot, live, "turtle")
    robot.put(pose_key("turtle"), pose_cdr(x, y, z, stamp=11.5), attachment=attachment(1))
    answer = wait_until(lambda: regions.stamped(11.5), 20)[0]
    expected = http.post("/v1/scenes/small/regions", json={"points": [[x, y, z]]}).json()
    assert answer["robot"] == "turtle" and answer["position"] == [x, y, z]
    assert answer["region"] == expected["region"][0] and answer["vertex"] == expected["vertex"][0]
    assert len(regions.attachments[0]) == 33
    # the subscription tokens of this robot's topics now exist
    assert wait_until(
        lambda: any(
            "/MS/" in k and k.split("/")[9] == "%topofield%small%robot%turtle%pose"
            for k in tokens(robot)
        ),
        20,
    )
    # a pose in another frame is refused (and counted), never answered
    ros2 = live.state.ros2
    robot.put(
        pose_key("turtle"), pose_cdr(x, y, z, frame="odom", stamp=12.5), attachment=attachment(2)
    )
    cause = "small/turtle/pose: frame 'odom' is not the fixed frame 'map'"
    wait_until(lambda: ros2.refusals[cause] >= 1, 20)
    robot.put(pose_key("turtle"), pose_cdr(x, y, z, stamp=13.5), attachment=attachment(3))
    wait_until(lambda: regions.stamped(13.5), 20)
    assert not regions.stamped(12.5)
    regions.sub.undeclare()


def test_bad_ros_input_is_refused_once_per_cause(
    robot: zenoh.Session, live: Live, topomap_doc: dict[str, Any], caplog: pytest.LogCaptureFixture
) -> None:
    region = next(v for v in topomap_doc["vertices"] if v["node_type"] == "region")
    x, y, z = region["bbox_center"]
    ros2 = live.state.ros2
    regions = Regions(robot, live, "bender")
    good = pose_cdr(x, y, z, stamp=1.0)
    string_key = f"{NS}/robot/bender/pose/std_msgs::msg::dds_::String_/{H['std_msgs/msg/String']}"
    wait_for_subscriber(robot, string_key)
    causes = {
        "truncated": ("small/bender/pose: undecodable CDR", pose_key("bender"), good[:20]),
        "wrong type": (
            "small/bender/pose: type std_msgs::msg::dds_::String_",
            string_key,
            b"\0\1\0\0",
        ),
        "nan": (
            "small/bender/pose: a non-finite position",
            pose_key("bender"),
            pose_cdr(float("nan"), y, z),
        ),
        "frame": (
            "small/bender/pose: frame 'base_link'",
            pose_key("bender"),
            pose_cdr(x, y, z, frame="base_link"),
        ),
    }
    with caplog.at_level(logging.WARNING, logger="topofield_service.ros2.bridge"):
        for _, (prefix, key, payload) in causes.items():
            for i in range(3):
                robot.put(key, payload, attachment=attachment(i))
                # one at a time (the newest pose of a robot wins: a burst is coalesced)
                wait_until(
                    lambda prefix=prefix, i=i: (
                        sum(n for c, n in ros2.refusals.items() if c.startswith(prefix)) >= i + 1
                    ),
                    20,
                )
        # a flood: 1,000 bad poses as fast as this peer can put them (how fast is no concern of
        # this test: a rate belongs in a benchmark), then the service still answers
        bad = pose_cdr(x, y, z, frame="base_link")
        for i in range(1000):
            robot.put(pose_key("bender"), bad, attachment=attachment(100 + i))
        robot.put(pose_key("bender"), pose_cdr(x, y, z, stamp=77.0), attachment=attachment(2000))
        assert wait_until(lambda: regions.stamped(77.0), 20)
    logged = [r.getMessage() for r in caplog.records if "ROS 2 input refused" in r.getMessage()]
    for _, (prefix, _, _) in causes.items():
        assert sum(prefix in m for m in logged) == 1, (prefix, logged)
    regions.sub.undeclare()


def request(session: zenoh.Session, key: str, payload: bytes, seq: int) -> zenoh.Reply:
    replies = list(
        session.get(
            key,
            payload=payload,
            attachment=attachment(seq, b"client-gid-16byt"),
            target=zenoh.QueryTarget.ALL_COMPLETE,
            timeout=20,
        )
    )
    assert len(replies) == 1
    return replies[0]


def test_get_map_and_plan_services(robot: zenoh.Session, live: Live) -> None:
    ts = TS
    reply = wait_until(
        lambda: next(
            iter(
                robot.get(
                    GET_MAP_KEY,
                    payload=cdr(
                        ts.types[srv_type("nav_msgs/srv/GetMap", "Request")](
                            structure_needs_at_least_one_member=0
                        ),
                        srv_type("nav_msgs/srv/GetMap", "Request"),
                    ),
                    attachment=attachment(5, b"client-gid-16byt"),
                    timeout=5,
                )
            ),
            None,
        ),
        20,
    )
    assert reply.ok is not None
    seq, _, _, gid = struct.unpack("<qqB16s", reply.ok.attachment.to_bytes())
    assert seq == 5 and gid == b"client-gid-16byt"  # the request's, echoed
    grid = ts.deserialize_cdr(
        reply.ok.payload.to_bytes(), srv_type("nav_msgs/srv/GetMap", "Response")
    ).map
    _, want = grid_cells(live)
    assert np.array_equal(np.asarray(grid.data).reshape(want.shape), want)
    # an empty request written without rosidl's dummy byte is answered too
    assert request(robot, GET_MAP_KEY, b"\x00\x01\x00\x00", 50).ok is not None

    scene = live.state.registry.get("small")
    start, goal_id, _ = find_plannable(scene)
    goal = scene.topomap.vertex(goal_id).bbox_center
    req = ts.types[srv_type("nav_msgs/srv/GetPlan", "Request")](
        start=TS.deserialize_cdr(pose_cdr(*start), "geometry_msgs/msg/PoseStamped"),
        goal=TS.deserialize_cdr(
            pose_cdr(*[float(v) for v in goal]), "geometry_msgs/msg/PoseStamped"
        ),
        tolerance=0.0,
    )
    reply = request(robot, PLAN_KEY, cdr(req, srv_type("nav_msgs/srv/GetPlan", "Request")), 6)
    assert reply.ok is not None
    plan = ts.deserialize_cdr(
        reply.ok.payload.to_bytes(), srv_type("nav_msgs/srv/GetPlan", "Response")
    ).plan
    assert len(plan.poses) >= 2 and plan.header.frame_id == "map"
    first, last = plan.poses[0].pose.position, plan.poses[-1].pose.position
    assert [first.x, first.y, first.z] == pytest.approx(start)
    assert [last.x, last.y, last.z] == pytest.approx([float(v) for v in goal])
    # a request in another frame: an error reply, and the service keeps answering
    bad = ts.types[srv_type("nav_msgs/srv/GetPlan", "Request")](
        start=TS.deserialize_cdr(pose_cdr(*start, frame="odom"), "geometry_msgs/msg/PoseStamped"),
        goal=req.goal,
        tolerance=0.0,
    )
    assert (
        request(robot, PLAN_KEY, cdr(bad, srv_type("nav_msgs/srv/GetPlan", "Request")), 7).err
        is not None
    )
    assert request(robot, PLAN_KEY, b"\0\1\0\0\1", 8).err is not None  # truncated CDR
    assert (
        request(robot, PLAN_KEY, cdr(req, srv_type("nav_msgs/srv/GetPlan", "Request")), 9).ok
        is not None
    )


def test_plan_to_text_service(robot: zenoh.Session, live: Live) -> None:
    import json

    ts = TS
    scene = live.state.registry.get("small")
    start, goal_id, text = find_plannable(scene)
    key = f"{NS}/plan_to_text/topofield_msgs::srv::dds_::PlanToText_/"
    from topofield_service.ros2.types import type_hash

    key += type_hash("topofield_msgs/srv/PlanToText")  # our own type: its hash is ours
    req = ts.types[srv_type("topofield_msgs/srv/PlanToText", "Request")](
        start=TS.deserialize_cdr(pose_cdr(*start), "geometry_msgs/msg/PoseStamped"), goal=text
    )
    reply = request(robot, key, cdr(req, srv_type("topofield_msgs/srv/PlanToText", "Request")), 1)
    resp = ts.deserialize_cdr(
        reply.ok.payload.to_bytes(), srv_type("topofield_msgs/srv/PlanToText", "Response")
    )
    result = json.loads(resp.result)
    assert result["goal_vertex"] == goal_id and len(resp.plan.poses) == len(result["waypoints"]) + 1
    last = resp.plan.poses[-1].pose.position
    w = result["waypoints"][-1]
    assert [last.x, last.y, last.z] == pytest.approx([w["x"], w["y"], w["z"]])


def odometry_cdr(x: float, y: float, z: float, frame: str = "map", stamp: float = 1.0) -> bytes:
    ps = TS.deserialize_cdr(pose_cdr(x, y, z, frame, stamp), "geometry_msgs/msg/PoseStamped")
    m = TS.types
    cov = np.zeros(36, dtype=np.float64)
    odom = m["nav_msgs/msg/Odometry"](
        header=ps.header,
        child_frame_id="base_link",
        pose=m["geometry_msgs/msg/PoseWithCovariance"](pose=ps.pose, covariance=cov),
        twist=m["geometry_msgs/msg/TwistWithCovariance"](
            twist=m["geometry_msgs/msg/Twist"](
                linear=m["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                angular=m["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            ),
            covariance=cov,
        ),
    )
    return bytes(TS.serialize_cdr(odom, "nav_msgs/msg/Odometry"))


def test_odometry_gets_its_region(
    robot: zenoh.Session, live: Live, topomap_doc: dict[str, Any]
) -> None:
    region = next(v for v in topomap_doc["vertices"] if v["node_type"] == "region")
    x, y, z = region["bbox_center"]
    regions = Regions(robot, live, "rover")
    key = f"{NS}/robot/rover/odom/nav_msgs::msg::dds_::Odometry_/{H['nav_msgs/msg/Odometry']}"
    wait_for_subscriber(robot, key)
    robot.put(key, odometry_cdr(x, y, z, stamp=21.0), attachment=attachment(1))
    answer = wait_until(lambda: regions.stamped(21.0), 20)[0]
    assert answer["robot"] == "rover" and answer["position"] == [x, y, z]
    regions.sub.undeclare()


def test_map_change_is_republished(robot: zenoh.Session, live: Live) -> None:
    """A reloaded scene (what a rebuild does) is put again on its latched topics."""
    seqs: list[int] = []
    sub = robot.declare_subscriber(
        MARKERS_KEY, lambda s: seqs.append(struct.unpack_from("<q", s.attachment.to_bytes())[0])
    )
    try:
        wait_for_subscriber(live.state.ros2.session, MARKERS_KEY)
        before = live.state.ros2.published["small"]
        live.state.registry.reload("small")
        wait_until(lambda: live.state.ros2.published["small"] > before and seqs, 30)
        assert seqs[-1] >= 2  # the sequence numbers of one publisher keep counting
    finally:
        sub.undeclare()


def test_rviz_config_names_the_served_topics(live: Live) -> None:
    import re
    from pathlib import Path

    text = (Path(__file__).parents[2] / "docs" / "ros2" / "topofield.rviz").read_text()
    topics = set(re.findall(r"Value: (/topofield/\S+)", text))
    b = live.state.ros2
    served = {b.fq_name("small", t) for t in ("occupancy", "topomap_markers")}
    assert served <= topics
    assert "Fixed Frame: map" in text
