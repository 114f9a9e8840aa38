"""Opening a ROS bag and reading its messages: the message types this reader knows, the bag's
topics, messages in bag order with one clear error for corrupt data, and the stamp and
frame_id read straight from a serialised message's header bytes.

ROS 1 ``.bag`` files and ROS 2 bag directories (sqlite3 or MCAP), or a bare MCAP file, through
the pure-Python ``rosbags`` library (``AnyReader``).
"""

from __future__ import annotations

import struct
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from topofield.errors import ScanFormatError, TopoFieldError

if TYPE_CHECKING:  # imported where a bag is opened, with a clear error without rosbags
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import Connection

__all__ = [
    "CAMERA_INFO",
    "COMPRESSED",
    "IMAGE",
    "ODOMETRY",
    "POSE_STAMPED",
    "TF",
    "TRANSFORM_STAMPED",
    "TopicSummary",
    "bag_data",
    "bag_topics",
    "deserialize",
    "header_stamp",
    "is_rosbag",
    "messages",
    "open_bag",
    "raw_frame_id",
    "raw_stamp",
]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"


@dataclass
class TopicSummary:
    """One topic of a bag."""

    topic: str
    msgtype: str
    count: int
    kind: str
    """``image``, ``compressed_image``, ``camera_info``, ``tf``, ``pose`` or ``other``."""


_KINDS = {
    IMAGE: "image",
    COMPRESSED: "compressed_image",
    CAMERA_INFO: "camera_info",
    TF: "tf",
    POSE_STAMPED: "pose",
    ODOMETRY: "pose",
}


def is_rosbag(path: Path) -> bool:
    """A ROS 1 ``.bag`` file, a ROS 2 bag directory (``metadata.yaml``) or a bare ROS 2 MCAP
    file (``.mcap`` without the bag directory around it: rosbags reads it directly, the
    topics, types and counts come from the file's own schemas and summary, so no
    ``metadata.yaml`` is needed)."""
    p = Path(path)
    return (p.is_file() and p.suffix in (".bag", ".mcap")) or (
        p.is_dir() and (p / "metadata.yaml").is_file()
    )


def open_bag(path: Path) -> AnyReader:
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:  # pragma: no cover - a core dependency
        raise ScanFormatError("reading ROS bags needs the rosbags package", path) from exc
    if not is_rosbag(path):
        raise ScanFormatError(
            "not a ROS bag (a ROS 1 .bag file, a ROS 2 bag directory with metadata.yaml, or a "
            "ROS 2 .mcap file)",
            path,
        )
    try:
        reader = AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # rosbags raises its own errors for broken bags
        raise ScanFormatError(f"cannot open the bag ({type(exc).__name__}: {exc})", path) from exc
    return reader


def bag_topics(path: str | Path) -> list[TopicSummary]:
    """The bag's topics with their types, message counts and what they are for this reader."""
    reader = open_bag(Path(path))
    try:
        counts: dict[tuple[str, str], int] = defaultdict(int)
        for c in reader.connections:
            counts[(c.topic, c.msgtype)] += int(c.msgcount)
    finally:
        reader.close()
    return [TopicSummary(t, m, n, _KINDS.get(m, "other")) for (t, m), n in sorted(counts.items())]


def raw_stamp(raw: bytes | memoryview, is2: bool) -> int:
    """``header.stamp`` in nanoseconds from the first bytes of a serialised message whose first
    field is a ``std_msgs/Header``: CDR (4-byte encapsulation, int32 sec, uint32 nanosec) or
    ROS 1 (uint32 seq, uint32 secs, uint32 nsecs) put it at the same offsets."""
    if is2:
        little = raw[1] == 1
        sec, nsec = struct.unpack_from("<iI" if little else ">iI", raw, 4)
    else:
        sec, nsec = struct.unpack_from("<II", raw, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


def deserialize(reader: AnyReader, raw: bytes, msgtype: str) -> Any:
    """The message ``raw`` of type ``msgtype``: a rosbags message object whose fields depend on
    its type (rosbags types it ``object``), read by field name, as ROS messages are."""
    return reader.deserialize(raw, msgtype)


def header_stamp(header: Any) -> int:
    s = header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def raw_frame_id(raw: bytes | memoryview, is2: bool) -> str:
    little = (raw[1] == 1) if is2 else True
    (n,) = struct.unpack_from("<I" if little else ">I", raw, 12)
    return bytes(raw[16 : 16 + n]).split(b"\0")[0].decode("utf-8", "replace")


def messages(
    reader: AnyReader, connections: list[Connection], path: Path
) -> Iterator[tuple[Connection, int, bytes]]:
    """The messages of ``connections`` in bag order; an error while reading them (a corrupt
    chunk or record, a failed checksum) is a :class:`ScanFormatError` (see :func:`bag_data`)."""
    if not connections:
        return
    it = iter(reader.messages(connections=connections))
    while True:
        with bag_data(path):
            try:
                item = next(it)
            except StopIteration:
                return
        yield item


@contextmanager
def bag_data(path: Path) -> Iterator[None]:
    """Errors while reading or decoding the bag's messages are the bag's fault: one
    :class:`ScanFormatError` (corrupt or truncated data), not a traceback. A ROS 1 bag has no
    checksums, so corrupt chunk bytes show only when they break a record or a message; an MCAP
    chunk's ``uncompressed_crc`` (MCAP spec, Chunk record: CRC-32 of the uncompressed records,
    0 = not computed) is verified by rosbags' reader as each chunk is read, and its "Chunk
    checksum mismatch" lands here too."""
    try:
        yield
    except TopoFieldError:
        raise
    except Exception as exc:
        text = " ".join(str(exc).split())[:200] or "no detail"
        raise ScanFormatError(
            f"the bag's data is corrupt or truncated ({type(exc).__name__}: {text})", path
        ) from exc
