"""Every reader on a fixture written in its own format from a synthetic scan, with the pose
convention checked by reprojection, plus the bad inputs users hit."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tests.scan.fixtures import write_matterport, write_replica, write_scannet
from topofield.errors import ScanFormatError, UnknownNameError
from topofield.scan.camera import backproject, project
from topofield.scan.formats import detect_format, open_scan, read_native, write_native
from topofield.scan.scan import Scan


def _co_visible_pair(scan: Scan) -> tuple[int, int]:
    """The two nearby frames that share the most of frame a's view (by reprojection)."""
    best, pair = 0.0, None
    for a in range(len(scan) - 1):
        fa = scan[a]
        pts, valid, _ = fa.points(4)
        for b in range(a + 1, min(len(scan), a + 4)):
            fb = scan[b]
            _, _, inview = project(pts[valid], fb.intrinsics, fb.pose)
            if inview.mean() > best:
                best, pair = float(inview.mean()), (a, b)
    assert pair is not None and best > 0.15, f"no co-visible frames (best share {best:.2f})"
    return pair


def assert_reprojection_consistent(scan: Scan) -> None:
    """A 3D point seen in frame a lands in frame b on a pixel whose depth is that point's depth,
    and back-projects from b to the same 3D point (a wrong pose convention breaks this)."""
    a, b = _co_visible_pair(scan)
    fa, fb = scan[a], scan[b]
    pts, valid, _ = fa.points(3, *scan.depth_range)
    pts = pts[valid]
    uv, _z, inview = project(pts, fb.intrinsics, fb.pose)
    px = np.round(uv[inview]).astype(int)
    px[:, 0] = px[:, 0].clip(0, fb.width - 1)
    px[:, 1] = px[:, 1].clip(0, fb.height - 1)
    back, ok = backproject(fb.depth, fb.intrinsics, fb.pose, px)
    err = np.linalg.norm(back[ok] - pts[inview][ok], axis=1)
    assert ok.sum() > 50
    # occlusion makes some points disagree; the bulk must agree to within a few pixels' footprint
    assert np.median(err) < 0.05, f"median reprojection error {np.median(err):.3f} m"
    assert np.mean(err < 0.1) > 0.5  # a wrong convention gives ~0


def _same_as_native(native: Scan, other: Scan, frame_map: dict[int, int] | None = None) -> None:
    frame_map = frame_map or {i: i for i in range(len(native))}
    for i, j in list(frame_map.items())[:3]:
        np.testing.assert_allclose(other.poses[j], native.poses[i], atol=1e-6)
        a, b = native[i], other[j]
        np.testing.assert_allclose(b.depth, a.depth, atol=2e-3)
        assert b.rgb.shape == a.rgb.shape
        assert np.abs(b.rgb.astype(int) - a.rgb.astype(int)).mean() < 12  # jpeg


def test_native_round_trip(tiny_scan_dir: Path, tmp_path: Path) -> None:
    scan = read_native(tiny_scan_dir)
    copy = read_native(write_native(scan, tmp_path / "copy"))
    assert copy.frame_names == scan.frame_names
    np.testing.assert_allclose(copy.poses, scan.poses, atol=1e-7)
    for i in (0, len(scan) - 1):
        a, b = scan[i], copy[i]
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.instances, b.instances)
    assert [r.label for r in copy.regions] == [r.label for r in scan.regions]
    assert copy.instance_table.to_dict() == scan.instance_table.to_dict()
    assert_reprojection_consistent(scan)


def test_scan_is_lazy(tiny_scan_dir: Path) -> None:
    calls: list[int] = []
    scan = read_native(tiny_scan_dir)
    inner = scan.loader
    scan.loader = lambda i: (calls.append(i), inner(i))[1]
    assert len(scan) == 16 and not calls
    _ = scan[3]
    _ = scan[-1]
    assert calls == [3, 15]
    with pytest.raises(IndexError, match="frame index 16 out of range for 16 frames"):
        scan[16]


def test_replica_reader(tiny_scan_dir: Path, tmp_path: Path) -> None:
    native = read_native(tiny_scan_dir)
    out = write_replica(native, tmp_path / "room0")
    assert detect_format(out) == "replica"
    scan = open_scan(out)
    assert scan.format == "replica" and len(scan) == len(native)
    assert scan.intrinsics[0] == native.intrinsics[0]
    _same_as_native(native, scan)
    assert_reprojection_consistent(scan)
    # without cam_params.json the reader says what to pass
    (out / "cam_params.json").unlink()
    with pytest.raises(ScanFormatError, match="intrinsics="):
        open_scan(out)
    scan = open_scan(out, intrinsics=native.intrinsics[0])
    assert len(scan) == len(native)


def test_scannet_reader(tiny_scan_dir: Path, tmp_path: Path) -> None:
    native = read_native(tiny_scan_dir)
    out = write_scannet(native, tmp_path / "scene0000_00")
    assert detect_format(out) == "scannet"
    scan = open_scan(out)
    assert len(scan) == len(native)  # the -inf pose frame is skipped
    _same_as_native(native, scan)
    assert_reprojection_consistent(scan)
    # instance ids come back with their labels
    f = scan[0]
    nf = native[0]
    assert f.instances is not None
    for iid in np.unique(nf.instances[nf.instances > 0])[:3]:
        new_ids = np.unique(f.instances[nf.instances == iid])
        assert len(new_ids) == 1
        assert scan.instance_table.label(int(new_ids[0])) == native.instance_table.label(int(iid))


def test_matterport_reader(tiny_scan_dir: Path, tmp_path: Path) -> None:
    native = read_native(tiny_scan_dir)
    out = write_matterport(native, tmp_path / "house0")
    assert detect_format(out) == "matterport3d"
    scan = open_scan(out)
    assert len(scan) == len(native)
    _same_as_native(native, scan)
    assert scan.intrinsics[0].cy == pytest.approx(native.intrinsics[0].cy)
    assert_reprojection_consistent(scan)
    assert sorted(r.label for r in scan.regions) == sorted(r.label for r in native.regions)
    pts = native[0].points(4)[0]
    np.testing.assert_array_equal(
        [scan.regions.label_of_id(i) if i >= 0 else None for i in scan.regions.region_of(pts)],
        [native.regions.label_of_id(i) if i >= 0 else None for i in native.regions.region_of(pts)],
    )


def test_separate_regions_file_for_any_reader(tiny_scan_dir: Path, tmp_path: Path) -> None:
    native = read_native(tiny_scan_dir)
    out = write_replica(native, tmp_path / "r")
    (out / "regions.json").unlink()
    assert open_scan(out).regions is None
    layout = tmp_path / "drawn.json"
    shutil.copy(tiny_scan_dir / "regions.json", layout)
    assert open_scan(out, regions=layout).regions.labels == native.regions.labels


# --- bad input ----------------------------------------------------------------------------------
@pytest.fixture
def scan_copy(tiny_scan_dir: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(tiny_scan_dir, tmp_path / "s"))


def test_missing_depth_file(scan_copy: Path) -> None:
    (scan_copy / "depth" / "000003.png").unlink()
    with pytest.raises(ScanFormatError, match=r"depth.*15 PNGs.*16 frames"):
        read_native(scan_copy)


def test_missing_pose_file(scan_copy: Path) -> None:
    (scan_copy / "poses.txt").unlink()
    with pytest.raises(ScanFormatError, match=r"poses\.txt: pose file not found"):
        read_native(scan_copy)


def test_mismatched_frame_count(scan_copy: Path) -> None:
    lines = (scan_copy / "poses.txt").read_text().splitlines()
    (scan_copy / "poses.txt").write_text("\n".join(lines[:-2]) + "\n")
    with pytest.raises(ScanFormatError, match="14 poses but the scan lists 16 frames"):
        read_native(scan_copy)


def test_non_rigid_pose(scan_copy: Path) -> None:
    lines = (scan_copy / "poses.txt").read_text().splitlines()
    vals = [float(v) for v in lines[5].split()]
    vals[0] *= 2.0
    lines[5] = " ".join(map(str, vals))
    (scan_copy / "poses.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(ScanFormatError, match=r"pose 5.*not a rigid"):
        read_native(scan_copy)


@pytest.mark.parametrize("kind", ["8bit", "rgb", "truncated", "garbage"])
def test_depth_of_wrong_dtype_or_corrupt(scan_copy: Path, kind: str) -> None:
    path = scan_copy / "depth" / "000002.png"
    if kind == "8bit":
        Image.fromarray(np.zeros((72, 96), np.uint8), "L").save(path)
    elif kind == "rgb":
        Image.fromarray(np.zeros((72, 96, 3), np.uint8), "RGB").save(path)
    elif kind == "truncated":
        path.write_bytes(path.read_bytes()[:60])
    else:
        path.write_bytes(b"not a png at all")
    scan = read_native(scan_copy)
    _ = scan[1]
    with pytest.raises(ScanFormatError, match=r"000002\.png"):
        _ = scan[2]


def test_corrupt_colour_image(scan_copy: Path) -> None:
    path = scan_copy / "rgb" / "000004.png"
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ScanFormatError, match=r"000004\.png: cannot decode"):
        _ = read_native(scan_copy)[4]


def test_bad_metadata(scan_copy: Path) -> None:
    meta = json.loads((scan_copy / "scan.json").read_text())
    (scan_copy / "scan.json").write_text(json.dumps({**meta, "version": 99}))
    with pytest.raises(ScanFormatError, match="version 99"):
        read_native(scan_copy)
    (scan_copy / "scan.json").write_text("{")
    with pytest.raises(ScanFormatError, match="not valid JSON"):
        read_native(scan_copy)


def test_unknown_format_and_directory(tmp_path: Path) -> None:
    with pytest.raises(UnknownNameError, match="known"):
        open_scan(tmp_path, format="kinect")
    with pytest.raises(ScanFormatError, match="cannot tell the scan format"):
        open_scan(tmp_path)
    with pytest.raises(ScanFormatError, match="not found"):
        open_scan(tmp_path / "nope")


def test_writer_leaves_nothing_on_failure(tiny_scan_dir: Path, tmp_path: Path) -> None:
    from topofield.scan.formats import NativeScanWriter

    scan = read_native(tiny_scan_dir)
    out = tmp_path / "partial"
    with pytest.raises(RuntimeError, match="boom"), NativeScanWriter(out, scan.intrinsics[0]) as w:
        w.add(scan[0])
        raise RuntimeError("boom")
    assert not out.exists()
    assert not list(tmp_path.glob(".partial*"))
