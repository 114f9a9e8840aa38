"""``topofield_client.ros2`` (hand-written CDR, no ROS, no numpy) against rosbags' CDR, and a
robot program following its region over the live service's ROS 2 topics."""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore

from tests.service.live import Live, wait_until
from tests.zenoh_wait import wait_for_subscriber
from topofield_client import ros2
from topofield_client.zenoh import make_config

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types


def header(frame: str, sec: int = 3, nsec: int = 250_000_000) -> Any:
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame
    )


def pose(x: float, y: float, z: float) -> Any:
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.6, w=0.8),
    )


@pytest.mark.parametrize("frame", ["map", "", "a_longer_frame_name"])
def test_pose_stamped_is_what_rosbags_reads(frame: str) -> None:
    data = ros2.encode_pose_stamped(1.5, -2.0, 0.25, frame, 3.25, (0.0, 0.0, 0.6, 0.8))
    msg = TS.deserialize_cdr(data, "geometry_msgs/msg/PoseStamped")
    assert msg.header.frame_id == frame and (msg.header.stamp.sec, msg.header.stamp.nanosec) == (
        3,
        250_000_000,
    )
    p = msg.pose.position
    assert (p.x, p.y, p.z) == (1.5, -2.0, 0.25) and msg.pose.orientation.w == 0.8
    assert data == bytes(TS.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def test_decoders_read_what_rosbags_writes() -> None:
    s = bytes(TS.serialize_cdr(T["std_msgs/msg/String"](data="kitchen ü"), "std_msgs/msg/String"))
    assert ros2.decode_string(s) == "kitchen ü"
    poses = [
        T["geometry_msgs/msg/PoseStamped"](header=header("map"), pose=pose(float(i), 2.0 * i, 0.5))
        for i in range(3)
    ]
    path = T["nav_msgs/msg/Path"](header=header("map"), poses=poses)
    data = bytes(TS.serialize_cdr(path, "nav_msgs/msg/Path"))
    assert ros2.decode_path(data) == [(0.0, 0.0, 0.5), (1.0, 2.0, 0.5), (2.0, 4.0, 0.5)]
    cells = np.array([0, 100, -1, 0, 0, 100], dtype=np.int8)
    info = T["nav_msgs/msg/MapMetaData"](
        map_load_time=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
        resolution=0.05,
        width=3,
        height=2,
        origin=pose(-1.0, -2.0, 0.0),
    )
    grid = T["nav_msgs/msg/OccupancyGrid"](header=header("map"), info=info, data=cells)
    g = ros2.decode_occupancy_grid(bytes(TS.serialize_cdr(grid, "nav_msgs/msg/OccupancyGrid")))
    assert (g.width, g.height, g.origin, g.frame_id) == (3, 2, (-1.0, -2.0, 0.0), "map")
    assert g.resolution == pytest.approx(0.05, rel=1e-6)
    assert list(struct.unpack("6b", g.data)) == cells.tolist()
    with pytest.raises(ValueError, match="truncated"):
        ros2.decode_path(data[:-9])
    with pytest.raises(ValueError, match="not little-endian CDR"):
        ros2.decode_string(b"\x01\x00\x00\x00")  # big-endian header


def test_attachment_layout() -> None:
    att = ros2.attachment(7, b"g" * 16, stamp_ns=123)
    assert len(att) == 33 and att[:16] == struct.pack("<qq", 7, 123) and att[16] == 16


def test_keys_match_the_service(live: Live) -> None:
    b = live.state.ros2
    assert ros2.topic_key("small", "occupancy", ros_type="nav_msgs/msg/OccupancyGrid") == b.key(
        b.fq_name("small", "occupancy"), "nav_msgs/msg/OccupancyGrid"
    )


def test_a_robot_follows_its_region(live: Live) -> None:
    tm = live.state.registry.get("small").topomap
    center = [float(v) for v in tm.regions()[0].bbox_center]
    session = zenoh.open(make_config("peer", connect=[live.zenoh_endpoint], multicast=False))
    try:
        robot = ros2.Ros2Robot(session, "small", "walle")
        answers: list[Any] = []
        robot.subscribe_region(answers.append)
        wait_for_subscriber(live.state.ros2.session, robot.region_key)
        wait_for_subscriber(session, robot.pose_key)
        robot.publish_pose(*center, stamp=5.0)
        got = wait_until(lambda: answers, 20)[0]
        assert got.robot == "walle" and got.position == center and got.stamp == 5.0
        robot.close()
    finally:
        session.close()


def test_the_example_follows_a_robot(live: Live) -> None:
    import subprocess
    import sys
    from pathlib import Path

    tm = live.state.registry.get("small").topomap
    a, b = (tm.regions()[i].bbox_center for i in (0, -1))
    example = Path(__file__).parents[2] / "examples" / "ros2_follow_region.py"
    args = ["--connect", live.zenoh_endpoint, "--scene", "small", "--robot", "example"]
    args += ["--steps", "2", "--from", ",".join(map(str, a)), "--to", ",".join(map(str, b))]
    p = subprocess.run(
        [sys.executable, str(example), *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 0, p.stderr
    lines = [line for line in p.stdout.splitlines() if "->" in line]
    assert lines and all("(vertex" in line for line in lines)


def test_camera_messages_are_what_rosbags_reads() -> None:
    rgb = bytes(range(2 * 3 * 3))  # 3x2 rgb8
    img = TS.deserialize_cdr(
        ros2.encode_image(3, 2, "rgb8", rgb, "camera_optical", 7.5), "sensor_msgs/msg/Image"
    )
    assert (img.width, img.height, img.encoding, img.step) == (3, 2, "rgb8", 9)
    assert bytes(img.data) == rgb and img.header.stamp.nanosec == 500_000_000
    info = TS.deserialize_cdr(
        ros2.encode_camera_info(160, 120, (100.0, 101.0, 80.5, 60.5), "cam", 1.0),
        "sensor_msgs/msg/CameraInfo",
    )
    assert (info.width, info.height) == (160, 120)
    assert info.k.tolist() == [100.0, 0.0, 80.5, 0.0, 101.0, 60.5, 0.0, 0.0, 1.0]
    assert info.d.tolist() == [0.0] * 5 and info.p[5] == 101.0
    theta = 0.7
    rot = [
        [math.cos(theta), -math.sin(theta), 0.0],
        [math.sin(theta), math.cos(theta), 0.0],
        [0.0, 0.0, 1.0],
    ]
    q = ros2.quaternion_of(rot)
    assert q == pytest.approx((0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)))
    data = ros2.encode_tf_message([("map", "cam", 2.0, (1.0, 2.0, 3.0), q)])
    tf = TS.deserialize_cdr(data, "tf2_msgs/msg/TFMessage")
    (t,) = tf.transforms
    assert (t.header.frame_id, t.child_frame_id) == ("map", "cam")
    assert (t.transform.translation.x, t.transform.rotation.w) == (1.0, q[3])
    assert ros2.decode_string(ros2.encode_string('{"3": "bed"}')) == '{"3": "bed"}'
    with pytest.raises(ValueError, match="rows"):
        ros2.encode_image(3, 2, "rgb8", rgb[:-1], "c", 0.0)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_quaternions_of_half_turns(axis: int) -> None:
    """A half turn has trace -1: the branches of Shepperd's method without the trace."""
    from scipy.spatial.transform import Rotation

    rotvec = np.zeros(3)
    rotvec[axis] = np.pi
    m = Rotation.from_rotvec(rotvec).as_matrix()
    q = np.array(ros2.quaternion_of(m.tolist()))
    want = Rotation.from_matrix(m).as_quat()
    assert min(np.abs(q - want).max(), np.abs(q + want).max()) < 1e-12


def test_scene_ids_become_ros_names() -> None:
    assert ros2.ros_name("living-room") == "living_room" and ros2.ros_name("7701") == "s_7701"
    key = ros2.topic_key("a-b", "robot", "r", "depth", ros_type="sensor_msgs/msg/Image")
    assert key.startswith("0/topofield/a_b/robot/r/depth/sensor_msgs::msg::dds_::Image_/RIHS01_")
    assert ros2.tf_key().startswith("0/tf/tf2_msgs::msg::dds_::TFMessage_/")
