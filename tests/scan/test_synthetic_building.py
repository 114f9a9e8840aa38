"""The synthetic building (issue 27): storeys, stairs, the walk up them, the ground truth; and
the one-floor apartment unchanged."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from topofield.cli import main
from topofield.scan.camera import backproject
from topofield.scan.check import check_scan
from topofield.scan.folder import FLOORS_FILE, GROUND_TRUTH_FILES, floor_occupancy_files
from topofield.scan.formats import read_native
from topofield.scan.ground_truth import GroundTruth
from topofield.scan.occupancy import OCCUPIED
from topofield.scan.synthetic import (
    Renderer,
    SyntheticConfig,
    camera_intrinsics,
    generate_apartment,
    write_synthetic_scan,
)
from topofield.scan.synthetic.building import plan_building_trajectory
from topofield.scan.withhold import withhold_answers

TWO = SyntheticConfig(seed=7, floors=2, rooms=5, frames=60, width=96, height=72)
THREE = SyntheticConfig(seed=8, floors=3, rooms=4, frames=90, width=64, height=48)


@pytest.fixture(scope="module")
def building_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_scan(tmp_path_factory.mktemp("building") / "scan", TWO)


# --- one floor: what it was -------------------------------------------------------------------
ONE_FLOOR_BEFORE = {
    "entrances.json": "dd0d138403cd4a9af174fbf902f45ef2ea4c9c8d004be0f95081b14f117ad3ee",
    "instances.json": "f5991ed154a04ab716e7c5d1e3c74c9579fb9bfd5c175277161a90c8833e4b59",
    "occupancy.json": "8a6ae69ffc45977f93bb6524c0bd2c04f1615b13c8b103229ead0a7ec2caa1d2",
    "occupancy.png": "4f3e8e221d68f7cb30b73b2be4b94ff4708d173e91cd3efb99c6ffd58389cebd",
    "poses.txt": "af9db93f98a8842e7b4ff0479bc3c85827dbc293e127b8c06e851d606914db03",
    "regions.json": "c643503e4a6b717ce721ae58236d2dab9e914630f51a2af327c1770bf787dc1a",
    "scan.json": "6f956e308ef705a1e049c96524f9dc2c06a34a88d10f2ceaebca6419fcf952ee",
    "synthetic.json": "5a6a18be76acc8626f0819d05ad0671cdf5cf6b9c357bd4cc8d1f6c5d72805cf",
}
"""sha256 of the files of ``SyntheticConfig(seed=3, rooms=4, frames=12, width=80, height=60)``
as main wrote them at b3da61b, before buildings existed."""


def _digests(root: Path, names: list[str]) -> dict[str, str]:
    return {n: hashlib.sha256((root / n).read_bytes()).hexdigest() for n in names}


def test_one_floor_writes_what_it_wrote_before_buildings(tmp_path: Path) -> None:
    """The layout, its ground truth, the walk and the config record of a one-floor apartment
    are byte for byte what the generator wrote before issue 27 (the images were compared on
    the same machine when the building came in; their bytes follow the CPU's float paths, so
    no test pins them)."""
    cfg = SyntheticConfig(seed=3, rooms=4, frames=12, width=80, height=60)
    out = write_synthetic_scan(tmp_path / "one", cfg)
    got = _digests(out, sorted(ONE_FLOOR_BEFORE))
    assert got == ONE_FLOOR_BEFORE
    assert not (out / FLOORS_FILE).exists()
    assert "floors" not in json.loads((out / "synthetic.json").read_text())["config"]
    assert SyntheticConfig.from_dict(cfg.to_dict()) == cfg


# --- the building's geometry ------------------------------------------------------------------
@pytest.mark.parametrize("cfg", [TWO, THREE], ids=["two", "three"])
def test_storeys_are_stacked_apartments_joined_by_stairs(cfg: SyntheticConfig) -> None:
    assert SyntheticConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    b = generate_apartment(cfg)
    assert b.floors == cfg.floors
    regions = b.regions
    bands = [b.floor_band(k) for k in range(b.floors)]
    for k in range(b.floors):
        rooms = [r for r in b.rooms if r.floor == k]
        assert len(rooms) == cfg.rooms
        assert [r.label for r in rooms].count("hallway") == 1
        for r in rooms:
            reg = regions[r.id]
            assert (reg.z_min, reg.z_max) == bands[k]
        # every storey's door graph is connected, its doors on its own floor
        doors = [d for d in b.doors if d.floor_z == b.floor_z(k)]
        ids = {r.id for r in rooms}
        assert all(set(d.rooms) <= ids for d in doors)
        seen, todo = {rooms[0].id}, [rooms[0].id]
        while todo:
            here = todo.pop()
            for _door, other in b.neighbours(here):
                if other not in seen:
                    seen.add(other)
                    todo.append(other)
        assert seen == ids
    # bands meet in the middle of the slabs and do not overlap
    for (lo0, hi0), (lo1, hi1) in itertools.pairwise(bands):
        assert hi0 == lo1 and lo0 < hi0 < hi1
    assert len(b.stairs) == cfg.floors - 1
    for st in b.stairs:
        low, high = (next(r for r in b.rooms if r.id == i) for i in st.rooms)
        assert (low.label, high.label) == ("hallway", "hallway")
        assert (low.floor, high.floor) == st.floors == (st.id, st.id + 1)
        x0, y0, x1, y1 = st.rect
        for room in (low, high):
            rx0, ry0, rx1, ry1 = room.rect
            assert rx0 < x0 < x1 < rx1 and ry0 < y0 < y1 < ry1
        assert 0.15 <= st.rise <= 0.21 and st.tread >= 0.22
        # the hole: on the upper storey the flight's footprint is no floor to walk on
        up = b.occupancy(floor=st.floors[1])
        cells = up.world_to_cell(np.array([[(x0 + x1) / 2, (y0 + y1) / 2]]))[0]
        assert up.cells[cells[1], cells[0]] == OCCUPIED


def test_walk_tours_every_storey_and_climbs_the_stairs() -> None:
    cfg = dataclasses.replace(TWO, frames=200)
    b = generate_apartment(cfg)
    walk = plan_building_trajectory(b, cfg)
    assert walk.poses.shape == (cfg.frames, 4, 4)
    centres = walk.poses[:, :3, 3]
    assert list(np.unique(walk.floor)) == [0, 1]
    assert np.all(np.diff(walk.floor) >= 0)  # ground floor first, then upstairs
    off = walk.stairs < 0
    height = centres[off, 2] - np.array([b.floor_z(int(k)) for k in walk.floor[off]])
    assert np.allclose(height, TWO.camera_height, atol=0.02)
    climb = centres[walk.stairs == 0, 2]
    assert len(climb) >= 3 and np.all(np.diff(climb) > 0)
    st = b.stairs[0]
    assert (climb > st.z_low + TWO.camera_height + 0.2).any()
    assert (climb < st.z_high + TWO.camera_height - 0.2).any()
    for k in range(b.floors):  # every room of a storey is stood in while on that storey
        on = walk.floor == k
        rooms = set(b.room_of(centres[on, :2], floor=k).tolist())
        assert {r.id for r in b.rooms if r.floor == k} <= rooms


def test_culling_is_exact_in_a_building() -> None:
    cfg = SyntheticConfig(seed=7, floors=3, rooms=4, frames=90, width=40, height=30)
    b = generate_apartment(cfg)
    walk = plan_building_trajectory(b, cfg)
    intr = camera_intrinsics(cfg)
    fast, slow = Renderer(b, intr), Renderer(b, intr, cull=False)
    near_stairs = np.flatnonzero(walk.stairs >= 0)
    picks = sorted({*near_stairs.tolist(), *range(0, cfg.frames, 7)})
    for i in picks:
        for a, c in zip(fast.render(walk.poses[i]), slow.render(walk.poses[i]), strict=True):
            assert np.array_equal(a, c), f"frame {i}"


def test_depth_sees_the_steps(building_dir: Path) -> None:
    scan = read_native(building_dir)
    truth = GroundTruth.load(building_dir).building
    assert truth is not None
    flight = truth.stairs[0]
    b = generate_apartment(TWO)
    rise = b.stairs[0].rise
    heights = []
    for i in np.flatnonzero(np.array(truth.frame_stairs) == 0):
        f = scan[int(i)]
        pts, valid = backproject(f.depth, f.intrinsics, f.pose)
        pts = pts[valid]
        heights.append(pts[flight.contains(pts), 2])
    z = np.concatenate(heights)
    assert len(z) > 100
    # tread tops at whole risers are the heights seen most inside the flight's box
    steps = np.round(z / rise)
    on_tread = np.abs(z - steps * rise) < 0.01
    assert on_tread.mean() > 0.3
    assert len(np.unique(steps[on_tread])) >= 6


# --- the written ground truth -----------------------------------------------------------------
def test_floors_json_describes_the_building(building_dir: Path) -> None:
    gt = GroundTruth.load(building_dir)
    truth = gt.building
    assert truth is not None and len(truth.floors) == 2
    assert gt.floor_occupancy is not None and len(gt.floor_occupancy) == 2
    assert (building_dir / floor_occupancy_files(1)[0]).exists()
    regions = {r.id: r for r in gt.regions}
    for f in truth.floors:
        assert f.floor_z == pytest.approx(3.0 * f.index)
        for rid in f.regions:
            assert (regions[rid].z_min, regions[rid].z_max) == (f.z_min, f.z_max)
        floor_of_entrances = {e.id: e.center[2] for e in gt.entrances}
        assert all(floor_of_entrances[e] == f.floor_z for e in f.entrances)
    assert sorted(r for f in truth.floors for r in f.regions) == sorted(regions)
    assert len(truth.frame_floor) == TWO.frames == len(truth.frame_stairs)
    (flight,) = truth.stairs
    assert flight.floors == (0, 1) and flight.box_max[2] == pytest.approx(3.0)
    # a point's storey by the bands: the ceiling below, the floor above, the middle of the slab
    assert truth.floor_of(
        np.array([[1.0, 1.0, 2.6], [1.0, 1.0, 3.0], [1.0, 1.0, 2.79]])
    ).tolist() == [
        0,
        1,
        0,
    ]


def test_withheld_copy_drops_the_building_truth(building_dir: Path, tmp_path: Path) -> None:
    assert FLOORS_FILE in GROUND_TRUTH_FILES
    copy = withhold_answers(building_dir, tmp_path / "robot", ())
    assert not (copy / FLOORS_FILE).exists()
    assert not (copy / floor_occupancy_files(1)[0]).exists()
    assert (copy / "regions.json").exists()


def test_scan_check_accepts_a_building_and_says_so(building_dir: Path) -> None:
    report = check_scan(read_native(building_dir), max_frames=30, consistency=False)
    assert report.ok, report.problems
    assert report.storeys is not None and len(report.storeys["floors"]) == 2
    assert any("2 storeys" in w for w in report.warnings)
    assert "storeys: 2" in report.to_text()


def test_cli_synth_floors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "b"
    args = ["scan", "synth", str(out), "--floors", "2", "--frames", "30", "--width", "48"]
    assert main([*args, "--height", "36", "--seed", "2"]) == 0
    assert "2 storeys of 5 rooms" in capsys.readouterr().out
    cfg = json.loads((out / "synthetic.json").read_text())["config"]
    assert (cfg["floors"], cfg["rooms"], cfg["frames"]) == (2, 5, 30)
    assert (out / FLOORS_FILE).exists()
    assert main(["scan", "synth", str(tmp_path / "c"), "--floors", "4"]) == 2


@pytest.mark.slow
def test_a_building_goes_through_a_build(building_dir: Path, tmp_path: Path) -> None:
    """Floors are not in the map yet (the lead wires them next): a two-storey scan still
    builds, evaluated against its ground truth, into a scene that loads."""
    from tests.scenes import small_build_config
    from topofield.pipeline import build_scene
    from topofield.scene import Scene
    from topofield.store import SceneStore

    store = SceneStore(tmp_path / "store")
    cfg = dataclasses.replace(small_build_config(), evaluate=True)
    build_scene(read_native(building_dir), "two", store, cfg)
    scene = Scene.load(store, "two")
    assert scene.topomap is not None and scene.topomap.regions()
