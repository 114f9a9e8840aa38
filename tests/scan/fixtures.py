"""Write a scan in each dataset's own on-disk layout and conventions (test fixtures).

Each writer converts from our conventions (OpenCV camera axes, camera-to-world, metres) to the
dataset's, so that reading the fixture back exercises the reader's conversion.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from topofield.image_files import write_depth_png, write_rgb
from topofield.scan.scan import Scan

GL_FLIP = np.diag([1.0, -1.0, -1.0, 1.0])


def _pose_line(pose: np.ndarray) -> str:
    return " ".join(f"{v:.9g}" for v in pose.ravel())


def write_replica(scan: Scan, out: Path) -> Path:
    """NICE-SLAM Replica: results/frame*.jpg, results/depth*.png (/6553.5), traj.txt, cam_params.json."""
    (out / "results").mkdir(parents=True)
    k = scan.intrinsics[0]
    for i, frame in enumerate(scan):
        write_rgb(out / "results" / f"frame{i:06d}.jpg", frame.rgb)
        write_depth_png(out / "results" / f"depth{i:06d}.png", frame.depth, 6553.5)
    (out / "traj.txt").write_text("\n".join(_pose_line(p) for p in scan.poses) + "\n")
    cam = {
        "camera": {
            "w": k.width,
            "h": k.height,
            "fx": k.fx,
            "fy": k.fy,
            "cx": k.cx,
            "cy": k.cy,
            "scale": 6553.5,
        }
    }
    (out / "cam_params.json").write_text(json.dumps(cam))
    scan.regions.save(out / "regions.json")
    return out


def write_scannet(scan: Scan, out: Path, lost_frame: bool = True) -> Path:
    """ScanNet export: colour at 2x the depth size, depth in mm, pose/*.txt, intrinsic_depth.txt,
    instance-filt as 8-bit PNGs with an aggregation file; optionally one frame with a -inf pose."""
    for sub in ("color", "depth", "pose", "intrinsic", "instance-filt"):
        (out / sub).mkdir(parents=True)
    k = scan.intrinsics[0]
    ids = sorted(i.id for i in scan.instance_table)
    remap = {iid: n + 1 for n, iid in enumerate(ids)}  # 8-bit ids: objectId + 1
    for i, frame in enumerate(scan):
        big = np.repeat(np.repeat(frame.rgb, 2, axis=0), 2, axis=1)
        write_rgb(out / "color" / f"{i}.jpg", big)
        write_depth_png(out / "depth" / f"{i}.png", frame.depth, 1000.0)
        (out / "pose" / f"{i}.txt").write_text(
            "\n".join(" ".join(f"{v:.9g}" for v in row) for row in frame.pose)
        )
        inst = (
            frame.instances
            if frame.instances is not None
            else np.zeros(frame.depth.shape, np.int32)
        )
        lut = np.zeros(max(ids, default=0) + 1, np.int32)
        for iid, n in remap.items():
            lut[iid] = n
        from PIL import Image

        Image.fromarray(lut[inst].astype(np.uint8), "L").save(out / "instance-filt" / f"{i}.png")
    if lost_frame:
        n = len(scan)
        write_rgb(out / "color" / f"{n}.jpg", np.zeros((2 * k.height, 2 * k.width, 3), np.uint8))
        write_depth_png(
            out / "depth" / f"{n}.png", np.zeros((k.height, k.width), np.float32), 1000.0
        )
        (out / "pose" / f"{n}.txt").write_text("\n".join(["-inf -inf -inf -inf"] * 4))
    kd = np.eye(4)
    kd[:3, :3] = k.matrix
    (out / "intrinsic" / "intrinsic_depth.txt").write_text(
        "\n".join(" ".join(f"{v:.9g}" for v in r) for r in kd)
    )
    groups = [
        {"objectId": n - 1, "label": scan.instance_table.label(iid), "segments": []}
        for iid, n in remap.items()
    ]
    (out / f"{out.name}.aggregation.json").write_text(json.dumps({"segGroups": groups}))
    scan.regions.save(out / "regions.json")
    return out


def write_matterport(scan: Scan, out: Path, house: str = "house0") -> Path:
    """Matterport3D undistorted layout: OpenGL-style camera poses, cy from the bottom,
    depth at 0.25 mm, regions in a .house file (R, S, V records) with label codes."""
    for sub in (
        "undistorted_camera_parameters",
        "undistorted_color_images",
        "undistorted_depth_images",
        "house_segmentations",
    ):
        (out / sub).mkdir(parents=True)
    lines = [
        "dataset matterport",
        f"n_images {len(scan)}",
        "depth_directory undistorted_depth_images",
        "color_directory undistorted_color_images",
    ]
    for i, frame in enumerate(scan):
        k = frame.intrinsics
        cy_bottom = (k.height - 1) - k.cy
        lines.append(f"intrinsics_matrix {k.fx} 0 {k.cx} 0 {k.fy} {cy_bottom} 0 0 1")
        dname, cname = f"pano{i:03d}_d1_{i % 6}.png", f"pano{i:03d}_i1_{i % 6}.jpg"
        write_rgb(out / "undistorted_color_images" / cname, frame.rgb)
        write_depth_png(out / "undistorted_depth_images" / dname, frame.depth, 4000.0)
        lines.append(f"scan {dname} {cname} {_pose_line(frame.pose @ GL_FLIP)}")
    (out / "undistorted_camera_parameters" / f"{house}.conf").write_text("\n".join(lines) + "\n")
    codes = {
        "bathroom": "a",
        "bedroom": "b",
        "kitchen": "k",
        "living room": "l",
        "dining room": "d",
        "office": "o",
        "hallway": "h",
        "laundry room": "j",
    }
    rec = [
        f"H {house} label 0 0 0 0 0 0 0 {len(scan.regions)} 0 1  0 0 0 0 0  0 0 0 0 0 0  0 0 0 0 0"
    ]
    vid = 0
    for n, r in enumerate(scan.regions):
        lo, hi = r.bounds
        rec.append(
            f"R {n} 0 0 0 {codes[r.label]}  {lo[0]} {lo[1]} 0  {lo[0]} {lo[1]} 0 {hi[0]} {hi[1]} 2.6  2.6 0 0 0 0"
        )
        rec.append(
            f"S {n} {n} 0 floor  0 0 0  0 0 1  {lo[0]} {lo[1]} 0 {hi[0]} {hi[1]} 0  0 0 0 0 0"
        )
        for x, y in r.polygon:
            rec.append(f"V {vid} {n} floor  {x} {y} 0  0 0 1  0 0 0")
            vid += 1
    (out / "house_segmentations" / f"{house}.house").write_text("\n".join(rec) + "\n")
    return out


def write_record3d(scan: Scan, out: Path, color_scale: int = 2) -> Path:
    """A Record3D ``.r3d`` zip: colour JPEGs at ``color_scale`` x the depth size, K of the
    colour image column-major, ARKit poses (OpenGL camera axes, y-up world) as quaternion +
    position, LZFSE float32 depth and uint8 confidence (2 where there is depth, one low-
    confidence patch per frame whose depth is garbage)."""
    import io
    import zipfile

    import lzfse
    from PIL import Image

    from topofield.scan.formats.record3d import ARKIT_TO_WORLD, GL_TO_CV
    from topofield.scan.formats.rosbag.transforms import matrix_to_quat

    k = scan.intrinsics[0]
    kc = k.scaled(k.width * color_scale, k.height * color_scale)
    poses = []
    for p in scan.poses:
        arkit = ARKIT_TO_WORLD.T @ p @ GL_TO_CV
        poses.append([*matrix_to_quat(arkit[:3, :3]).tolist(), *arkit[:3, 3].tolist()])
    meta = {
        "w": kc.width,
        "h": kc.height,
        "dw": k.width,
        "dh": k.height,
        "fps": 30,
        "K": [kc.fx, 0.0, 0.0, 0.0, kc.fy, 0.0, kc.cx, kc.cy, 1.0],
        "initPose": poses[0],
        "poses": poses,
        "cameraType": 1,
    }
    with zipfile.ZipFile(out, "w") as zf:
        zf.writestr("metadata", json.dumps(meta))
        for i, frame in enumerate(scan):
            big = np.repeat(np.repeat(frame.rgb, color_scale, axis=0), color_scale, axis=1)
            buf = io.BytesIO()
            Image.fromarray(big).save(buf, format="JPEG", quality=95)
            zf.writestr(f"rgbd/{i}.jpg", buf.getvalue())
            depth = frame.depth.astype("<f4").copy()
            conf = np.where(depth > 0, 2, 0).astype(np.uint8)
            depth[:8, :8] = 7.5  # a low-confidence patch: must be dropped
            conf[:8, :8] = 0
            zf.writestr(f"rgbd/{i}.depth", lzfse.compress(depth.tobytes()))
            zf.writestr(f"rgbd/{i}.conf", lzfse.compress(conf.tobytes()))
    return out
