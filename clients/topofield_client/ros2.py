"""A robot program's side of the service's ROS 2 face, without ROS and without numpy: the
rmw_zenoh keys, the attachment, and CDR for the few messages a robot exchanges with the service
(``geometry_msgs/PoseStamped`` out; ``std_msgs/String`` region answers, ``nav_msgs/Path`` and
``nav_msgs/OccupancyGrid`` in), and a camera's live frames (``sensor_msgs/Image``,
``sensor_msgs/CameraInfo``, ``tf2_msgs/TFMessage`` out: :class:`Ros2Camera`).

Layout per ros2/rmw_zenoh ``docs/design.md``: a topic is the zenoh key
``<domain_id>/<fully qualified name>/<type name>/<type hash>``; each publication carries an
attachment (sequence number and source timestamp as little-endian int64, one byte GID length,
the 16-byte GID). Payloads are XCDR1 little endian with the 4-byte encapsulation header, as
rmw_zenoh (Fast CDR) writes them.

A ROS 2 robot running ``rmw_zenoh_cpp`` needs none of this (it just publishes and subscribes);
this module is for a program that uses zenoh directly. A service with zenoh authentication
needs the session to carry credentials (``make_config(..., user=..., password=...)`` from
:mod:`topofield_client.zenoh`, or ``transport/auth/usrpwd`` in a ROS 2 robot's zenoh config);
with an API token, poses from a session without them are dropped::

    robot = Ros2Robot(session, "small", "r1")
    robot.subscribe_region(lambda region: print(region.region))
    robot.publish_pose(1.0, 2.0, 0.5)

    camera = Ros2Camera(session, "small", "r1")   # a service with ros2_frames takes its frames
    camera.publish_frame(rgb, depth_mm, 160, 120, (fx, fy, cx, cy), pose, stamp=12.5)
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import struct
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from topofield_client.models import RobotRegion

__all__ = [
    "TYPE_HASHES",
    "OccupancyGridMessage",
    "Ros2Camera",
    "Ros2Robot",
    "attachment",
    "decode_occupancy_grid",
    "decode_path",
    "decode_region",
    "decode_string",
    "encode_camera_info",
    "encode_image",
    "encode_pose_stamped",
    "encode_string",
    "encode_tf_message",
    "quaternion_of",
    "ros_name",
    "tf_key",
    "topic_key",
]

TYPE_HASHES = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "geometry_msgs/msg/PoseStamped": (
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    ),
    "nav_msgs/msg/OccupancyGrid": (
        "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7"
    ),
    "nav_msgs/msg/Path": "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b",
    "sensor_msgs/msg/Image": (
        "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
    ),
    "sensor_msgs/msg/CameraInfo": (
        "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"
    ),
    "tf2_msgs/msg/TFMessage": (
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
    ),
}
"""REP-2011 hashes of the ROS 2 (Jazzy) types used here, as ``ros2 topic info -v`` shows them."""

_HEADER = b"\x00\x01\x00\x00"  # CDR little endian
_NOT_NAME = re.compile(r"[^A-Za-z0-9_]")


def ros_name(scene_id: str) -> str:
    """A scene id as the ROS name token of its topics (``[A-Za-z0-9_]``, not starting with a
    digit), as the service names them: ``living-room`` -> ``living_room``, ``7701`` ->
    ``s_7701``."""
    name = _NOT_NAME.sub("_", scene_id)
    return f"s_{name}" if not name or name[0].isdigit() else name


def _type_part(ros_type: str) -> str:
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_/{TYPE_HASHES[ros_type]}"


def topic_key(
    scene_id: str, *parts: str, ros_type: str, domain_id: int = 0, namespace: str = "/topofield"
) -> str:
    """The zenoh key of a scene's topic, e.g. ``topic_key("small", "robot", "r1", "pose",
    ros_type="geometry_msgs/msg/PoseStamped")`` (the scene id as :func:`ros_name` writes it)."""
    fq = "/".join([namespace.strip("/"), ros_name(scene_id), *parts]).strip("/")
    return f"{domain_id}/{fq}/{_type_part(ros_type)}"


def tf_key(domain_id: int = 0, static: bool = False) -> str:
    """The zenoh key of the domain's ``/tf`` (or ``/tf_static``) topic."""
    return f"{domain_id}/{'tf_static' if static else 'tf'}/{_type_part('tf2_msgs/msg/TFMessage')}"


def attachment(sequence_number: int, gid: bytes, stamp_ns: int | None = None) -> bytes:
    """The rmw_zenoh attachment of a publication."""
    if len(gid) != 16:
        raise ValueError("a GID is 16 bytes")
    stamp = time.time_ns() if stamp_ns is None else stamp_ns
    return struct.pack("<qqB16s", sequence_number, stamp, 16, gid)


def _alignment(fmt: str) -> int:
    """CDR aligns a primitive to its size (the first of a run of one struct code)."""
    return struct.calcsize("<" + fmt.lstrip("0123456789")[0])


class _Writer:
    def __init__(self) -> None:
        self.buf = bytearray()

    def _align(self, n: int) -> None:
        self.buf += b"\0" * (-len(self.buf) % n)

    def put(self, fmt: str, *values: Any) -> None:
        self._align(_alignment(fmt))
        self.buf += struct.pack("<" + fmt, *values)

    def string(self, text: str) -> None:
        data = text.encode() + b"\0"
        self.put("I", len(data))
        self.buf += data


class _Reader:
    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[:2] != b"\x00\x01":
            raise ValueError("not little-endian CDR (encapsulation header 00 01)")
        self.data = memoryview(data)[4:]
        self.pos = 0

    def get(self, fmt: str) -> tuple[Any, ...]:
        self.pos += -self.pos % _alignment(fmt)
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.data):
            raise ValueError("truncated CDR")
        out = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += size
        return out

    def string(self) -> str:
        (n,) = self.get("I")
        if n == 0 or self.pos + n > len(self.data):
            raise ValueError("truncated CDR string")
        raw = bytes(self.data[self.pos : self.pos + n - 1])
        self.pos += n
        return raw.decode()

    def bytes_(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise ValueError("truncated CDR sequence")
        raw = bytes(self.data[self.pos : self.pos + n])
        self.pos += n
        return raw


def _write_header(w: _Writer, frame_id: str, stamp: float) -> None:
    sec = math.floor(stamp)
    w.put("iI", sec, int((stamp - sec) * 1e9))
    w.string(frame_id)


def _read_header(r: _Reader) -> tuple[float, str]:
    sec, nsec = r.get("iI")
    return sec + nsec * 1e-9, r.string()


def encode_pose_stamped(
    x: float,
    y: float,
    z: float,
    frame_id: str = "map",
    stamp: float | None = None,
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
) -> bytes:
    """``geometry_msgs/PoseStamped`` as CDR (``orientation``: x, y, z, w)."""
    w = _Writer()
    _write_header(w, frame_id, time.time() if stamp is None else stamp)
    w.put("3d", x, y, z)
    w.put("4d", *orientation)
    return _HEADER + bytes(w.buf)


def encode_string(text: str) -> bytes:
    """``std_msgs/String`` as CDR."""
    w = _Writer()
    w.string(text)
    return _HEADER + bytes(w.buf)


def encode_image(
    width: int,
    height: int,
    encoding: str,
    data: bytes,
    frame_id: str,
    stamp: float,
) -> bytes:
    """``sensor_msgs/Image`` as CDR: ``data`` row-major, little endian, ``len(data) // height``
    bytes a row (``rgb8``: 3 a pixel, ``16UC1``: 2)."""
    if height <= 0 or width <= 0 or len(data) % height:
        raise ValueError(f"{len(data)} bytes are not {height} rows of a {width}x{height} image")
    w = _Writer()
    _write_header(w, frame_id, stamp)
    w.put("II", height, width)
    w.string(encoding)
    w.put("B", 0)  # is_bigendian
    w.put("I", len(data) // height)  # step
    w.put("I", len(data))
    w.buf += data
    return _HEADER + bytes(w.buf)


def encode_camera_info(
    width: int,
    height: int,
    intrinsics: tuple[float, float, float, float],
    frame_id: str,
    stamp: float,
) -> bytes:
    """``sensor_msgs/CameraInfo`` of a pinhole camera without distortion (``intrinsics``:
    fx, fy, cx, cy in pixels)."""
    fx, fy, cx, cy = intrinsics
    w = _Writer()
    _write_header(w, frame_id, stamp)
    w.put("II", height, width)
    w.string("plumb_bob")
    w.put("I", 5)
    w.put("5d", 0.0, 0.0, 0.0, 0.0, 0.0)
    w.put("9d", fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0)  # k
    w.put("9d", 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)  # r
    w.put("12d", fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0)  # p
    w.put("II", 0, 0)  # binning
    w.put("4I", 0, 0, 0, 0)  # roi
    w.put("B", 0)  # do_rectify
    return _HEADER + bytes(w.buf)


def quaternion_of(rotation: Sequence[Sequence[float]]) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w) of a 3x3 rotation matrix (Shepperd's method)."""
    (a, b, c), (d, e, f), (g, h, i) = (tuple(float(v) for v in row) for row in rotation)
    trace = a + e + i
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = ((h - f) / s, (c - g) / s, (d - b) / s, s / 4)
    elif a > e and a > i:
        s = 2.0 * math.sqrt(1.0 + a - e - i)
        q = (s / 4, (b + d) / s, (c + g) / s, (h - f) / s)
    elif e > i:
        s = 2.0 * math.sqrt(1.0 + e - a - i)
        q = ((b + d) / s, s / 4, (f + h) / s, (c - g) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + i - a - e)
        q = ((c + g) / s, (f + h) / s, s / 4, (d - b) / s)
    n = math.sqrt(sum(x * x for x in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def encode_tf_message(
    transforms: Sequence[
        tuple[str, str, float, tuple[float, float, float], tuple[float, float, float, float]]
    ],
) -> bytes:
    """``tf2_msgs/TFMessage`` of ``(parent, child, stamp, translation, rotation xyzw)``
    transforms (each the child frame's pose in the parent frame)."""
    w = _Writer()
    w.put("I", len(transforms))
    for parent, child, stamp, t, q in transforms:
        _write_header(w, parent, stamp)
        w.string(child)
        w.put("3d", *t)
        w.put("4d", *q)
    return _HEADER + bytes(w.buf)


def decode_string(data: bytes) -> str:
    """``std_msgs/String`` -> its text."""
    return _Reader(data).string()


def decode_region(data: bytes) -> RobotRegion:
    """The service's answer on ``robot/<robot>/region`` (a String holding RobotRegion JSON)."""
    return RobotRegion.model_validate_json(decode_string(data))


def _read_pose(r: _Reader) -> tuple[float, float, float]:
    x, y, z = r.get("3d")
    r.get("4d")
    return (x, y, z)


def decode_path(data: bytes) -> list[tuple[float, float, float]]:
    """``nav_msgs/Path`` -> the positions of its poses."""
    r = _Reader(data)
    _read_header(r)
    (n,) = r.get("I")
    out = []
    for _ in range(n):
        _read_header(r)
        out.append(_read_pose(r))
    return out


@dataclass(frozen=True)
class OccupancyGridMessage:
    """A decoded ``nav_msgs/OccupancyGrid`` (Nav2 conventions: ``data`` row-major from the
    origin corner, 0 free, 100 occupied, -1 unknown)."""

    frame_id: str
    resolution: float
    width: int
    height: int
    origin: tuple[float, float, float]
    data: bytes
    """``width * height`` signed bytes (``struct.unpack(f"{n}b", data)`` or numpy ``int8``)."""


def decode_occupancy_grid(data: bytes) -> OccupancyGridMessage:
    r = _Reader(data)
    _, frame = _read_header(r)
    r.get("iI")  # map_load_time
    resolution, width, height = r.get("fII")
    origin = _read_pose(r)
    (n,) = r.get("I")
    if n != width * height:
        raise ValueError(f"grid data has {n} cells, not {width} x {height}")
    return OccupancyGridMessage(frame, resolution, width, height, origin, r.bytes_(n))


class Ros2Robot:
    """A robot on a zenoh session, talking to the service's ROS 2 topics."""

    def __init__(
        self,
        session: Any,
        scene_id: str,
        robot: str,
        *,
        domain_id: int = 0,
        namespace: str = "/topofield",
        frame_id: str = "map",
    ) -> None:
        self.session = session
        self.frame_id = frame_id
        self.pose_key = topic_key(
            scene_id,
            "robot",
            robot,
            "pose",
            ros_type="geometry_msgs/msg/PoseStamped",
            domain_id=domain_id,
            namespace=namespace,
        )
        self.region_key = topic_key(
            scene_id,
            "robot",
            robot,
            "region",
            ros_type="std_msgs/msg/String",
            domain_id=domain_id,
            namespace=namespace,
        )
        self.gid = os.urandom(16)
        self._seq = itertools.count(1)
        self._subs: list[Any] = []

    def publish_pose(self, x: float, y: float, z: float, stamp: float | None = None) -> None:
        """Put a PoseStamped in the fixed frame (with the rmw_zenoh attachment)."""
        data = encode_pose_stamped(x, y, z, self.frame_id, stamp)
        self.session.put(self.pose_key, data, attachment=attachment(next(self._seq), self.gid))

    def subscribe_region(self, callback: Callable[[RobotRegion], None]) -> Any:
        """Call ``callback`` with each region answer; returns the zenoh subscriber."""
        sub = self.session.declare_subscriber(
            self.region_key, lambda s: callback(decode_region(s.payload.to_bytes()))
        )
        self._subs.append(sub)
        return sub

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._subs.clear()


class Ros2Camera:
    """A robot's RGB-D camera on the service's live-frame topics (a service with
    ``ros2_frames``): ``<ns>/<scene>/robot/<robot>/{color,depth,camera_info,instances,
    instance_labels}`` and the camera's pose on ``/tf``. A live scene trains on the frames;
    a built scene folds them into its map; with ``ros2_live_start`` the first frames of an
    unknown scene id start a live scene.

    The service takes a frame when a depth image arrives (at most one a robot every
    ``ros2_frame_period_s``), pairing it with the newest colour image and camera info and
    posing it from ``/tf`` at the depth image's stamp: :meth:`publish_frame` puts them in
    that order, depth last.
    """

    def __init__(
        self,
        session: Any,
        scene_id: str,
        robot: str,
        *,
        domain_id: int = 0,
        namespace: str = "/topofield",
        frame_id: str = "map",
        camera_frame: str = "camera_optical",
    ) -> None:
        self.session = session
        self.frame_id = frame_id
        self.camera_frame = camera_frame
        """The camera's TF frame; a name with ``optical`` in it is an optical frame (x right,
        y down, z forward: the pose as given), any other a ROS body frame (x forward)."""

        def key(topic: str, ros_type: str) -> str:
            return topic_key(
                scene_id,
                "robot",
                robot,
                topic,
                ros_type=ros_type,
                domain_id=domain_id,
                namespace=namespace,
            )

        image, info = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo"
        self.keys = {
            "color": key("color", image),
            "depth": key("depth", image),
            "camera_info": key("camera_info", info),
            "instances": key("instances", image),
            "instance_labels": key("instance_labels", "std_msgs/msg/String"),
            "tf": tf_key(domain_id),
        }
        """Topic -> its zenoh key."""
        self.gid = os.urandom(16)
        self._seq = itertools.count(1)
        self.frames_sent = 0
        import zenoh  # the session's own library (the ``zenoh`` extra)

        self._block = zenoh.CongestionControl.BLOCK
        """Frames are put with congestion control BLOCK (rmw_zenoh's for a reliable, keep-all
        publisher): zenoh's default for a put drops a sample when the link is congested, and
        a depth image paired with the previous frame's colour is refused."""

    def _put(self, topic: str, data: bytes) -> None:
        self.session.put(
            self.keys[topic],
            data,
            attachment=attachment(next(self._seq), self.gid),
            congestion_control=self._block,
        )

    def publish_labels(self, labels: Mapping[int, str]) -> None:
        """The labels of the instance ids the ``instances`` images hold (what the service's
        ``annotations`` detector needs), as a String of JSON ``{"<id>": "<label>"}``."""
        self._put(
            "instance_labels", encode_string(json.dumps({str(k): v for k, v in labels.items()}))
        )

    def publish_frame(
        self,
        rgb: bytes,
        depth: bytes,
        width: int,
        height: int,
        intrinsics: tuple[float, float, float, float],
        pose: Sequence[float],
        stamp: float,
        instances: bytes | None = None,
    ) -> None:
        """One RGB-D frame: ``rgb`` (``rgb8``, ``height * width * 3`` bytes), ``depth``
        (``16UC1`` little endian, millimetres as ROS has it, 0 unknown), ``instances``
        (optional, ``16UC1`` instance ids, 0 none), the camera ``intrinsics`` (fx, fy, cx, cy)
        and its ``pose`` (16 numbers, row-major 4x4 camera-to-``frame_id``) at ``stamp``
        (seconds). The pose goes on ``/tf`` twice, 1 ms apart ending at the stamp: a TF
        buffer interpolates between samples and refuses gaps over half a second, so a camera
        publishing nothing else between frames is held still there."""
        if len(pose) != 16:
            raise ValueError(f"a pose is 16 numbers (a row-major 4x4), got {len(pose)}")
        m = [[float(pose[4 * r + c]) for c in range(4)] for r in range(4)]
        if len(rgb) != width * height * 3 or len(depth) != width * height * 2:
            raise ValueError(f"rgb8 and 16UC1 images of {width}x{height} expected")
        t = (m[0][3], m[1][3], m[2][3])
        q = quaternion_of([row[:3] for row in m[:3]])
        cam = self.camera_frame
        self._put("camera_info", encode_camera_info(width, height, intrinsics, cam, stamp))
        self._put("color", encode_image(width, height, "rgb8", rgb, cam, stamp))
        if instances is not None:
            self._put("instances", encode_image(width, height, "16UC1", instances, cam, stamp))
        tf = [(self.frame_id, cam, s, t, q) for s in (stamp - 0.001, stamp)]
        self._put("tf", encode_tf_message(tf))
        self._put("depth", encode_image(width, height, "16UC1", depth, cam, stamp))
        self.frames_sent += 1
