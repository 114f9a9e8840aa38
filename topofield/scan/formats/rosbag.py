"""ROS bags as scans: ROS 1 ``.bag`` files and ROS 2 bag directories (sqlite3 or MCAP), read
with the pure-Python ``rosbags`` library (no ROS install).

What is read:

- colour: ``sensor_msgs/Image`` (``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono8``) or
  ``sensor_msgs/CompressedImage`` (JPEG / PNG);
- depth: ``sensor_msgs/Image`` in ``16UC1`` / ``mono16`` (millimetres, ``depth_scale``) or
  ``32FC1`` (metres), or a ``compressedDepth`` ``CompressedImage`` (PNG of ``16UC1``, or of
  ``32FC1`` quantised as inverse depth, as ``compressed_depth_image_transport`` writes them).
  The depth must be registered to the colour camera (the ``aligned_depth_to_color`` topics);
  colour is resized to the depth's size when the two differ;
- the camera: ``sensor_msgs/CameraInfo`` (K; scaled to the depth's size). ``plumb_bob`` and
  ``rational_polynomial`` distortion is undone (both images are resampled to the same pinhole
  camera K: colour bilinearly, depth by nearest neighbour so no depth is made up across an
  edge); any other distortion model is refused with a message naming it;
- poses: the camera's frame (the images' ``header.frame_id``) in a fixed frame (``map`` by
  default, or ``odom``) through the TF tree of ``/tf`` and ``/tf_static``, interpolated at each
  depth image's stamp (translation linearly, rotation by slerp); an optional
  ``geometry_msgs/PoseStamped`` or ``nav_msgs/Odometry`` topic adds its pose as one more
  transform (``header.frame_id`` -> ``child_frame_id``, or ``pose_child_frame`` for a
  PoseStamped), so a robot that publishes odometry but no TF still works.

Conventions, converted once here: REP 103 / 105 fixed frames are metres with z up, as ours
are. A camera frame named ``*optical*`` has the ROS optical axes (z forward, x right, y down),
which are our OpenCV camera axes, so its pose is used as it is; a camera frame without
``optical`` in its name is taken to have REP 103 body axes (x forward, y left, z up) and is
rotated to optical axes (``camera_axes`` overrides the guess).

Reading is two passes over the bag: the first reads TF, camera info and only the stamps of the
image messages (the first 12 bytes of a message: its header), pairs colour with depth by stamp
(``pair_tolerance``), looks up the poses and thins the frames (``min_interval`` seconds,
``min_translation`` metres / ``min_rotation_deg`` degrees since the last kept frame, and
``max_frames``); the second decodes only the kept images and streams them into a native scan
(:class:`~topofield.scan.formats.native.NativeScanWriter`). :func:`read_rosbag` does that into
a temporary directory (removed when the scan is garbage-collected), so ``open_scan(bag)`` and
``topofield build BAG`` read a bag directly; ``topofield scan import`` writes the scan where
it is asked to.
"""

from __future__ import annotations

import io
import itertools
import shutil
import struct
import tempfile
import weakref
from collections import defaultdict, deque
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np
from PIL import Image

from topofield.errors import ScanFormatError, TopoFieldError
from topofield.scan.camera import Intrinsics
from topofield.scan.formats._common import resize_rgb
from topofield.scan.frame import Frame
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan

__all__ = [
    "BagImportConfig",
    "BagImportReport",
    "TopicSummary",
    "TransformTree",
    "bag_topics",
    "camera_from_info",
    "import_rosbag",
    "is_rosbag",
    "read_rosbag",
    "ros_frame",
]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"

COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")

BODY_TO_OPTICAL = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
"""Optical axes (x right, y down, z forward) in REP 103 body axes (x forward, y left, z up):
``T_fixed_optical = T_fixed_body @ BODY_TO_OPTICAL``."""


@dataclass
class BagImportConfig:
    """How a bag becomes a scan. Topics left None are picked when the bag has exactly one
    candidate (else the error lists the candidates)."""

    color_topic: str | None = None
    """``sensor_msgs/Image`` or ``CompressedImage`` topic of the colour camera."""
    depth_topic: str | None = None
    """Depth topic, registered to the colour camera."""
    info_topic: str | None = None
    """``sensor_msgs/CameraInfo`` topic of the (colour / registered depth) camera."""
    fixed_frame: str = "map"
    """The world frame the poses are expressed in (REP 105: ``map`` or ``odom``)."""
    camera_frame: str | None = None
    """The camera's TF frame; None: the depth images' ``header.frame_id``."""
    camera_axes: Literal["auto", "optical", "body"] = "auto"
    """Axes of ``camera_frame``: ``optical`` (z forward, x right, y down), ``body`` (REP 103:
    x forward, y left, z up) or ``auto``: optical when the frame's name contains "optical"."""
    pose_topic: str | None = None
    """A ``PoseStamped`` / ``Odometry`` topic to use as one more transform (optional)."""
    pose_child_frame: str = "base_link"
    """The frame a ``PoseStamped`` on ``pose_topic`` is the pose of (Odometry names its own)."""
    pair_tolerance: float = 0.02
    """Largest |colour stamp - depth stamp| of a pair, seconds."""
    tf_tolerance: float = 0.05
    """How far (seconds) a pose may be extrapolated past the first / last transform of a
    moving TF edge; stamps further out are dropped (counted in the report)."""
    max_tf_gap: float = 0.5
    """Largest gap (seconds) between two transforms of an edge that is interpolated over."""
    min_interval: float = 0.0
    """Keep a frame only this many seconds after the last kept one."""
    min_translation: float = 0.0
    """With ``min_rotation_deg``: keep a frame only when the camera moved this far (metres) or
    turned this much (degrees) since the last kept one (0 and 0: no motion test)."""
    min_rotation_deg: float = 0.0
    max_frames: int | None = None
    """Keep at most this many frames, evenly spread over the kept ones."""
    depth_scale: float = 1000.0
    """``16UC1`` depth units per metre (1000: millimetres, the ROS convention)."""
    depth_range: tuple[float, float] = (0.1, 10.0)
    """Depth readings outside (min, max] metres count as missing."""
    progress: bool = False
    """Show a progress bar (tqdm) while decoding."""


@dataclass
class BagImportReport:
    """What an import found and wrote."""

    path: str
    color_topic: str
    depth_topic: str
    info_topic: str
    camera_frame: str
    fixed_frame: str
    color_messages: int
    depth_messages: int
    pairs: int
    """Colour images with a depth image within the tolerance."""
    without_pose: int
    """Pairs dropped because no pose could be looked up at their stamp."""
    frames: int
    """Frames written after thinning."""
    intrinsics: dict[str, Any]
    distortion: str
    bytes_read: int = 0
    """Bytes of the image messages decoded."""
    seconds: float = 0.0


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


# --- opening ----------------------------------------------------------------------------------


def is_rosbag(path: Path) -> bool:
    """A ROS 1 ``.bag`` file, a ROS 2 bag directory (``metadata.yaml``) or a bare ROS 2 MCAP
    file (``.mcap`` without the bag directory around it: rosbags reads it directly, the
    topics, types and counts come from the file's own schemas and summary, so no
    ``metadata.yaml`` is needed)."""
    p = Path(path)
    return (p.is_file() and p.suffix in (".bag", ".mcap")) or (
        p.is_dir() and (p / "metadata.yaml").is_file()
    )


def _reader(path: Path) -> Any:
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
    reader = _reader(Path(path))
    try:
        counts: dict[tuple[str, str], int] = defaultdict(int)
        for c in reader.connections:
            counts[(c.topic, c.msgtype)] += int(c.msgcount)
    finally:
        reader.close()
    return [TopicSummary(t, m, n, _KINDS.get(m, "other")) for (t, m), n in sorted(counts.items())]


def _describe(topics: list[TopicSummary], kinds: Iterable[str]) -> str:
    wanted = set(kinds)
    listed = [f"{t.topic} ({t.msgtype.replace('/msg/', '/')}, {t.count})" for t in topics]
    hits = [s for s, t in zip(listed, topics, strict=True) if t.kind in wanted]
    return ", ".join(hits) if hits else "none; the bag holds " + (", ".join(listed) or "nothing")


def _pick(
    topics: list[TopicSummary],
    given: str | None,
    kinds: tuple[str, ...],
    what: str,
    flag: str,
    path: Path,
    accept: Callable[[str], bool] = lambda _t: True,
) -> TopicSummary:
    if given is not None:
        for t in topics:
            if t.topic == given:
                if t.kind not in kinds:
                    raise ScanFormatError(
                        f"{what} topic {given} is a {t.msgtype}, not one of "
                        f"{', '.join(k for k in kinds)} topics",
                        path,
                    )
                return t
        raise ScanFormatError(
            f"{what} topic {given} is not in the bag; {what} candidates: "
            f"{_describe(topics, kinds)}",
            path,
        )
    cands = [t for t in topics if t.kind in kinds and accept(t.topic)]
    if len(cands) == 1:
        return cands[0]
    if not cands:
        raise ScanFormatError(
            f"the bag has no {what} topic; candidates: {_describe(topics, kinds)}", path
        )
    raise ScanFormatError(
        f"several {what} topics, pass {flag}: " + ", ".join(c.topic for c in cands), path
    )


def _is_depth_name(topic: str) -> bool:
    return "depth" in topic.lower()


# --- stamps and transforms --------------------------------------------------------------------


def _raw_stamp(raw: bytes | memoryview, is2: bool) -> int:
    """``header.stamp`` in nanoseconds from the first bytes of a serialised message whose first
    field is a ``std_msgs/Header``: CDR (4-byte encapsulation, int32 sec, uint32 nanosec) or
    ROS 1 (uint32 seq, uint32 secs, uint32 nsecs) put it at the same offsets."""
    if is2:
        little = raw[1] == 1
        sec, nsec = struct.unpack_from("<iI" if little else ">iI", raw, 4)
    else:
        sec, nsec = struct.unpack_from("<II", raw, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


def _stamp(header: Any) -> int:
    s = header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def _frame(name: str) -> str:
    return name.lstrip("/")


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(x, y, z, w) unit quaternion -> 3x3 rotation."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """3x3 rotation -> (x, y, z, w) unit quaternion."""
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(np.asarray(r, dtype=np.float64)).as_quat())


def _slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
    else:
        th = np.arccos(d)
        q = (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)
    return cast(np.ndarray, q / np.linalg.norm(q))


def _rigid(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(q)
    m[:3, 3] = t
    return m


def _inverse(m: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


class TransformTree:
    """A TF buffer: static and time-stamped transforms ``parent -> child`` (the child frame's
    pose in the parent), looked up between any two connected frames at a time."""

    def __init__(self, tf_tolerance: float = 0.05, max_gap: float = 0.5) -> None:
        self.tolerance_ns = int(tf_tolerance * 1e9)
        self.max_gap_ns = int(max_gap * 1e9)
        self._static: dict[tuple[str, str], np.ndarray] = {}
        self._samples: dict[tuple[str, str], list[tuple[int, np.ndarray, np.ndarray]]] = (
            defaultdict(list)
        )
        self._dynamic: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._adjacent: dict[str, set[str]] = defaultdict(set)

    def add(
        self, parent: str, child: str, stamp_ns: int, t: np.ndarray, q: np.ndarray, static: bool
    ) -> None:
        parent, child = _frame(parent), _frame(child)
        key = (parent, child)
        if static:
            self._static[key] = _rigid(t, q)
        else:
            self._samples[key].append((stamp_ns, np.asarray(t, float), np.asarray(q, float)))
            self._dynamic.pop(key, None)
        self._adjacent[parent].add(child)
        self._adjacent[child].add(parent)

    @property
    def frames(self) -> list[str]:
        return sorted(self._adjacent)

    def prune(self, before_ns: int) -> None:
        """Forget moving transforms stamped before ``before_ns`` (the horizon of a live buffer;
        the newest sample of each edge is kept)."""
        for key, samples in self._samples.items():
            newest = max(x[0] for x in samples) if samples else 0
            kept = [x for x in samples if x[0] >= min(before_ns, newest)]
            if len(kept) != len(samples):
                self._samples[key] = kept
                self._dynamic.pop(key, None)

    def _edge(self, key: tuple[str, str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if key not in self._dynamic:
            s = sorted(self._samples[key], key=lambda x: x[0])
            self._dynamic[key] = (
                np.array([x[0] for x in s], dtype=np.int64),
                np.array([x[1] for x in s]),
                np.array([x[2] for x in s]),
            )
        return self._dynamic[key]

    def _at(self, key: tuple[str, str], stamp_ns: int) -> np.ndarray | None:
        if key in self._static:
            return self._static[key]
        times, ts, qs = self._edge(key)
        if stamp_ns < times[0] - self.tolerance_ns or stamp_ns > times[-1] + self.tolerance_ns:
            return None
        k = int(np.searchsorted(times, stamp_ns))
        if k == 0:
            return _rigid(ts[0], qs[0])
        if k >= len(times):
            return _rigid(ts[-1], qs[-1])
        t0, t1 = times[k - 1], times[k]
        if t1 - t0 > self.max_gap_ns:
            return None
        a = (stamp_ns - t0) / (t1 - t0) if t1 > t0 else 0.0
        return _rigid(ts[k - 1] + a * (ts[k] - ts[k - 1]), _slerp(qs[k - 1], qs[k], a))

    def path(self, source: str, target: str) -> list[str] | None:
        """The frames from ``source`` to ``target`` (both included), None when unconnected."""
        source, target = _frame(source), _frame(target)
        if source not in self._adjacent or target not in self._adjacent:
            return None
        prev: dict[str, str | None] = {source: None}
        queue = deque([source])
        while queue:
            f = queue.popleft()
            if f == target:
                out = [f]
                while prev[out[-1]] is not None:
                    out.append(prev[out[-1]])  # type: ignore[arg-type]
                return out[::-1]
            for n in sorted(self._adjacent[f]):
                if n not in prev:
                    prev[n] = f
                    queue.append(n)
        return None

    def lookup(
        self, fixed: str, frame: str, stamp_ns: int, path: list[str] | None = None
    ) -> np.ndarray | None:
        """``frame``'s pose in ``fixed`` (4x4) at ``stamp_ns``; None when a moving edge on the
        way has no transform near that time (or the frames are unconnected)."""
        path = path if path is not None else self.path(fixed, frame)
        if path is None:
            return None
        out = np.eye(4)
        for a, b in itertools.pairwise(path):
            if (a, b) in self._static or (a, b) in self._samples:
                m = self._at((a, b), stamp_ns)
            else:
                m = self._at((b, a), stamp_ns)
                m = None if m is None else _inverse(m)
            if m is None:
                return None
            out = out @ m
        return out


# --- image decoding ---------------------------------------------------------------------------


def _image_array(msg: Any, where: str) -> np.ndarray:
    """An Image message's pixels as (H, W[, C]) in its own dtype (row stride and byte order
    honoured)."""
    enc = str(msg.encoding)
    dtypes = {
        "rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "rgba8": (np.uint8, 4),
        "bgra8": (np.uint8, 4), "mono8": (np.uint8, 1), "8UC1": (np.uint8, 1),
        "8UC3": (np.uint8, 3), "16UC1": (np.uint16, 1), "mono16": (np.uint16, 1),
        "32FC1": (np.float32, 1),
    }  # fmt: skip
    if enc not in dtypes:
        raise ScanFormatError(f"image encoding {enc!r} is not supported", where)
    dt, ch = dtypes[enc]
    dtype = np.dtype(dt).newbyteorder(">" if msg.is_bigendian else "<")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * ch * dtype.itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < row or data.size < step * h:
        raise ScanFormatError(
            f"image data is {data.size} bytes, too short for {w}x{h} {enc} (step {step})", where
        )
    rows = data[: step * h].reshape(h, step)[:, :row]
    arr = (
        np.ascontiguousarray(rows).view(dtype).reshape(h, w, ch)
        if ch > 1
        else (np.ascontiguousarray(rows).view(dtype).reshape(h, w))
    )
    return arr.astype(dtype.newbyteorder("="), copy=False)


def decode_color(msg: Any, msgtype: str, where: str) -> np.ndarray:
    """A colour message -> (H, W, 3) uint8 RGB."""
    if msgtype == COMPRESSED:
        data = bytes(np.asarray(msg.data, dtype=np.uint8))
        try:
            img = Image.open(io.BytesIO(data))
            img.load()
        except Exception as exc:
            raise ScanFormatError(
                f"cannot decode compressed colour ({msg.format!r}: {exc})", where
            ) from exc
        return np.asarray(img.convert("RGB"), dtype=np.uint8)
    enc = str(msg.encoding)
    if enc not in COLOR_ENCODINGS and enc not in ("8UC3",):
        raise ScanFormatError(
            f"colour encoding {enc!r} is not supported (one of {', '.join(COLOR_ENCODINGS)})",
            where,
        )
    arr = _image_array(msg, where)
    if arr.ndim == 2:
        return np.repeat(arr[:, :, None], 3, axis=2)
    if enc.startswith("bgr"):
        arr = arr[:, :, 2::-1]
    return np.ascontiguousarray(arr[:, :, :3])


def _depth_encoding_error(enc: str, where: str) -> ScanFormatError:
    return ScanFormatError(
        f"depth encoding {enc!r} is not supported: use 16UC1 / mono16 (millimetres) or 32FC1 "
        "(metres), raw or compressedDepth",
        where,
    )


def decode_depth(msg: Any, msgtype: str, depth_scale: float, where: str) -> np.ndarray:
    """A depth message -> (H, W) float32 metres, 0 where missing."""
    if msgtype == COMPRESSED:
        fmt = str(msg.format)
        enc = fmt.split(";")[0].strip()
        if "compressedDepth" not in fmt:
            raise ScanFormatError(
                f"compressed depth must be a compressedDepth image, got format {fmt!r}", where
            )
        data = bytes(np.asarray(msg.data, dtype=np.uint8))
        if len(data) < 12:
            raise ScanFormatError("compressedDepth message is shorter than its header", where)
        _kind, quant_a, quant_b = struct.unpack_from("<iff", data, 0)
        try:
            img = Image.open(io.BytesIO(data[12:]))
            img.load()
            raw = np.asarray(img)
        except Exception as exc:
            raise ScanFormatError(f"cannot decode compressedDepth PNG ({exc})", where) from exc
        if enc in ("16UC1", "mono16"):
            return (raw.astype(np.float32) / np.float32(depth_scale)).astype(np.float32)
        if enc == "32FC1":  # inverse depth quantised: depth = a / (v - b), 0 = missing
            v = raw.astype(np.float32)
            with np.errstate(divide="ignore", invalid="ignore"):
                d = np.where(v > 0, quant_a / (v - quant_b), 0.0)
            return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)
        raise _depth_encoding_error(enc, where)
    enc = str(msg.encoding)
    if enc not in DEPTH_ENCODINGS:
        raise _depth_encoding_error(enc, where)
    arr = _image_array(msg, where)
    if enc == "32FC1":
        arr = np.where(np.isfinite(arr), arr, 0.0)
        return arr.astype(np.float32)
    return (arr.astype(np.float32) / np.float32(depth_scale)).astype(np.float32)


# --- distortion -------------------------------------------------------------------------------


@dataclass
class Undistorter:
    """Resamples images of a distorted camera to the pinhole camera of the same K."""

    intrinsics: Intrinsics
    model: str
    coefficients: np.ndarray
    _map: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @property
    def active(self) -> bool:
        return bool(np.any(self.coefficients != 0))

    def _source(self) -> tuple[np.ndarray, np.ndarray]:
        if self._map is None:
            k = self.intrinsics
            d = np.zeros(8)
            d[: min(8, len(self.coefficients))] = self.coefficients[:8]
            k1, k2, p1, p2, k3, k4, k5, k6 = d
            v, u = np.mgrid[0 : k.height, 0 : k.width].astype(np.float64)
            x, y = (u - k.cx) / k.fx, (v - k.cy) / k.fy
            r2 = x * x + y * y
            radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (
                1 + k4 * r2 + k5 * r2**2 + k6 * r2**3
            )
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            self._map = (k.fx * xd + k.cx, k.fy * yd + k.cy)
        return self._map

    def depth(self, depth: np.ndarray) -> np.ndarray:
        if not self.active:
            return depth
        su, sv = self._source()
        h, w = depth.shape
        iu, iv = np.rint(su).astype(np.int64), np.rint(sv).astype(np.int64)
        ok = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        out = np.zeros_like(depth)
        out[ok] = depth[iv[ok], iu[ok]]
        return out

    def color(self, rgb: np.ndarray) -> np.ndarray:
        if not self.active:
            return rgb
        su, sv = self._source()
        h, w = rgb.shape[:2]
        u0 = np.clip(np.floor(su), 0, w - 2).astype(np.int64)
        v0 = np.clip(np.floor(sv), 0, h - 2).astype(np.int64)
        a = np.clip(su - u0, 0, 1)[..., None]
        b = np.clip(sv - v0, 0, 1)[..., None]
        img = rgb.astype(np.float32)
        out = (
            img[v0, u0] * (1 - a) * (1 - b)
            + img[v0, u0 + 1] * a * (1 - b)
            + img[v0 + 1, u0] * (1 - a) * b
            + img[v0 + 1, u0 + 1] * a * b
        )
        return cast(np.ndarray, np.clip(np.rint(out), 0, 255).astype(np.uint8))


def _camera(msg: Any, width: int, height: int, where: str) -> Undistorter:
    """Intrinsics (scaled to ``width`` x ``height``) and distortion of a CameraInfo."""
    k = np.asarray(getattr(msg, "k", getattr(msg, "K", None)), dtype=np.float64).reshape(3, 3)
    d = np.asarray(getattr(msg, "d", getattr(msg, "D", ())), dtype=np.float64).ravel()
    model = str(msg.distortion_model or "").strip()
    iw, ih = int(msg.width), int(msg.height)
    if iw <= 0 or ih <= 0 or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ScanFormatError(
            f"camera info has no usable K / size (K {k.ravel().tolist()}, {iw}x{ih})", where
        )
    intr = Intrinsics.from_matrix(k, iw, ih)
    if (iw, ih) != (width, height):
        intr = intr.scaled(width, height)
    if np.any(d != 0) and model not in ("plumb_bob", "rational_polynomial"):
        raise ScanFormatError(
            f"camera distortion model {model!r} is not supported (plumb_bob and "
            "rational_polynomial are undone; rectify the images first, e.g. image_proc)",
            where,
        )
    return Undistorter(intr, model or "none", d)


def camera_from_info(msg: Any, width: int, height: int, where: str) -> Undistorter:
    """The camera of a ``sensor_msgs/CameraInfo`` for images of ``width`` x ``height``."""
    return _camera(msg, width, height, where)


def ros_frame(
    index: int,
    color_msg: Any,
    color_type: str,
    depth_msg: Any,
    depth_type: str,
    camera: Callable[[int, int], Undistorter],
    pose: np.ndarray,
    depth_scale: float,
    where: str,
) -> Frame:
    """The one place ROS colour + depth messages become a :class:`Frame` (the bag import and
    the service's live frames): depth decoded to metres, colour to RGB resized to the depth
    grid, both undistorted with ``camera(width, height)`` of the depth image; ``pose`` the
    camera-to-world (optical axes) 4x4."""
    depth = decode_depth(depth_msg, depth_type, depth_scale, where)
    h, w = depth.shape
    cam = camera(w, h)
    if (w, h) != (cam.intrinsics.width, cam.intrinsics.height):
        raise ScanFormatError(
            f"depth image is {w}x{h} but the camera's is "
            f"{cam.intrinsics.width}x{cam.intrinsics.height}",
            where,
        )
    rgb = cam.color(resize_rgb(decode_color(color_msg, color_type, where), w, h))
    return Frame(index, f"{index:06d}", rgb, cam.depth(depth), pose, cam.intrinsics)


# --- the import -------------------------------------------------------------------------------


@dataclass
class _Stamped:
    stamp: int
    index: int
    """Position among the topic's messages, in bag order."""
    frame_id: str


def _raw_frame_id(raw: bytes | memoryview, is2: bool) -> str:
    little = (raw[1] == 1) if is2 else True
    (n,) = struct.unpack_from("<I" if little else ">I", raw, 12)
    return bytes(raw[16 : 16 + n]).split(b"\0")[0].decode("utf-8", "replace")


def _pair(
    colors: list[_Stamped], depths: list[_Stamped], tol_ns: int
) -> list[tuple[_Stamped, _Stamped]]:
    """Each colour with the depth nearest in stamp (within ``tol_ns``), each depth used once
    (by the colour nearest to it)."""
    if not colors or not depths:
        return []
    ds = sorted(depths, key=lambda s: s.stamp)
    dt = np.array([d.stamp for d in ds], dtype=np.int64)
    best: dict[int, tuple[int, _Stamped]] = {}
    for c in colors:
        k = int(np.searchsorted(dt, c.stamp))
        cands = [j for j in (k - 1, k) if 0 <= j < len(ds)]
        j = min(cands, key=lambda j: abs(int(dt[j]) - c.stamp))
        gap = abs(int(dt[j]) - c.stamp)
        if gap <= tol_ns and (j not in best or gap < best[j][0]):
            best[j] = (gap, c)
    pairs = [(c, ds[j]) for j, (_g, c) in best.items()]
    return sorted(pairs, key=lambda p: p[0].stamp)


def _thin(poses: list[np.ndarray], stamps: list[int], cfg: BagImportConfig) -> list[int]:
    keep: list[int] = []
    motion = cfg.min_translation > 0 or cfg.min_rotation_deg > 0
    for i, (p, s) in enumerate(zip(poses, stamps, strict=True)):
        if keep:
            last = keep[-1]
            if (s - stamps[last]) / 1e9 < cfg.min_interval:
                continue
            if motion:
                q = poses[last]
                moved = float(np.linalg.norm(p[:3, 3] - q[:3, 3]))
                cos = (np.trace(q[:3, :3].T @ p[:3, :3]) - 1.0) / 2.0
                turned = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
                if moved < cfg.min_translation and turned < cfg.min_rotation_deg:
                    continue
        keep.append(i)
    if cfg.max_frames is not None and len(keep) > cfg.max_frames:
        idx = np.unique(np.linspace(0, len(keep) - 1, cfg.max_frames).round().astype(int))
        keep = [keep[i] for i in idx]
    return keep


def _messages(reader: Any, connections: list[Any], path: Path) -> Iterator[tuple[Any, int, Any]]:
    """The messages of ``connections`` in bag order; an error while reading them (a corrupt
    chunk or record, a failed checksum) is a :class:`ScanFormatError` (see :func:`_bag_data`)."""
    if not connections:
        return
    it = iter(reader.messages(connections=connections))
    while True:
        with _bag_data(path):
            try:
                item = next(it)
            except StopIteration:
                return
        yield item


@contextmanager
def _bag_data(path: Path) -> Iterator[None]:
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


def import_rosbag(
    path: str | Path,
    out: str | Path,
    config: BagImportConfig | None = None,
    regions: RegionLayout | None = None,
) -> BagImportReport:
    """Read the bag at ``path`` and write it as a native scan at ``out`` (atomically: on an
    error nothing is left there). Raises :class:`ScanFormatError` for what the bag lacks.

    Steps: the topics (:func:`_pick_topics`); pass 1 over transforms, camera info and image
    stamps (:func:`_scan_stamps`); the camera's TF path (:func:`_camera_route`); colour/depth
    pairs with a pose (:func:`_posed_pairs`), thinned; pass 2 decodes the kept images and
    writes the frames in order."""
    import time

    from topofield.scan.formats.native import NativeScanWriter

    t_start = time.perf_counter()
    cfg = config or BagImportConfig()
    path = Path(path)
    where = str(path)
    color_t, depth_t, info_t = _pick_topics(bag_topics(path), cfg, path)

    reader = _reader(path)
    try:

        def of(topic: str) -> list[Any]:
            return [c for c in reader.connections if c.topic == topic]

        color_ids = {c.id for c in of(color_t.topic)}
        stamps = _scan_stamps(reader, cfg, color_t, depth_t, info_t, path)
        colors, depths, info_msg = stamps.colors, stamps.depths, stamps.info
        camera_frame, fixed, route, to_optical = _camera_route(
            stamps.tree, cfg, depths[0].frame_id, depth_t.topic, path
        )
        pairs, posed = _posed_pairs(
            stamps, cfg, color_t.topic, depth_t.topic, fixed, camera_frame, route, to_optical, path
        )
        keep = _thin([p[2] for p in posed], [p[1].stamp for p in posed], cfg)
        kept = [posed[i] for i in keep]
        want_color = {c.index: k for k, (c, _d, _m) in enumerate(kept)}
        want_depth = {d.index: k for k, (_c, d, _m) in enumerate(kept)}

        # pass 2: decode the kept images, write frames in order
        cam: Undistorter | None = None
        writer: NativeScanWriter | None = None
        done: dict[int, Frame] = {}
        parts: dict[int, dict[str, tuple[Any, str]]] = defaultdict(dict)
        next_out = 0
        seen = {"color": 0, "depth": 0}
        nbytes = 0
        bar = None
        if cfg.progress:
            from tqdm import tqdm

            bar = tqdm(total=len(kept), desc=f"import {path.name}", unit="frame")
        try:
            for conn, _logtime, raw in _messages(
                reader, [*of(color_t.topic), *of(depth_t.topic)], path
            ):
                kind = "color" if conn.id in color_ids else "depth"
                idx = seen[kind]
                seen[kind] += 1
                k = (want_color if kind == "color" else want_depth).get(idx)
                if k is None:
                    continue
                nbytes += len(raw)
                with _bag_data(path):
                    parts[k][kind] = (reader.deserialize(raw, conn.msgtype), conn.msgtype)
                if len(parts[k]) < 2:
                    continue
                got = parts.pop(k)

                def camera(w: int, h: int) -> Undistorter:
                    nonlocal cam, writer
                    if cam is None:
                        cam = _camera(info_msg, w, h, f"{where}: {info_t.topic}")
                        writer = NativeScanWriter(out, cam.intrinsics, depth_range=cfg.depth_range)
                    return cam

                loc = f"{where}: {conn.topic} message {idx}"
                with _bag_data(path):
                    done[k] = ros_frame(
                        k, *got["color"], *got["depth"], camera, kept[k][2], cfg.depth_scale, loc
                    )
                while next_out in done:
                    assert writer is not None
                    writer.add(done.pop(next_out))
                    next_out += 1
                    if bar is not None:
                        bar.update(1)
            if writer is None or next_out < len(kept):
                raise ScanFormatError(
                    f"the bag ended before all {len(kept)} frames were read ({next_out} were)",
                    path,
                )
            if regions is not None:
                writer.set_regions(regions)
            writer.close()
        except BaseException as exc:
            if writer is not None:
                writer.abort(exc)
            raise
        finally:
            if bar is not None:
                bar.close()
    finally:
        reader.close()
    assert cam is not None
    return BagImportReport(
        path=str(path),
        color_topic=color_t.topic,
        depth_topic=depth_t.topic,
        info_topic=info_t.topic,
        camera_frame=camera_frame,
        fixed_frame=fixed,
        color_messages=len(colors),
        depth_messages=len(depths),
        pairs=len(pairs),
        without_pose=len(pairs) - len(posed),
        frames=len(kept),
        intrinsics=cam.intrinsics.to_dict(),
        distortion=cam.model if cam.active else "none",
        bytes_read=nbytes,
        seconds=time.perf_counter() - t_start,
    )


def _pick_topics(
    topics: list[TopicSummary], cfg: BagImportConfig, path: Path
) -> tuple[TopicSummary, TopicSummary, TopicSummary]:
    """(colour, depth, camera info) topics: the configured ones, else the one of each kind."""
    images = ("image", "compressed_image")
    depth_t = _pick(topics, cfg.depth_topic, images, "depth", "--depth-topic", path, _is_depth_name)
    color_t = _pick(
        topics, cfg.color_topic, images, "colour", "--color-topic", path,
        lambda t: not _is_depth_name(t),
    )  # fmt: skip
    if color_t.topic == depth_t.topic:
        raise ScanFormatError(f"colour and depth topic are the same ({color_t.topic})", path)
    info_t = _pick(topics, cfg.info_topic, ("camera_info",), "camera info", "--info-topic", path)
    if cfg.pose_topic is not None:
        _pick(topics, cfg.pose_topic, ("pose",), "pose", "--pose-topic", path)
    return color_t, depth_t, info_t


@dataclass
class _BagStamps:
    """What pass 1 over a bag learns: its transforms, the image stamps, the camera info."""

    tree: TransformTree
    colors: list[_Stamped]
    depths: list[_Stamped]
    info: Any
    """The first camera info message (deserialised)."""


def _scan_stamps(
    reader: Any,
    cfg: BagImportConfig,
    color_t: TopicSummary,
    depth_t: TopicSummary,
    info_t: TopicSummary,
    path: Path,
) -> _BagStamps:
    """Pass 1: transforms (``/tf``, ``/tf_static``, the pose topic), the first camera info,
    the stamps of the colour and depth images (and the depth images' frame_id)."""
    is2 = bool(reader.is2)

    def of(topic: str) -> list[Any]:
        return [c for c in reader.connections if c.topic == topic]

    tf_conns = [
        c
        for c in reader.connections
        if c.msgtype == TF and c.topic in ("/tf", "/tf_static", "tf", "tf_static")
    ]
    pose_conns = of(cfg.pose_topic) if cfg.pose_topic else []
    color_ids = {c.id for c in of(color_t.topic)}
    depth_ids = {c.id for c in of(depth_t.topic)}
    info_ids = {c.id for c in of(info_t.topic)}

    tree = TransformTree(cfg.tf_tolerance, cfg.max_tf_gap)
    colors: list[_Stamped] = []
    depths: list[_Stamped] = []
    info_msg = None
    first = [*tf_conns, *pose_conns, *of(info_t.topic), *of(color_t.topic), *of(depth_t.topic)]
    with _bag_data(path):  # a broken record or message: one clear error
        for conn, _logtime, raw in _messages(reader, first, path):
            cid = conn.id
            if cid in color_ids:
                colors.append(_Stamped(_raw_stamp(raw, is2), len(colors), ""))
            elif cid in depth_ids:
                frame_id = _raw_frame_id(raw, is2) if not depths else depths[0].frame_id
                depths.append(_Stamped(_raw_stamp(raw, is2), len(depths), frame_id))
            elif cid in info_ids:
                if info_msg is None:
                    info_msg = reader.deserialize(raw, conn.msgtype)
            elif conn.msgtype == TF:
                static = conn.topic.lstrip("/") == "tf_static"
                for tr in reader.deserialize(raw, conn.msgtype).transforms:
                    tt, rr = tr.transform.translation, tr.transform.rotation
                    tree.add(
                        tr.header.frame_id, tr.child_frame_id, _stamp(tr.header),
                        np.array([tt.x, tt.y, tt.z]), np.array([rr.x, rr.y, rr.z, rr.w]), static,
                    )  # fmt: skip
            else:  # the pose topic
                msg = reader.deserialize(raw, conn.msgtype)
                if conn.msgtype == ODOMETRY:
                    pose, child = msg.pose.pose, msg.child_frame_id
                else:
                    pose, child = msg.pose, cfg.pose_child_frame
                pp, oo = pose.position, pose.orientation
                tree.add(
                    msg.header.frame_id, child, _stamp(msg.header),
                    np.array([pp.x, pp.y, pp.z]), np.array([oo.x, oo.y, oo.z, oo.w]), False,
                )  # fmt: skip
    if not colors:
        raise ScanFormatError(f"colour topic {color_t.topic} has no messages", path)
    if not depths:
        raise ScanFormatError(f"depth topic {depth_t.topic} has no messages", path)
    if info_msg is None:
        raise ScanFormatError(f"camera info topic {info_t.topic} has no messages", path)
    return _BagStamps(tree, colors, depths, info_msg)


def _camera_route(
    tree: TransformTree, cfg: BagImportConfig, depth_frame: str, depth_topic: str, path: Path
) -> tuple[str, str, list[str], np.ndarray]:
    """(camera frame, fixed frame, the TF path between them, (4, 4) camera axes -> optical
    axes): the camera frame is the configured one, else the depth images' frame_id."""
    camera_frame = _frame(cfg.camera_frame or depth_frame)
    if not camera_frame:
        raise ScanFormatError(
            f"the depth images on {depth_topic} name no frame_id; pass camera_frame", path
        )
    fixed = _frame(cfg.fixed_frame)
    route = tree.path(fixed, camera_frame)
    if route is None:
        known = ", ".join(tree.frames) or "none (no /tf or /tf_static messages)"
        raise ScanFormatError(
            f"no TF path from the fixed frame {fixed!r} to the camera frame "
            f"{camera_frame!r}; frames in the bag's TF tree: {known}",
            path,
        )
    axes = cfg.camera_axes
    if axes == "auto":
        axes = "optical" if "optical" in camera_frame.lower() else "body"
    to_optical = np.eye(4) if axes == "optical" else BODY_TO_OPTICAL
    return camera_frame, fixed, route, to_optical


def _posed_pairs(
    stamps: _BagStamps,
    cfg: BagImportConfig,
    color_topic: str,
    depth_topic: str,
    fixed: str,
    camera_frame: str,
    route: list[str],
    to_optical: np.ndarray,
    path: Path,
) -> tuple[list[tuple[_Stamped, _Stamped]], list[tuple[_Stamped, _Stamped, np.ndarray]]]:
    """(colour/depth pairs within ``cfg.pair_tolerance``, those with a camera pose: (colour,
    depth, (4, 4) optical camera-to-fixed at the depth's stamp))."""
    colors, depths = stamps.colors, stamps.depths
    pairs = _pair(colors, depths, int(cfg.pair_tolerance * 1e9))
    if not pairs:
        gaps = [
            min(abs(c.stamp - d.stamp) for d in depths[:: max(1, len(depths) // 200)])
            for c in colors[:: max(1, len(colors) // 50)]
        ]
        raise ScanFormatError(
            f"no colour image on {color_topic} has a depth image on {depth_topic} "
            f"within {cfg.pair_tolerance * 1e3:.0f} ms (nearest gap "
            f"{min(gaps) / 1e6:.1f} ms); raise pair_tolerance if the cameras are synced "
            "that loosely",
            path,
        )
    posed: list[tuple[_Stamped, _Stamped, np.ndarray]] = []
    for c, d in pairs:
        m = stamps.tree.lookup(fixed, camera_frame, d.stamp, route)
        if m is not None:
            posed.append((c, d, m @ to_optical))
    if not posed:
        raise ScanFormatError(
            f"no pose for any of the {len(pairs)} colour/depth pairs: the TF path "
            f"{' -> '.join(route)} has no transforms near the image stamps "
            f"({pairs[0][1].stamp / 1e9:.3f}..{pairs[-1][1].stamp / 1e9:.3f} s)",
            path,
        )
    return pairs, posed


def read_rosbag(path: str | Path, regions: RegionLayout | None = None, **options: Any) -> Scan:
    """Open a bag as a scan (``options``: the fields of :class:`BagImportConfig`). The frames
    are imported once into a temporary native scan that is removed with the returned scan."""
    from topofield.scan.formats.native import read_native

    cfg = BagImportConfig(**options)
    tmp = Path(tempfile.mkdtemp(prefix="topofield-bag-"))
    try:
        import_rosbag(path, tmp / "scan", cfg, regions)
        scan = read_native(tmp / "scan", regions=regions)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    weakref.finalize(scan, shutil.rmtree, tmp, True)
    scan.name = Path(path).stem
    scan.source = Path(path)
    scan.format = "rosbag"
    return scan
