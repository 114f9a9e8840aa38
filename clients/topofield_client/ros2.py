"""A robot program's side of the service's ROS 2 face, without ROS and without numpy: the
rmw_zenoh keys, the attachment, and CDR for the few messages a robot exchanges with the service
(``geometry_msgs/PoseStamped`` out; ``std_msgs/String`` region answers, ``nav_msgs/Path`` and
``nav_msgs/OccupancyGrid`` in).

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
"""

from __future__ import annotations

import itertools
import math
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from topofield_client.models import RobotRegion

__all__ = [
    "TYPE_HASHES",
    "OccupancyGridMessage",
    "Ros2Robot",
    "attachment",
    "decode_occupancy_grid",
    "decode_path",
    "decode_region",
    "decode_string",
    "encode_pose_stamped",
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
}
"""REP-2011 hashes of the ROS 2 (Jazzy) types used here, as ``ros2 topic info -v`` shows them."""

_HEADER = b"\x00\x01\x00\x00"  # CDR little endian


def topic_key(
    scene_id: str, *parts: str, ros_type: str, domain_id: int = 0, namespace: str = "/topofield"
) -> str:
    """The zenoh key of a scene's topic, e.g. ``topic_key("small", "robot", "r1", "pose",
    ros_type="geometry_msgs/msg/PoseStamped")``."""
    pkg, kind, name = ros_type.split("/")
    fq = "/".join([namespace.strip("/"), scene_id, *parts]).strip("/")
    return f"{domain_id}/{fq}/{pkg}::{kind}::dds_::{name}_/{TYPE_HASHES[ros_type]}"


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
