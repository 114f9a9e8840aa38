"""Live frames over ROS 2: a "robot" (a plain zenoh session, payloads from rosbags) publishes
its camera's colour, depth and camera info and the camera pose on ``/tf``; the service takes
frames at its rate limit and folds them into the scene's map as an update job."""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from PIL import Image
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from tests.service.live import Live, wait_until
from tests.zenoh_wait import wait_for_subscriber
from topofield_client.zenoh import make_config

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
# keys per rmw_zenoh docs/design.md; hashes as `ros2 topic info -v` reports them on Jazzy
IMAGE = "sensor_msgs::msg::dds_::Image_/RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
INFO = "sensor_msgs::msg::dds_::CameraInfo_/RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"
TFM = "tf2_msgs::msg::dds_::TFMessage_/RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
STRING = "std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
ROBOT = "0/topofield/small/robot/eye"


def header(stamp: float, frame: str) -> Any:
    sec = int(stamp)
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((stamp - sec) * 1e9)),
        frame_id=frame,
    )


def cdr(msg: Any, ros_type: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, ros_type))


def image(stamp: float, arr: np.ndarray, encoding: str) -> bytes:
    h, w = arr.shape[:2]
    data = np.ascontiguousarray(arr).view(np.uint8).reshape(-1)
    msg = T["sensor_msgs/msg/Image"](
        header=header(stamp, "camera_optical"),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=data.size // h,
        data=data,
    )
    return cdr(msg, "sensor_msgs/msg/Image")


def camera_info(stamp: float, intr: dict[str, float], w: int, h: int) -> bytes:
    k = np.array([intr["fx"], 0, intr["cx"], 0, intr["fy"], intr["cy"], 0, 0, 1], dtype=np.float64)
    p = np.array(
        [intr["fx"], 0, intr["cx"], 0, 0, intr["fy"], intr["cy"], 0, 0, 0, 1, 0], dtype=np.float64
    )
    msg = T["sensor_msgs/msg/CameraInfo"](
        header=header(stamp, "camera_optical"),
        height=h,
        width=w,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=k,
        r=np.eye(3).reshape(-1),
        p=p,
        binning_x=0,
        binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )
    return cdr(msg, "sensor_msgs/msg/CameraInfo")


def tf(stamp: float, pose: np.ndarray) -> bytes:
    q = Rotation.from_matrix(pose[:3, :3]).as_quat()  # x, y, z, w
    t = T["geometry_msgs/msg/TransformStamped"](
        header=header(stamp, "map"),
        child_frame_id="camera_optical",
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=pose[0, 3], y=pose[1, 3], z=pose[2, 3]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        ),
    )
    return cdr(T["tf2_msgs/msg/TFMessage"](transforms=[t]), "tf2_msgs/msg/TFMessage")


def att(seq: int) -> bytes:
    return struct.pack("<qqB16s", seq, time.time_ns(), 16, b"camera-robot-gid")


def test_live_frames_become_a_map_update(live: Live, small_scan_dir: Path) -> None:
    ros2 = live.state.ros2
    meta = json.loads((small_scan_dir / "scan.json").read_text())
    poses = [
        np.array([float(x) for x in line.split()]).reshape(4, 4)
        for line in (small_scan_dir / "poses.txt").read_text().splitlines()
    ]
    taken: list[Any] = []
    original = ros2.submit_frames

    queued_labels: dict[int, str] = {}

    def record(scene_id: str, frames: list[Any], labels: dict[int, str]) -> None:
        taken.extend(frames)  # see what is queued, then queue it
        queued_labels.update(labels)
        original(scene_id, frames, labels)

    ros2.submit_frames = record
    before_jobs = {j.id for j in live.state.jobs.list()}
    before = live.state.registry.get("small").topomap.meta.frames_seen
    start = ros2.frames_taken
    session = zenoh.open(make_config("peer", connect=[live.zenoh_endpoint], multicast=False))
    try:
        wait_for_subscriber(session, f"{ROBOT}/depth/{IMAGE}")
        wait_for_subscriber(session, f"0/tf/{TFM}")
        picked = [2, 9]
        labels = {
            int(k): v["label"]
            for k, v in json.loads((small_scan_dir / "instances.json").read_text()).items()
        }
        labels_msg = T["std_msgs/msg/String"](data=json.dumps(labels))
        session.put(
            f"{ROBOT}/instance_labels/{STRING}",
            cdr(labels_msg, "std_msgs/msg/String"),
            attachment=att(99),
        )
        for n, i in enumerate(picked):
            name = meta["frames"][i]
            rgb = np.asarray(Image.open(small_scan_dir / "rgb" / f"{name}.png").convert("RGB"))
            depth = np.asarray(Image.open(small_scan_dir / "depth" / f"{name}.png")).astype(
                np.uint16
            )
            h, w = depth.shape
            stamp = 100.0 + n
            # the camera held still around the image's stamp (TF is interpolated between
            # samples at most 0.5 s apart)
            for k, t in enumerate((stamp - 0.05, stamp)):
                session.put(f"0/tf/{TFM}", tf(t, poses[i]), attachment=att(10 * n + k))
            session.put(
                f"{ROBOT}/camera_info/{INFO}",
                camera_info(stamp, meta["intrinsics"], w, h),
                attachment=att(10 * n + 2),
            )
            session.put(
                f"{ROBOT}/color/{IMAGE}", image(stamp, rgb, "rgb8"), attachment=att(10 * n + 3)
            )
            inst = np.asarray(Image.open(small_scan_dir / "instances" / f"{name}.png"))
            session.put(
                f"{ROBOT}/instances/{IMAGE}",
                image(stamp, inst.astype(np.uint16), "16UC1"),
                attachment=att(10 * n + 5),
            )
            time.sleep(0.06)  # past the rate limit (ros2_frame_period_s)
            session.put(
                f"{ROBOT}/depth/{IMAGE}", image(stamp, depth, "16UC1"), attachment=att(10 * n + 4)
            )
            wait_until(lambda n=n: ros2.frames_taken >= start + n + 1, 20)
        wait_until(lambda: len(taken) == 2, 20)
        scale = float(meta["depth_scale"])
        for frame, i in zip(taken, picked, strict=True):
            # TF (a quaternion) -> the 4x4 again, in fp64
            assert np.allclose(frame.pose, poses[i], atol=1e-9)
            name = meta["frames"][i]
            depth = np.asarray(Image.open(small_scan_dir / "depth" / f"{name}.png"))
            assert scale == pytest.approx(live.settings.ros2_depth_scale)
            assert np.array_equal(frame.depth, (depth / np.float32(scale)).astype(np.float32))
            assert frame.intrinsics.fx == pytest.approx(meta["intrinsics"]["fx"])
            inst = np.asarray(Image.open(small_scan_dir / "instances" / f"{name}.png"))
            assert np.array_equal(frame.instances, inst.astype(np.int32))
        assert queued_labels == labels
        job = wait_until(
            lambda: next(
                (
                    j
                    for j in live.state.jobs.list()
                    if j.id not in before_jobs and j.kind == "update" and j.state == "succeeded"
                ),
                None,
            ),
            120,
        )
        assert job.scene_id == "small"
        assert live.state.registry.get("small").topomap.meta.frames_seen == before + 2
    finally:
        ros2.submit_frames = original
        session.close()
