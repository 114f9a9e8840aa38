"""ROS bags (ROS 1, ROS 2 sqlite3 and MCAP, written by rosbags' own writers) and Record3D
captures read as scans, with the pose convention checked by reprojection, and the bad bags
users hit."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.scan.fixtures import write_record3d
from tests.scan.test_formats import assert_reprojection_consistent
from topofield.errors import ScanFormatError
from topofield.scan.camera import project
from topofield.scan.formats import detect_format, open_scan, read_native
from topofield.scan.formats.rosbag import (
    BagImportConfig,
    TransformTree,
    bag_topics,
    import_rosbag,
    quat_to_matrix,
)
from topofield.scan.scan import Scan
from topofield.scan.synthetic.rosbag import (
    COMPRESSED_DEPTH_TOPIC,
    DEPTH_TOPIC,
    INFO_TOPIC,
    write_scan_bag,
)

BAGS = {
    # name: (storage, depth, colour, colour scale)
    "mcap": ("mcap", "32FC1", "rgb8", 1),
    "sqlite3": ("sqlite3", "16UC1", "jpeg", 1),
    "ros1": ("ros1", "compressedDepth", "bgr8", 2),
}


def median_reprojection_error(scan: Scan, pairs: int = 6) -> float:
    """Median distance (metres, along the ray) between a point back-projected from frame i and
    the surface frame i+1 sees where that point projects: frame i+1's inverse depth is
    interpolated bilinearly at the sub-pixel position (exact on planes), only where its four
    pixels lie on one surface (within 5 %), so occlusion edges do not count."""
    errs = []
    for i in range(min(pairs, len(scan) - 1)):
        a, b = scan[i], scan[i + 1]
        pts, valid, _ = a.points(1, *scan.depth_range)
        uv, z, inview = project(pts[valid], b.intrinsics, b.pose)
        uv, z = uv[inview], z[inview]
        u0 = np.floor(uv[:, 0]).astype(int)
        v0 = np.floor(uv[:, 1]).astype(int)
        ok = (u0 >= 0) & (v0 >= 0) & (u0 < b.width - 1) & (v0 < b.height - 1)
        u0, v0, uv, z = u0[ok], v0[ok], uv[ok], z[ok]
        d4 = np.stack(
            [b.depth[v0, u0], b.depth[v0, u0 + 1], b.depth[v0 + 1, u0], b.depth[v0 + 1, u0 + 1]]
        )
        same = (d4.min(axis=0) > 0) & (d4.max(axis=0) < 1.05 * d4.min(axis=0))
        inv = 1.0 / np.where(d4 > 0, d4, 1.0)
        fu, fv = uv[:, 0] - u0, uv[:, 1] - v0
        w = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv])
        seen = 1.0 / (w * inv).sum(axis=0)
        if same.sum() > 50:
            errs.append(np.abs(seen[same] - z[same]))
    assert errs, "no co-visible neighbouring frames"
    return float(np.median(np.concatenate(errs)))


@pytest.fixture(scope="module")
def bags(tiny_scan_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    native = read_native(tiny_scan_dir)
    out = {}
    for name, (storage, depth, color, scale) in BAGS.items():
        path = root / (f"{name}.bag" if storage == "ros1" else name)
        out[name] = write_scan_bag(native, path, storage, depth, color, color_scale=scale)  # type: ignore[arg-type]
    return out


@pytest.mark.parametrize("name", sorted(BAGS))
def test_bag_imports_to_a_consistent_scan(
    name: str, bags: dict[str, Path], tiny_scan_dir: Path, tmp_path: Path
) -> None:
    native = read_native(tiny_scan_dir)
    assert detect_format(bags[name]) == "rosbag"
    report = import_rosbag(bags[name], tmp_path / "scan", BagImportConfig(progress=True))
    assert report.color_messages == len(native) and report.depth_messages == 2 * len(native)
    assert report.frames == len(native) and report.without_pose == 0
    scan = read_native(tmp_path / "scan")
    # ROS optical frame + REP 105 TF chain converted once: the poses are the scan's own
    np.testing.assert_allclose(scan.poses, native.poses, atol=1e-6)
    assert scan.intrinsics[0] == native.intrinsics[0] or np.allclose(
        list(scan.intrinsics[0].to_dict().values()), list(native.intrinsics[0].to_dict().values())
    )
    # the depth of frame i, not the in-between depth image pushed 0.5 m back
    np.testing.assert_allclose(scan[3].depth, native[3].depth, atol=1.5e-3)
    assert np.abs(scan[3].rgb.astype(int) - native[3].rgb.astype(int)).mean() < 12
    err = median_reprojection_error(scan)
    assert err <= 0.01, f"median reprojection error {err * 100:.2f} cm"
    assert_reprojection_consistent(scan)


def test_open_scan_reads_a_bag_directly(bags: dict[str, Path], tiny_scan_dir: Path) -> None:
    native = read_native(tiny_scan_dir)
    scan = open_scan(bags["mcap"], regions=native.regions)
    assert scan.format == "rosbag" and len(scan) == len(native)
    assert scan.regions is not None and scan.regions.labels == native.regions.labels
    tmp = scan[0]
    assert tmp.depth.shape == native[0].depth.shape
    # thinning by time: every other frame at 15 Hz -> at least 0.1 s apart
    thin = open_scan(bags["mcap"], min_interval=0.1)
    assert len(thin) == (len(native) + 1) // 2
    moved = open_scan(bags["mcap"], min_translation=1e6, min_rotation_deg=360.0)
    assert len(moved) == 1
    assert len(open_scan(bags["mcap"], max_frames=5)) == 5


def test_bag_topics_lists_what_to_pass(bags: dict[str, Path]) -> None:
    kinds = {t.topic: (t.kind, t.count) for t in bag_topics(bags["ros1"])}
    assert kinds[COMPRESSED_DEPTH_TOPIC] == ("compressed_image", 32)
    assert kinds[INFO_TOPIC] == ("camera_info", 16)
    assert kinds["/tf_static"][0] == "tf"


def test_bad_bags_say_what_is_wrong(
    bags: dict[str, Path], tiny_scan_dir: Path, tmp_path: Path
) -> None:
    path = bags["mcap"]
    with pytest.raises(ScanFormatError, match=r"depth topic /nope is not in the bag.*image_raw"):
        import_rosbag(path, tmp_path / "a", BagImportConfig(depth_topic="/nope"))
    with pytest.raises(
        ScanFormatError,
        match=r"no TF path from the fixed frame 'earth' to the camera frame 'camera_color_optical_frame'",
    ):
        import_rosbag(path, tmp_path / "a", BagImportConfig(fixed_frame="earth"))
    with pytest.raises(ScanFormatError, match=r"within 0 ms"):
        import_rosbag(path, tmp_path / "a", BagImportConfig(pair_tolerance=1e-6))
    with pytest.raises(ScanFormatError, match=r"camera info topic .* is a sensor_msgs/msg/Image"):
        import_rosbag(path, tmp_path / "a", BagImportConfig(info_topic=DEPTH_TOPIC))
    assert not (tmp_path / "a").exists()
    # an unsupported depth encoding: an 8-bit depth visualisation
    native = read_native(tiny_scan_dir)
    bad = write_scan_bag(native, tmp_path / "mono8", "mcap", "mono8", "rgb8", frames=[0, 1])
    with pytest.raises(ScanFormatError, match=r"depth encoding 'mono8' is not supported"):
        import_rosbag(bad, tmp_path / "b")
    assert not (tmp_path / "b").exists()
    # a bag with no image topic at all
    with pytest.raises(ScanFormatError, match="no depth topic"):
        import_rosbag(_tf_only_bag(tmp_path / "tf_only"), tmp_path / "c")


def _tf_only_bag(path: Path) -> Path:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=8) as w:
        c = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ts)
        msg = ts.types["tf2_msgs/msg/TFMessage"](transforms=[])
        w.write(c, 1, ts.serialize_cdr(msg, "tf2_msgs/msg/TFMessage"))
    return path


def test_transform_tree_interpolates_and_refuses_to_extrapolate() -> None:
    tree = TransformTree(tf_tolerance=0.05, max_gap=0.5)
    qz = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 deg about z
    tree.add("map", "base", 0, np.zeros(3), np.array([0.0, 0, 0, 1]), False)
    tree.add("map", "base", 1_000_000_00, np.array([1.0, 0, 0]), qz, False)
    tree.add("base", "cam", 0, np.array([0.0, 0, 1]), np.array([0.0, 0, 0, 1]), True)
    m = tree.lookup("map", "cam", 50_000_000)
    assert m is not None
    np.testing.assert_allclose(m[:3, 3], [0.5, 0, 1], atol=1e-9)
    half = quat_to_matrix(np.array([0.0, 0, np.sin(np.pi / 8), np.cos(np.pi / 8)]))
    np.testing.assert_allclose(m[:3, :3], half, atol=1e-9)
    inv = tree.lookup("cam", "map", 50_000_000)
    assert inv is not None
    np.testing.assert_allclose(inv @ m, np.eye(4), atol=1e-9)
    assert tree.lookup("map", "cam", 1_000_000_000) is None  # 0.9 s past the last transform
    assert tree.path("map", "nowhere") is None


def test_record3d_reader(tiny_scan_dir: Path, tmp_path: Path) -> None:
    native = read_native(tiny_scan_dir)
    path = write_record3d(native, tmp_path / "capture.r3d")
    assert detect_format(path) == "record3d"
    scan = open_scan(path)
    assert scan.format == "record3d" and len(scan) == len(native)
    np.testing.assert_allclose(scan.poses, native.poses, atol=1e-6)
    k, kn = scan.intrinsics[0], native.intrinsics[0]
    assert (k.width, k.height) == (kn.width, kn.height)
    np.testing.assert_allclose([k.fx, k.fy, k.cx, k.cy], [kn.fx, kn.fy, kn.cx, kn.cy], atol=1e-9)
    f = scan[2]
    assert np.all(f.depth[:8, :8] == 0)  # the low-confidence patch is missing depth
    np.testing.assert_array_equal(f.depth[8:, 8:], native[2].depth[8:, 8:])
    err = median_reprojection_error(scan)
    assert err <= 0.01, f"median reprojection error {err * 100:.2f} cm"
    assert_reprojection_consistent(scan)


def test_record3d_bad_header(tmp_path: Path) -> None:
    bad = tmp_path / "bad.r3d"
    bad.write_bytes(b"not a zip at all")
    with pytest.raises(ScanFormatError, match="not a zip archive"):
        open_scan(bad)
    import zipfile

    with zipfile.ZipFile(tmp_path / "nometa.r3d", "w") as zf:
        zf.writestr("rgbd/0.jpg", b"")
    with pytest.raises(ScanFormatError, match="no metadata"):
        open_scan(tmp_path / "nometa.r3d")


def test_bag_build_matches_the_native_build(
    bags: dict[str, Path], tiny_scan_dir: Path, tmp_path: Path
) -> None:
    """The lossless bag (raw rgb8 + 32FC1) builds to the native scan's region accuracy."""
    from topofield.field.train import get_preset
    from topofield.pipeline import BuildConfig, build_scene
    from topofield.store import SceneStore
    from topofield.targets.config import TargetConfig

    native = read_native(tiny_scan_dir)
    _fc, tc = get_preset("cpu")
    config = BuildConfig(
        targets=TargetConfig(frame_step=2, holdout_every=1, pixel_probability=0.2),
        train=dataclasses.replace(tc, batch_size=1024, epochs=1, samples_per_epoch=8192),
        evaluate=True,
    )
    store = SceneStore(tmp_path / "store")
    bag = open_scan(bags["mcap"], regions=native.regions)
    # a bag carries no instance masks and the project's only detector reads annotations: give
    # the bag's frames the native masks (what a detector would add), so that only the
    # geometry, colour and poses that came through the bag differ
    bag.instance_table = native.instance_table
    inner = bag.loader
    bag.loader = lambda i: dataclasses.replace(inner(i), instances=native[i].instances)
    acc = {}
    for sid, scan in (("native", native), ("bag", bag)):
        res = build_scene(scan, sid, store, config)
        acc[sid] = res.metrics["evaluation"]["region_accuracy"]
    print("region accuracy", acc)
    assert acc["native"] > 0.4, (
        acc
    )  # well above chance (4 rooms), so the comparison means something
    assert abs(acc["bag"] - acc["native"]) <= 0.01, acc
    shutil.rmtree(tmp_path / "store")


def test_cli_scan_topics_and_import(
    bags: dict[str, Path], tiny_scan_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from topofield.cli import main
    from topofield.scan.formats.rosbag.transforms import inverse_rigid
    from topofield.scan.synthetic.rosbag import _odom_in_map

    assert main(["scan", "topics", str(bags["sqlite3"])]) == 0
    out = capsys.readouterr().out
    assert "/camera/color/image_raw/compressed" in out and "[compressed_image]" in out
    assert "[camera_info]" in out and "/tf_static" in out
    args = ["scan", "import", str(bags["sqlite3"]), str(tmp_path / "odom"), "--quiet"]
    assert main([*args, "--frame", "odom", "--depth-topic", DEPTH_TOPIC, "--max-frames", "8"]) == 0
    assert "wrote" in capsys.readouterr().out
    scan = read_native(tmp_path / "odom")
    native = read_native(tiny_scan_dir)
    assert len(scan) == 8
    # in odom, not map: the REP 105 map -> odom transform is left out
    np.testing.assert_allclose(
        scan.poses[0], inverse_rigid(_odom_in_map()) @ native.poses[0], atol=1e-6
    )
    assert (
        main(["scan", "import", str(bags["sqlite3"]), str(tmp_path / "x"), "--frame", "earth"]) == 2
    )
    assert "no TF path" in capsys.readouterr().err


def test_bare_mcap_file_reads_like_its_bag_directory(bags: dict[str, Path], tmp_path: Path) -> None:
    """A ROS 2 ``.mcap`` file without its bag directory (no metadata.yaml) is read directly."""
    (inner,) = bags["mcap"].glob("*.mcap")
    bare = tmp_path / "robot.mcap"
    shutil.copyfile(inner, bare)
    assert detect_format(bare) == "rosbag"
    assert bag_topics(bare) == bag_topics(bags["mcap"])
    a, b = open_scan(bags["mcap"]), open_scan(bare)
    assert len(b) == len(a) and b.name == "robot"
    np.testing.assert_allclose(b.poses, a.poses, atol=1e-6)
    np.testing.assert_array_equal(b[3].depth, a[3].depth)
    np.testing.assert_array_equal(b[3].rgb, a[3].rgb)
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(ScanFormatError, match=r"\.mcap"):
        detect_format(tmp_path / "notes.txt")


def test_cli_build_reads_a_bag_directly(
    bags: dict[str, Path], tiny_scan_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``topofield build BAG``: the bag is opened by the scan formats (no import step). A bag
    carries neither a region layout nor instance masks: its regions are proposed from the depth
    (``--regions auto``, the default without a layout) and the default detector ("auto") finds
    no masks and no open-vocabulary model, so the geometric detector runs, and the manifest
    says so. ``--detector annotations`` stops with an error naming ``--detector none``; with
    ``none`` (and a drawn layout, or the proposed one, or ``--regions scan``: an error naming
    ``--regions``) it builds a scene of regions."""
    from topofield.cli import main
    from topofield.scene import Scene
    from topofield.store import SceneStore

    store = tmp_path / "store"
    args = ["build", str(bags["ros1"]), "--scene-id", "robot", "--store", str(store)]
    quick = ["--max-seconds", "1", "--no-eval", "--quiet"]
    assert main([*args, *quick]) == 0
    assert "detector geometric (no instance masks" in capsys.readouterr().out
    geo = Scene.load(SceneStore(store), "robot").manifest
    assert geo.config.targets["detector"] == "geometric"
    assert geo.encoders["detector"]["name"] == "geometric"
    assert geo.metrics["detector"] == {
        "requested": "auto",
        "chosen": "geometric",
        "reason": "no instance masks and no open-vocabulary model configured",
    }
    assert main([*args, *quick, "--regions", "scan", "--detector", "none"]) == 2
    assert "regions" in capsys.readouterr().err
    assert main([*args, *quick, "--detector", "none"]) == 0
    out = capsys.readouterr().out
    assert "proposed" in out and "room 1 (none)" in out, out
    auto = Scene.load(SceneStore(store), "robot")
    assert auto.manifest.metrics["layout"]["rooms"] >= 2
    assert all(n["method"] == "none" for n in auto.manifest.metrics["layout"]["names"])
    from topofield.store import read_regions

    stored = read_regions(auto.bundle)  # the proposed layout is kept in the bundle
    assert stored is not None
    assert [r.id for r in stored] == [n["id"] for n in auto.manifest.metrics["layout"]["names"]]
    assert all(r.name_method == "none" for r in stored)
    regions = ["--regions", str(tiny_scan_dir / "regions.json")]
    assert main([*args, *quick, *regions, "--detector", "annotations"]) == 2
    assert "no instance mask" in (err := capsys.readouterr().err) and "--detector none" in err
    assert main([*args, *quick, *regions, "--detector", "none"]) == 0
    assert "built scene robot" in capsys.readouterr().out
    scene = Scene.load(SceneStore(store), "robot")
    native = read_native(tiny_scan_dir)
    m = scene.manifest
    assert m.scan.format == "rosbag" and m.scan.frames == len(native)
    labels = set(native.regions.labels)
    assert m.config.targets["detector"] == "none"
    assert scene.topomap is not None
    types = {str(v.node_type) for v in scene.topomap.vertices.values()}
    assert scene.topomap.regions() and not list(scene.topomap.iter_vertices("object")), types
    pts, valid, _ = native[0].points(4, *native.depth_range)
    xyz = [str(float(x)) for x in pts[valid][0]]
    assert main(["query", "robot", "region", *xyz, "--store", str(store), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["region"] in labels


def test_transform_tree_prune_keeps_the_horizon() -> None:
    from topofield.scan.formats.rosbag import TransformTree

    tree = TransformTree()
    q = np.array([0.0, 0.0, 0.0, 1.0])
    for s in range(10):
        tree.add("map", "cam", s * 100_000_000, np.array([float(s), 0.0, 0.0]), q, False)
    tree.prune(500_000_000)
    assert tree.lookup("map", "cam", 400_000_000) is None  # forgotten (no extrapolation back)
    assert tree.lookup("map", "cam", 700_000_000)[0, 3] == 7.0
    tree.prune(10**12)  # past everything: the newest sample stays
    assert tree.lookup("map", "cam", 900_000_000)[0, 3] == 9.0
