"""The harder synthetic presets (issue 17): free-standing furniture, an open-plan kitchen and
living room, double doors and doors by corners, two rooms of one type, a glancing trajectory,
other camera heights. The default apartment is unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from topofield.scan.synthetic import SyntheticConfig, generate_apartment, plan_trajectory
from topofield.scan.synthetic.config import PRESETS

HARD_SEEDS = (1, 2, 3)


@pytest.fixture(scope="module")
def hard() -> dict[int, object]:
    return {s: generate_apartment(SyntheticConfig.preset("hard", seed=s)) for s in HARD_SEEDS}


def test_presets_and_the_default() -> None:
    assert SyntheticConfig.preset("default") == SyntheticConfig()
    assert SyntheticConfig.preset("hard", seed=5, rooms=7).rooms == 7
    robot = SyntheticConfig.preset("hard-robot")
    assert robot.camera_height == pytest.approx(0.3) and robot.hfov_deg == 90.0
    assert SyntheticConfig.preset("hard-handheld").camera_height == pytest.approx(1.5)
    assert set(PRESETS) >= {"default", "hard", "hard-robot", "hard-handheld"}
    with pytest.raises(ValueError, match="unknown synthetic preset"):
        SyntheticConfig.preset("nightmare")
    with pytest.raises(ValueError, match="duplicate_rooms"):
        SyntheticConfig(rooms=4, duplicate_rooms=1)
    # the default apartment keeps its single-width doors away from corners and distinct types
    apt = generate_apartment(SyntheticConfig(seed=0))
    assert {d.width for d in apt.doors} == {0.9}
    labels = [r.label for r in apt.rooms]
    assert len(set(labels)) == len(labels)


def _wall_gap(obj, room, t: float) -> float:
    """Least distance (metres) from an object's footprint to its room's wall faces."""
    x0, y0, x1, y1 = room.interior(t)
    lo, hi = obj.bbox_min, obj.bbox_max
    return float(min(lo[0] - x0, lo[1] - y0, x1 - hi[0], y1 - hi[1]))


def test_hard_apartments_hold_the_hard_cases(hard) -> None:
    free_standing, wide, by_corner = 0, 0, 0
    for apt in hard.values():
        t = apt.config.wall_thickness
        rooms = {r.id: r for r in apt.rooms}
        labels = [r.label for r in apt.rooms]
        assert len(labels) - len(set(labels)) == 1, labels  # two rooms of one type
        for o in apt.objects:
            if o.label in ("sofa", "bed", "table") and _wall_gap(o, rooms[o.room_id], t) > 0.3:
                free_standing += 1
        for d in apt.doors:
            a, b = (rooms[i] for i in d.rooms)
            if {a.label, b.label} == {"kitchen", "living room"}:
                assert d.width > 1.6  # the open-plan opening
            wide += d.width > 1.2
            # distance from the opening to the nearest wall junction along its wall
            lo, hi = d.along
            ends = [
                v
                for r in (a, b)
                for v in (
                    (r.rect[1], r.rect[3]) if d.normal_axis == "x" else (r.rect[0], r.rect[2])
                )
            ]
            gap = min(min(abs(lo - e), abs(hi - e)) for e in ends)
            assert gap >= apt.config.corner_margin + t / 2 - 1e-6
            by_corner += gap < 0.3
    assert free_standing >= len(hard)  # a sofa, bed or table in a room's middle per apartment
    assert wide >= len(hard) and by_corner >= 1


def test_glancing_trajectory_passes_doors_quickly(hard) -> None:
    apt = hard[HARD_SEEDS[0]]
    glance = plan_trajectory(apt, apt.config)
    tour = plan_trajectory(
        apt, SyntheticConfig.preset("hard", seed=HARD_SEEDS[0], trajectory="tour")
    )
    assert glance.shape == tour.shape == (apt.config.frames, 4, 4)

    doors = np.array([d.center for d in apt.doors])

    def in_doorways(poses: np.ndarray) -> int:
        """Frames taken within 0.6 m of a door's middle."""
        d = np.linalg.norm(poses[:, None, :2, 3] - doors[None], axis=2)
        return int((d.min(axis=1) < 0.6).sum())

    assert in_doorways(glance) < 0.85 * in_doorways(tour)
    grid = apt.occupancy().inflated(0.05)
    assert grid.is_free(glance[:, :2, 3]).all()


def test_robot_camera_height() -> None:
    cfg = SyntheticConfig.preset("hard-robot", seed=HARD_SEEDS[1], frames=20)
    poses = plan_trajectory(generate_apartment(cfg), cfg)
    assert np.allclose(poses[:, 2, 3], 0.3)
    assert np.allclose(poses[:, 2, 2], 0.0, atol=1e-9)  # looking level


@pytest.fixture(scope="module")
def l_shaped() -> list[object]:
    """Small apartments in which every room that has a corner free of doors is an L."""
    return [
        generate_apartment(SyntheticConfig(seed=s, rooms=5, l_shaped_fraction=1.0))
        for s in (1, 2, 3)
    ]


def test_l_shaped_rooms_are_exact_in_the_ground_truth(l_shaped) -> None:
    """The notch is a solid block: occupied in the occupancy, outside the region polygon (an L
    of six corners whose area is the room's), free of furniture, doors and the camera path."""
    from topofield.scan.occupancy import FREE, OCCUPIED

    notched = 0
    for apt in l_shaped:
        t, h = apt.config.wall_thickness, apt.config.wall_thickness / 2
        occ = apt.occupancy()
        regions = apt.regions
        poses = plan_trajectory(apt, apt.config)
        for room in apt.rooms:
            region = regions[room.id]
            assert region.area == pytest.approx(room.area)
            if room.notch is None:
                continue
            notched += 1
            x0, y0, x1, y1 = room.rect
            nx0, ny0, nx1, ny1 = room.notch
            assert len(region.polygon) == 6
            assert room.area == pytest.approx((x1 - x0) * (y1 - y0) - (nx1 - nx0) * (ny1 - ny0))
            lo, hi = room.notch_box(t, apt.config.wall_height)
            # every cell of the block is occupied; a cell beyond its inner faces is free (or
            # furniture), and the room's polygon holds it, not the block's inside
            ys, xs = np.mgrid[0 : occ.shape[0], 0 : occ.shape[1]]
            xy = occ.cell_to_world(np.stack([xs.ravel(), ys.ravel()], axis=1))
            inside = np.all((xy > lo[:2] + 1e-6) & (xy < hi[:2] - 1e-6), axis=1)
            assert (occ.cells.ravel()[inside] == OCCUPIED).all()
            mid = (np.array(room.notch[:2]) + np.array(room.notch[2:])) / 2
            assert apt.room_of(mid[None])[0] == -1
            assert regions.region_of(mid[None])[0] == -1
            for o in apt.objects:
                assert not np.all((o.bbox_min < hi) & (o.bbox_max > lo)), (room.id, o.label)
            for d in apt.doors:
                dlo, dhi = d.opening_box(t)
                assert not np.all((dlo[:2] < hi[:2] + 0.3) & (dhi[:2] > lo[:2] - 0.3)), d
            cam = poses[:, :2, 3]
            assert not np.any(np.all((cam > lo[:2] - 0.1) & (cam < hi[:2] + 0.1), axis=1))
            # the L's inner corner is floor of this room
            corner = np.array(
                [
                    nx0 - h - 0.03 if nx0 > x0 else nx1 + h + 0.03,
                    ny0 - h - 0.03 if ny0 > y0 else ny1 + h + 0.03,
                ]
            )
            assert apt.room_of(corner[None])[0] == room.id
            assert regions.region_of(corner[None])[0] == room.id
        assert occ.is_free(poses[:, :2, 3]).all()
        assert (occ.cells == FREE).any()
    assert notched >= 5


def test_l_shaped_rooms_from_their_own_stream() -> None:
    """Rooms are L-shaped only when asked; the rest of the plan stays as it was."""
    plain = generate_apartment(SyntheticConfig(seed=2, rooms=5))
    ell = generate_apartment(SyntheticConfig(seed=2, rooms=5, l_shaped_fraction=1.0))
    assert all(r.notch is None for r in plain.rooms)
    assert any(r.notch is not None for r in ell.rooms)
    assert [(r.label, r.rect) for r in plain.rooms] == [(r.label, r.rect) for r in ell.rooms]
    assert [d.center for d in plain.doors] == [d.center for d in ell.doors]
    assert SyntheticConfig.preset("hard").l_shaped_fraction > 0
    with pytest.raises(ValueError, match="l_shaped_fraction"):
        SyntheticConfig(l_shaped_fraction=1.5)


def test_l_shaped_room_written_as_its_polygon(tmp_path) -> None:
    """regions.json, occupancy.png and the summary of a written scan carry the L."""
    import json

    from topofield.scan import GroundTruth
    from topofield.scan.synthetic import write_synthetic_scan

    cfg = SyntheticConfig(seed=1, rooms=4, l_shaped_fraction=1.0, frames=4, width=32, height=24)
    apt = generate_apartment(cfg)
    path = write_synthetic_scan(tmp_path / "ell", cfg)
    gt = GroundTruth.load(path)
    for room in apt.rooms:
        np.testing.assert_allclose(gt.regions[room.id].polygon, room.polygon())
    assert np.array_equal(gt.occupancy.cells, apt.occupancy().cells)
    summary = json.loads((path / "synthetic.json").read_text())["summary"]["rooms"]
    assert [r.get("notch") for r in summary] == [
        list(r.notch) if r.notch else None for r in apt.rooms
    ]


def test_a_door_that_fills_its_wall_is_drawn() -> None:
    """Seed 9301 of the hard preset has a double door exactly as wide as its shared wall
    allows (the two margins meet up to rounding): the plan is drawn, the door centred there
    and inside its rooms' shared wall."""
    apt = generate_apartment(SyntheticConfig.preset("hard", seed=9301))
    rooms = {r.id: r for r in apt.rooms}
    for door in apt.doors:
        a, b = (rooms[k].rect for k in door.rooms)
        k = 1 if door.normal_axis == "x" else 0  # the coordinate along the wall
        lo, hi = max(a[k], b[k]), min(a[k + 2], b[k + 2])
        along = door.center[k]
        assert lo + door.width / 2 - 1e-6 <= along <= hi - door.width / 2 + 1e-6
