"""Write a scan as a robot would have recorded it: a ROS 1 or ROS 2 bag (tests, benchmarks).

The bag follows the ROS conventions, not ours: REP 105 frames ``map -> odom -> base_link``
(``map -> odom`` on ``/tf`` at 10 Hz, ``odom -> base_link`` at 50 Hz plus one transform at each
depth stamp), a camera mount ``base_link -> camera_link`` (REP 103 body axes, tilted down) and
``camera_link -> camera_color_optical_frame`` (the optical rotation) in ``/tf_static``; colour
at ``rate`` Hz and depth at twice that rate, stamps jittered by a few milliseconds. The depth
image that belongs to frame ``i`` is stamped near the frame's colour; the depth images in
between carry frame ``i``'s depth pushed 0.5 m back, so a reader that pairs the wrong images
(or interpolates the wrong pose) fails a reprojection check.
"""

from __future__ import annotations

import io
import struct
from pathlib import Path
from typing import Any, Literal

import numpy as np
from PIL import Image

from topofield.scan.camera import Intrinsics
from topofield.scan.formats.rosbag.transforms import (
    BODY_TO_OPTICAL,
    inverse_rigid,
    matrix_to_quat,
    quat_to_matrix,
    slerp,
)
from topofield.scan.scan import Scan

__all__ = ["write_scan_bag"]

T0_NS = 1_700_000_000 * 1_000_000_000

COLOR_TOPIC = "/camera/color/image_raw"
COMPRESSED_TOPIC = "/camera/color/image_raw/compressed"
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"
COMPRESSED_DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw/compressedDepth"
INFO_TOPIC = "/camera/color/camera_info"
OPTICAL_FRAME = "camera_color_optical_frame"


def _mount() -> np.ndarray:
    """``base_link -> camera_link``: 0.2 m forward, 1.2 m up, pitched 10 degrees down."""
    a = np.radians(10.0)
    m = np.eye(4)
    m[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    m[:3, 3] = [0.2, 0.0, 1.2]
    return m


def _odom_in_map() -> np.ndarray:
    a = np.radians(30.0)
    m = np.eye(4)
    m[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    m[:3, 3] = [1.5, -0.5, 0.0]
    return m


class _Trajectory:
    """The optical frame's pose in ``map`` through knots (stamp, pose), interpolated."""

    def __init__(self, stamps: np.ndarray, poses: np.ndarray) -> None:
        self.stamps = stamps
        self.t = poses[:, :3, 3]
        self.q = np.array([matrix_to_quat(p[:3, :3]) for p in poses])

    def at(self, stamp: int) -> np.ndarray:
        k = int(np.searchsorted(self.stamps, stamp))
        if k == 0 or k >= len(self.stamps):
            j = 0 if k == 0 else len(self.stamps) - 1
            t, q = self.t[j], self.q[j]
        else:
            a = (stamp - self.stamps[k - 1]) / (self.stamps[k] - self.stamps[k - 1])
            t = self.t[k - 1] + a * (self.t[k] - self.t[k - 1])
            q = slerp(self.q[k - 1], self.q[k], a)
        m = np.eye(4)
        m[:3, :3] = quat_to_matrix(q)
        m[:3, 3] = t
        return m


class _Bag:
    """One writer API over rosbags' ROS 1 and ROS 2 writers."""

    def __init__(self, out: Path, storage: str) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = storage == "ros1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.ts.types:  # not in rosbags' ROS 1 store
            from rosbags.typesys import get_types_from_msg

            self.ts.register(
                get_types_from_msg(
                    "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
                )
            )
        if self.ros1:
            from rosbags.rosbag1 import Writer as Writer1

            self.writer: Any = Writer1(out)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer(out, version=8, storage_plugin=plugin)
        self.writer.open()
        self.conns: dict[str, Any] = {}
        self.seq = 0

    def T(self, name: str) -> Any:
        return self.ts.types[name]

    def header(self, stamp: int, frame_id: str) -> Any:
        time = self.T("builtin_interfaces/msg/Time")(
            sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000
        )
        self.seq += 1
        if self.ros1:
            return self.T("std_msgs/msg/Header")(seq=self.seq, stamp=time, frame_id=frame_id)
        return self.T("std_msgs/msg/Header")(stamp=time, frame_id=frame_id)

    def write(self, topic: str, msgtype: str, stamp: int, msg: Any) -> None:
        if topic not in self.conns:
            kw = {"latching": 1} if self.ros1 and topic == "/tf_static" else {}
            self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.ts, **kw)
        data = (
            self.ts.serialize_ros1(msg, msgtype)
            if self.ros1
            else self.ts.serialize_cdr(msg, msgtype)
        )
        self.writer.write(self.conns[topic], stamp, data)

    def transform(self, stamp: int, parent: str, child: str, m: np.ndarray) -> Any:
        q = matrix_to_quat(m[:3, :3])
        t = m[:3, 3]
        return self.T("geometry_msgs/msg/TransformStamped")(
            header=self.header(stamp, parent),
            child_frame_id=child,
            transform=self.T("geometry_msgs/msg/Transform")(
                translation=self.T("geometry_msgs/msg/Vector3")(x=t[0], y=t[1], z=t[2]),
                rotation=self.T("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3]),
            ),
        )

    def tf(self, topic: str, stamp: int, transforms: list[Any]) -> None:
        msg = self.T("tf2_msgs/msg/TFMessage")(transforms=transforms)
        self.write(topic, "tf2_msgs/msg/TFMessage", stamp, msg)

    def close(self) -> None:
        self.writer.close()


def _image(bag: _Bag, stamp: int, frame: str, arr: np.ndarray, encoding: str) -> Any:
    h, w = arr.shape[:2]
    data = np.ascontiguousarray(arr).view(np.uint8).ravel()
    return bag.T("sensor_msgs/msg/Image")(
        header=bag.header(stamp, frame), height=h, width=w, encoding=encoding,
        is_bigendian=0, step=data.size // h, data=data,
    )  # fmt: skip


def _compressed(bag: _Bag, stamp: int, frame: str, data: bytes, fmt: str) -> Any:
    return bag.T("sensor_msgs/msg/CompressedImage")(
        header=bag.header(stamp, frame), format=fmt, data=np.frombuffer(data, dtype=np.uint8)
    )


def _encode(img: Image.Image, fmt: str, **kw: Any) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format=fmt, **kw)
    return buf.getvalue()


def write_scan_bag(
    scan: Scan,
    out: str | Path,
    storage: Literal["mcap", "sqlite3", "ros1"] = "mcap",
    depth: Literal["32FC1", "16UC1", "compressedDepth", "mono8"] = "32FC1",
    color: Literal["rgb8", "bgr8", "jpeg", "png"] = "rgb8",
    color_scale: int = 1,
    rate: float = 15.0,
    seed: int = 0,
    frames: list[int] | None = None,
) -> Path:
    """Write ``scan`` (its frames in order, or ``frames``) as a bag at ``out`` (a ``.bag`` file
    for ``ros1``, else a ROS 2 bag directory). ``color_scale``: colour at that many times the
    depth's size (registered depth, as RealSense's ``aligned_depth_to_color`` is not: there the
    depth follows the colour; here the camera info describes the colour image)."""
    out = Path(out)
    rng = np.random.default_rng(seed)
    idx = list(range(len(scan))) if frames is None else list(frames)
    n = len(idx)
    period = int(1e9 / rate)
    base = T0_NS + np.arange(n, dtype=np.int64) * period
    c_st = base + rng.integers(-2_000_000, 2_000_001, n)
    d_st = base + rng.integers(-3_000_000, 3_001_000, n)
    mid_st = base + period // 2 + rng.integers(-3_000_000, 3_001_000, n)
    poses = np.stack([scan.poses[i] for i in idx])
    traj = _Trajectory(d_st, poses)
    mount = _mount()
    cam_to_optical = BODY_TO_OPTICAL
    base_to_optical = mount @ cam_to_optical
    odom = _odom_in_map()
    odom_inv = inverse_rigid(odom)
    bag = _Bag(out, storage)
    try:
        start = int(d_st[0]) - 200_000_000
        stop = int(max(d_st[-1], mid_st[-1])) + 200_000_000
        bag.tf(
            "/tf_static",
            start,
            [
                bag.transform(start, "base_link", "camera_link", mount),
                bag.transform(start, "camera_link", OPTICAL_FRAME, cam_to_optical),
            ],
        )
        events: list[tuple[int, int, str, int]] = []  # (log time, order, kind, frame)
        for t in range(start, stop, 100_000_000):
            events.append((t, 0, "map", -1))
        tf_times = set(range(start, stop, 20_000_000)) | {int(s) for s in d_st}
        for t in sorted(tf_times):
            events.append((t, 1, "odom", -1))
        for k in range(n):
            events.append((int(c_st[k]) + 5_000_000, 2, "color", k))
            events.append((int(d_st[k]) + 5_000_000, 3, "depth", k))
            events.append((int(mid_st[k]) + 5_000_000, 3, "mid", k))
        events.sort()
        k0 = scan.intrinsics[idx[0]]
        for t, _o, kind, k in events:
            if kind == "map":
                bag.tf("/tf", t, [bag.transform(t, "map", "odom", odom)])
            elif kind == "odom":
                m = odom_inv @ traj.at(t) @ inverse_rigid(base_to_optical)
                bag.tf("/tf", t, [bag.transform(t, "odom", "base_link", m)])
            elif kind == "color":
                _write_color(bag, scan[idx[k]].rgb, int(c_st[k]), t, color, color_scale, k0)
            else:
                f = scan[idx[k]]
                d = f.depth if kind == "depth" else np.where(f.depth > 0, f.depth + 0.5, 0.0)
                _write_depth(bag, d, int(d_st[k] if kind == "depth" else mid_st[k]), t, depth)
    except BaseException:
        bag.writer.close()
        raise
    bag.close()
    return out


def _write_color(
    bag: _Bag,
    rgb: np.ndarray,
    stamp: int,
    t: int,
    color: str,
    color_scale: int,
    k0: Intrinsics,
) -> None:
    """One colour image (raw or compressed, ``color_scale`` times the depth's size) and its
    camera info, stamped ``stamp`` and logged at ``t`` (ns)."""
    if color_scale > 1:
        rgb = np.repeat(np.repeat(rgb, color_scale, axis=0), color_scale, axis=1)
    if color in ("jpeg", "png"):
        data = _encode(
            Image.fromarray(rgb),
            color.upper(),
            **({"quality": 95} if color == "jpeg" else {}),
        )
        bag.write(
            COMPRESSED_TOPIC,
            "sensor_msgs/msg/CompressedImage",
            t,
            _compressed(bag, stamp, OPTICAL_FRAME, data, color),
        )
    else:
        arr = rgb[:, :, ::-1] if color == "bgr8" else rgb
        bag.write(
            COLOR_TOPIC,
            "sensor_msgs/msg/Image",
            t,
            _image(bag, stamp, OPTICAL_FRAME, arr, color),
        )
    kk = k0.scaled(k0.width * color_scale, k0.height * color_scale)
    kmat = [kk.fx, 0.0, kk.cx, 0.0, kk.fy, kk.cy, 0.0, 0.0, 1.0]
    info_kw = {
        ("D" if bag.ros1 else "d"): np.zeros(5),
        ("K" if bag.ros1 else "k"): np.array(kmat),
        ("R" if bag.ros1 else "r"): np.eye(3).ravel(),
        ("P" if bag.ros1 else "p"): np.array(
            [kk.fx, 0.0, kk.cx, 0.0, 0.0, kk.fy, kk.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        ),
    }
    roi = bag.T("sensor_msgs/msg/RegionOfInterest")(
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    info = bag.T("sensor_msgs/msg/CameraInfo")(
        header=bag.header(stamp, OPTICAL_FRAME), height=kk.height, width=kk.width,
        distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **info_kw,
    )  # fmt: skip
    bag.write(INFO_TOPIC, "sensor_msgs/msg/CameraInfo", t, info)


def _write_depth(bag: _Bag, d: np.ndarray, stamp: int, t: int, depth: str) -> None:
    """One depth image (metres ``d``, 0 = none) in the ``depth`` encoding, stamped ``stamp``
    and logged at ``t`` (ns)."""
    if depth == "32FC1":
        arr = np.where(d > 0, d, np.nan).astype(np.float32)
        bag.write(
            DEPTH_TOPIC,
            "sensor_msgs/msg/Image",
            t,
            _image(bag, stamp, OPTICAL_FRAME, arr, "32FC1"),
        )
    elif depth == "mono8":  # a depth visualisation, not depth: readers refuse it
        arr = np.clip(d * 25.0, 0, 255).astype(np.uint8)
        bag.write(
            DEPTH_TOPIC,
            "sensor_msgs/msg/Image",
            t,
            _image(bag, stamp, OPTICAL_FRAME, arr, "mono8"),
        )
    elif depth == "16UC1":
        arr = np.rint(d * 1000.0).astype(np.uint16)
        bag.write(
            DEPTH_TOPIC,
            "sensor_msgs/msg/Image",
            t,
            _image(bag, stamp, OPTICAL_FRAME, arr, "16UC1"),
        )
    else:
        mm = np.rint(d * 1000.0).astype(np.uint16)
        png = _encode(Image.fromarray(mm), "PNG")
        data = struct.pack("<iff", 0, 0.0, 0.0) + png
        bag.write(
            COMPRESSED_DEPTH_TOPIC,
            "sensor_msgs/msg/CompressedImage",
            t,
            _compressed(bag, stamp, OPTICAL_FRAME, data, "16UC1; compressedDepth png"),
        )
