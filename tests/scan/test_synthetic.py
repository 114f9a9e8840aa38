"""The synthetic apartment: layout, renderer, trajectory, written scan and ground truth."""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

import numpy as np
import pytest

from topofield.scan.camera import backproject, project
from topofield.scan.formats import read_native
from topofield.scan.ground_truth import GroundTruth
from topofield.scan.occupancy import FREE, OCCUPIED, UNKNOWN
from topofield.scan.synthetic import (
    FURNITURE,
    ROOM_TYPES,
    Renderer,
    SyntheticConfig,
    camera_intrinsics,
    camera_pose,
    generate_apartment,
    plan_trajectory,
    render_frames,
    shared_classes,
    write_synthetic_scan,
)

SMALL = SyntheticConfig(seed=3, rooms=4, frames=12, width=80, height=60)


@pytest.fixture(scope="module")
def scan_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_scan(tmp_path_factory.mktemp("synthetic") / "scan", SMALL)


@pytest.fixture(scope="module")
def apartment():
    return generate_apartment(SMALL)


@functools.cache
def _layout(seed: int, rooms: int):
    return generate_apartment(SyntheticConfig(seed=seed, rooms=rooms))


def _layouts(seeds=range(4), rooms=(4, 5, 6, 7, 8)):
    for seed in seeds:
        for n in rooms:
            yield _layout(seed, n)


# --- determinism ------------------------------------------------------------------------------
def _scan_bytes(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if (p.is_file() and p.parent.name in ("rgb", "depth", "instances")) or p.name == "poses.txt"
    }


def test_same_seed_gives_byte_identical_scan(scan_dir: Path, tmp_path: Path) -> None:
    again = write_synthetic_scan(tmp_path / "again", dataclasses.replace(SMALL, workers=1))
    a, b = _scan_bytes(scan_dir), _scan_bytes(again)
    assert len(a) == 3 * SMALL.frames + 1
    assert a.keys() == b.keys()
    assert all(a[k] == b[k] for k in a)
    for name in ("regions.json", "instances.json", "entrances.json", "occupancy.png"):
        assert (scan_dir / name).read_bytes() == (again / name).read_bytes()


def test_different_seeds_give_different_plans_and_images() -> None:
    plans = set()
    for seed in range(5):
        apt = generate_apartment(SyntheticConfig(seed=seed, rooms=5))
        plans.add(tuple(sorted((r.label, r.rect) for r in apt.rooms)))
    assert len(plans) == 5
    cfg0 = SyntheticConfig(seed=0, rooms=4, frames=3, width=48, height=36)
    cfg1 = SyntheticConfig(seed=1, rooms=4, frames=3, width=48, height=36)
    f0 = next(render_frames(generate_apartment(cfg0), cfg0))
    f1 = next(render_frames(generate_apartment(cfg1), cfg1))
    assert not np.array_equal(f0.rgb, f1.rgb)


def test_frame_count_does_not_change_the_layout() -> None:
    a = generate_apartment(SyntheticConfig(seed=7, rooms=6, frames=10))
    b = generate_apartment(SyntheticConfig(seed=7, rooms=6, frames=200, width=64, height=48))
    assert [r.rect for r in a.rooms] == [r.rect for r in b.rooms]
    assert [o.bbox_min.tolist() for o in a.objects] == [o.bbox_min.tolist() for o in b.objects]


# --- floor plan -------------------------------------------------------------------------------
def test_rooms_are_distinct_known_types_of_plausible_size() -> None:
    for apt in _layouts():
        labels = [r.label for r in apt.rooms]
        assert len(labels) == apt.config.rooms
        assert len(set(labels)) == len(labels)
        assert set(labels) <= set(ROOM_TYPES)
        for r in apt.rooms:
            x0, y0, x1, y1 = r.rect
            assert min(x1 - x0, y1 - y0) >= apt.config.min_room_side - 1e-6
        total = sum(r.area for r in apt.rooms)
        assert 60.0 - 1.0 <= total <= 120.0 + 1.0
        ox0, oy0, ox1, oy1 = apt.outer
        assert total == pytest.approx((ox1 - ox0) * (oy1 - oy0))


def test_doors_connect_all_rooms_through_shared_walls() -> None:
    for apt in _layouts():
        n = len(apt.rooms)
        assert n - 1 <= len(apt.doors) <= n - 1 + apt.config.extra_doors
        seen, stack = {0}, [0]
        while stack:
            for _, other in apt.neighbours(stack.pop()):
                if other not in seen:
                    seen.add(other)
                    stack.append(other)
        assert seen == {r.id for r in apt.rooms}
        for d in apt.doors:
            a, b = (apt.rooms[i] for i in d.rooms)
            ax = 0 if d.normal_axis == "x" else 1
            c = d.center[ax]
            # the door lies on the boundary line of both rooms, within both rooms' extent
            assert c in (a.rect[ax], a.rect[ax + 2]) and c in (b.rect[ax], b.rect[ax + 2])
            lo, hi = d.along
            for r in (a, b):
                assert r.rect[1 - ax] < lo < hi < r.rect[3 - ax]
            # the opening is open below the door height and closed above it
            olo, ohi = d.opening_box(apt.config.wall_thickness)
            below = [
                w for w in apt.walls if np.all(w.lo < ohi - 1e-6) and np.all(w.hi > olo + 1e-6)
            ]
            assert below == []
            above = [
                w for w in apt.walls
                if np.all(w.lo[:2] <= olo[:2] + 1e-6) and np.all(w.hi[:2] >= ohi[:2] - 1e-6)
                and w.lo[2] == pytest.approx(d.height)
            ]  # fmt: skip
            assert len(above) == 1


def test_region_layout_matches_rooms(apartment) -> None:
    layout = apartment.regions
    assert layout.ids == [r.id for r in apartment.rooms]
    for region, room in zip(layout, apartment.rooms, strict=True):
        assert region.label == room.label
        assert region.area == pytest.approx(room.area)
        assert region.z_min == 0.0 and region.z_max == pytest.approx(apartment.config.wall_height)
    cx, cy = apartment.rooms[2].center
    assert layout.region_of(np.array([[cx, cy, 1.0]]))[0] == 2


# --- furniture --------------------------------------------------------------------------------
def test_objects_inside_their_region_without_overlaps() -> None:
    for apt in _layouts(seeds=range(3)):
        t = apt.config.wall_thickness
        lo_n, hi_n = apt.config.objects_per_room
        ids = [o.instance_id for o in apt.objects]
        assert ids == list(range(1, len(ids) + 1))
        for room in apt.rooms:
            objs = [o for o in apt.objects if o.room_id == room.id]
            assert lo_n <= len(objs) <= hi_n, (room.label, [o.label for o in objs])
            x0, y0, x1, y1 = room.interior(t)
            for o in objs:
                assert o.label in FURNITURE[room.label]
                assert o.bbox_min[0] >= x0 - 1e-6 and o.bbox_min[1] >= y0 - 1e-6
                assert o.bbox_max[0] <= x1 + 1e-6 and o.bbox_max[1] <= y1 + 1e-6
                assert o.bbox_min[2] >= -1e-9 and o.bbox_max[2] < apt.config.wall_height
                region = apt.regions.region_of(((o.bbox_min + o.bbox_max) / 2)[None])[0]
                assert region == room.id
            for i, a in enumerate(objs):
                for b in objs[i + 1 :]:
                    overlap = np.all(a.bbox_min < b.bbox_max) and np.all(b.bbox_min < a.bbox_max)
                    assert not overlap, (a.label, b.label)


def test_sink_in_kitchen_and_bathroom_and_shared_classes_exist() -> None:
    shared = shared_classes()
    assert {"kitchen", "bathroom"} <= set(shared["sink"])
    assert {"office", "dining room", "kitchen"} <= set(shared["chair"])
    for apt in _layouts(seeds=range(3), rooms=(4, 6, 8)):
        where: dict[str, set[str]] = {}
        for o in apt.objects:
            where.setdefault(o.label, set()).add(apt.rooms[o.room_id].label)
        assert where["sink"] == {"kitchen", "bathroom"}
        assert sum(len(v) > 1 for v in where.values()) >= 1
        sinks = [o for o in apt.objects if o.label == "sink"]
        colours = np.array([s.look("basin").color for s in sinks])
        assert np.abs(colours[0] - colours[1]).max() < 0.1  # alike, by design


# --- written scan -----------------------------------------------------------------------------
def test_written_scan_reads_back(scan_dir: Path, apartment) -> None:
    scan = read_native(scan_dir)
    assert len(scan) == SMALL.frames
    assert scan.intrinsics[0] == camera_intrinsics(SMALL)
    assert scan.regions is not None and scan.regions.labels == [r.label for r in apartment.rooms]
    assert len(scan.instance_table) == len(apartment.objects)
    frame = scan[5]
    assert frame.rgb.shape == (SMALL.height, SMALL.width, 3)
    assert frame.instances is not None and frame.instances.dtype == np.int32
    assert (frame.depth > 0).mean() > 0.99
    meta = json.loads((scan_dir / "synthetic.json").read_text())
    assert SyntheticConfig.from_dict(meta["config"]) == SMALL
    assert not [p for p in scan_dir.parent.iterdir() if p.name.startswith(".")]


def test_interrupted_generation_leaves_nothing(tmp_path: Path) -> None:
    def stop(fraction: float) -> None:
        if fraction > 0.3:
            raise KeyboardInterrupt("stopped at 30%")

    with pytest.raises(KeyboardInterrupt, match="stopped at 30%"):
        write_synthetic_scan(tmp_path / "scan", SMALL, progress=stop)
    assert list(tmp_path.iterdir()) == []


def test_progress_reaches_one(tmp_path: Path) -> None:
    seen: list[float] = []
    write_synthetic_scan(
        tmp_path / "scan",
        SyntheticConfig(seed=1, rooms=4, frames=4, width=32, height=24),
        seen.append,
    )
    assert seen == sorted(seen) and seen[-1] == 1.0 and len(seen) >= 4


def test_ground_truth_loads(scan_dir: Path, apartment) -> None:
    gt = GroundTruth.load(scan_dir)
    assert len(gt.regions) == len(apartment.rooms)
    assert len(gt.entrances) == len(apartment.doors)
    for e, d in zip(gt.entrances, apartment.doors, strict=True):
        assert (
            e.regions == d.rooms
            and e.center[2] == 0.0
            and e.width == pytest.approx(SMALL.door_width)
        )
        assert gt.regions.region_of(np.array([e.center[:2]]))[0] in e.regions
    boxes = gt.object_boxes()
    assert len(boxes) == len(apartment.objects)
    for o in apartment.objects:
        lo, hi, label = boxes[o.instance_id]
        assert label == o.label and gt.instances[o.instance_id].region_id == o.room_id
        np.testing.assert_allclose(lo, o.bbox_min, atol=1e-6)
        np.testing.assert_allclose(hi, o.bbox_max, atol=1e-6)
    assert gt.occupancy is not None and gt.occupancy.resolution == pytest.approx(0.05)


def test_occupancy_free_at_cameras_occupied_at_walls(scan_dir: Path, apartment) -> None:
    occ = GroundTruth.load(scan_dir).occupancy
    assert np.array_equal(occ.cells, apartment.occupancy().cells)
    scan = read_native(scan_dir)
    assert occ.is_free(scan.camera_centers[:, :2]).all()
    # wall centrelines are occupied except in door openings, which are free
    for w in apartment.walls:
        if w.lo[2] > 1.5:
            continue  # wall above a door
        mid = (w.lo + w.hi) / 2
        long_axis = int(np.argmax(w.hi[:2] - w.lo[:2]))
        pts = np.repeat(mid[None, :2], 9, axis=0)
        pts[:, long_axis] = np.linspace(w.lo[long_axis] + 0.01, w.hi[long_axis] - 0.01, 9)
        cells = occ.world_to_cell(pts)
        assert (occ.cells[cells[:, 1], cells[:, 0]] == OCCUPIED).all()
    for d in apartment.doors:
        assert occ.is_free(np.array([d.center]))[0]
    x0, y0, x1, y1 = apartment.outer
    c = occ.world_to_cell(np.array([[x0 - 0.2, y0 - 0.2], [x1 + 0.2, (y0 + y1) / 2]]))
    assert (occ.cells[c[:, 1], c[:, 0]] == UNKNOWN).all()
    for o in apartment.objects:
        if o.label in ("rug",):
            c = occ.world_to_cell(((o.bbox_min + o.bbox_max) / 2)[None, :2])[0]
            assert occ.cells[c[1], c[0]] == FREE  # flat on the floor: the robot drives over it
        elif o.bbox_max[2] < 1.5 and o.bbox_max[2] > 0.3:
            c = occ.world_to_cell(((o.bbox_min + o.bbox_max) / 2)[None, :2])[0]
            assert occ.cells[c[1], c[0]] == OCCUPIED, o.label


def test_instance_masks_match_instance_table(scan_dir: Path) -> None:
    scan = read_native(scan_dir)
    table = scan.instance_table
    boxes = table.boxes()
    found = set()
    for frame in scan:
        ids = np.unique(frame.instances)
        assert all(int(i) in table for i in ids if i > 0)
        pts, valid, _ = frame.points()
        inst = frame.instances.ravel()
        for i in ids[ids > 0]:
            m = valid & (inst == i)
            lo, hi = boxes[int(i)]
            inside = np.all((pts[m] >= lo - 0.03) & (pts[m] <= hi + 0.03), axis=1)
            assert inside.mean() > 0.98, table.label(int(i))
            found.add(int(i))
        # walls, floor and ceiling carry instance 0 and back-project inside the apartment
        assert (pts[valid, 2] > -0.02).all() and (pts[valid, 2] < SMALL.wall_height + 0.02).all()
    assert len(found) >= len(table) // 3


def test_depth_is_z_depth_reprojection_consistent(apartment) -> None:
    cfg = SyntheticConfig(seed=3, rooms=4, frames=12, width=120, height=90)
    hub = apartment.rooms[0].hub
    pitch = np.radians(cfg.pitch_deg)
    poses = np.stack(
        [
            camera_pose(hub[0], hub[1], 1.3, 0.3, pitch),
            camera_pose(hub[0] + 0.3, hub[1] + 0.15, 1.25, 0.55, pitch),
        ]
    )
    f0, f1 = list(render_frames(apartment, cfg, poses))
    intr = f0.intrinsics
    pts, valid = backproject(f0.depth, intr, f0.pose)
    uv, z, in_view = project(pts[valid], intr, f1.pose)
    assert in_view.sum() > 0.3 * valid.sum()
    pix = np.round(uv[in_view]).astype(int)
    d1 = f1.depth[pix[:, 1], pix[:, 0]]
    close = np.abs(d1 - z[in_view]) < 0.01 + 0.005 * z[in_view]
    assert close.mean() > 0.85  # the rest are occlusions and silhouette pixels
    # ray length instead of z-depth would disagree off the image centre
    rays = np.linalg.norm(pts[valid] - f0.pose[:3, 3], axis=1)
    assert np.abs(rays - f0.depth.ravel()[valid]).max() > 0.1


def test_culling_is_exact(apartment) -> None:
    cfg = SyntheticConfig(seed=3, rooms=4, frames=20, width=64, height=48)
    intr = camera_intrinsics(cfg)
    fast, slow = Renderer(apartment, intr), Renderer(apartment, intr, cull=False)
    for pose in plan_trajectory(apartment, cfg)[::3]:
        for a, b in zip(fast.render(pose), slow.render(pose), strict=True):
            assert np.array_equal(a, b)


# --- trajectory -------------------------------------------------------------------------------
def test_trajectory_visits_every_room_smoothly() -> None:
    for apt in _layouts(seeds=range(3), rooms=(4, 6, 8)):
        cfg = dataclasses.replace(apt.config, frames=60)
        poses = plan_trajectory(apt, cfg)
        assert poses.shape == (60, 4, 4)
        centres = poses[:, :3, 3]
        rooms = apt.room_of(centres[:, :2])
        assert set(rooms.tolist()) == {r.id for r in apt.rooms}
        assert np.allclose(centres[:, 2], cfg.camera_height)
        forward = poses[:, :3, 2]
        pitch = np.degrees(np.arcsin(-forward[:, 2]))
        assert np.allclose(pitch, cfg.pitch_deg)
        step = np.linalg.norm(np.diff(centres[:, :2], axis=0), axis=1)
        assert step.max() < 3.0 * np.median(step[step > 1e-6]) + 0.3
        occ = apt.occupancy()
        assert occ.is_free(centres[:, :2]).all()
        for lo, hi in apt.solid_boxes():
            assert not np.any(np.all((centres > lo) & (centres < hi), axis=1))


def test_rooms_and_objects_are_seen_by_several_frames() -> None:
    cfg = SyntheticConfig(seed=0, rooms=6, frames=150, width=80, height=60)
    apt = generate_apartment(cfg)
    seen = dict.fromkeys((o.instance_id for o in apt.objects), 0)
    in_room = np.zeros(len(apt.rooms), dtype=int)
    for f in render_frames(apt, cfg):
        ids, counts = np.unique(f.instances, return_counts=True)
        for i, c in zip(ids, counts, strict=True):
            if i > 0 and c >= 3:
                seen[int(i)] += 1
        in_room[apt.room_of(f.pose[None, :2, 3])[0]] += 1
    assert (in_room >= 5).all(), in_room
    frac = np.mean([v >= 3 for v in seen.values()])
    assert frac >= 0.85, seen


# --- config -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("bad", "why"),
    [
        ({"rooms": 3}, "rooms must be 4..40, got 3"),
        ({"rooms": 41}, "rooms must be 4..40, got 41"),
        ({"frames": 0}, "frames must be >= 1, got 0"),
        ({"width": 4}, "image must be at least 8x8, got 4x"),
        ({"camera_height": 3.0}, "camera_height must lie between 0.2 m and the ceiling"),
        ({"objects_per_room": (5, 2)}, r"objects_per_room must be \(lo, hi\) .* got \(5, 2\)"),
    ],
)
def test_invalid_config_is_refused(bad: dict, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        SyntheticConfig(**bad)


def test_config_round_trips_and_rejects_unknown_keys() -> None:
    cfg = SyntheticConfig(seed=5, rooms=7, area_per_room=(11.0, 14.0))
    assert SyntheticConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match="unknown"):
        SyntheticConfig.from_dict({"seed": 1, "colour": "red"})
