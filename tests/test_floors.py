"""Floors from geometry (issue 27): storeys and stairs found in scans, and their evaluation."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from topofield.evaluation.floors import evaluate_floors, match_floors, surface_points
from topofield.floors import (
    Floor,
    FloorConfig,
    FloorLayout,
    SurfaceSample,
    find_floors,
    floor_of,
    floors_from_surfaces,
)
from topofield.scan.formats import read_native
from topofield.scan.ground_truth import BuildingTruth, GroundTruth
from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

BUILDINGS = {
    "two": SyntheticConfig(seed=21, floors=2, rooms=5, frames=120, width=96, height=72),
    "three": SyntheticConfig(seed=22, floors=3, rooms=4, frames=180, width=80, height=60),
    "robot": SyntheticConfig.preset(
        "hard-robot", seed=23, floors=2, rooms=5, frames=120, width=96, height=72
    ),
}


@pytest.fixture(scope="module", params=sorted(BUILDINGS))
def building(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = BUILDINGS[request.param]
    return write_synthetic_scan(tmp_path_factory.mktemp(request.param) / "scan", cfg)


def _truth(scan_dir: Path) -> BuildingTruth:
    truth = GroundTruth.load(scan_dir).building
    assert truth is not None
    return truth


def test_storeys_points_and_stairs_are_found(building: Path) -> None:
    scan = read_native(building)
    truth = _truth(building)
    layout = find_floors(scan)
    ev = evaluate_floors(layout, truth, surface_points(scan, stride=8))
    assert ev.floors_found == ev.floors == ev.floors_matched == len(truth.floors)
    assert ev.height_error < 0.03
    assert [f.index for f in layout.floors] == list(range(len(layout.floors)))
    assert ev.points > 10_000 and ev.points_right >= 0.99
    assert min(ev.points_right_per_floor.values()) >= 0.98
    assert ev.stairs_matched == ev.stairs == len(truth.stairs)
    assert ev.stairs_found == ev.stairs  # no connector where there is none
    assert FloorLayout.from_dict(json.loads(json.dumps(layout.to_dict()))) == layout
    # the bands tile the heights: each storey's band ends where the next one's begins
    for a, b in zip(layout.floors, layout.floors[1:], strict=False):
        assert a.z_max == b.z_min and a.floor_z < a.z_max < b.floor_z
    # every camera off the stairs stands in its true storey's band
    off = np.array(truth.frame_stairs) < 0
    assert np.array_equal(
        layout.floor_of(scan.camera_centers[off]), np.array(truth.frame_floor)[off]
    )


def test_one_floor_apartment_has_one_floor_and_no_stairs(tmp_path: Path) -> None:
    cfg = SyntheticConfig(seed=4, rooms=5, frames=40, width=96, height=72)
    scan = read_native(write_synthetic_scan(tmp_path / "flat", cfg))
    layout = find_floors(scan)
    assert len(layout.floors) == 1 and layout.stairs == []
    (floor,) = layout.floors
    assert abs(floor.floor_z) < 0.02 and floor.camera_z == pytest.approx(
        cfg.camera_height, abs=0.05
    )
    pts = surface_points(scan, stride=16)
    assert np.all(layout.floor_of(pts) == 0)
    assert floor.z_min <= pts[:, 2].min() and floor.z_max >= pts[:, 2].max()


def _plane(z: float, x: tuple[float, float], y: tuple[float, float], up: bool, n: int = 400):
    rng = np.random.default_rng(int(z * 100) + n)
    pts = np.c_[rng.uniform(*x, n), rng.uniform(*y, n), np.full(n, z)]
    normals = np.tile([0.0, 0.0, 1.0 if up else -1.0], (n, 1))
    return pts, normals


def test_a_wardrobe_top_is_no_floor_and_a_floor_needs_cameras() -> None:
    """Up-facing surfaces two metres up (a wardrobe, a high shelf) and a roof terrace no camera
    walked are not storeys; the floor under each camera level is."""
    parts = [
        _plane(0.0, (0, 8), (0, 6), up=True, n=4000),  # ground floor
        _plane(2.05, (0, 1), (0, 0.6), up=True, n=600),  # wardrobe top
        _plane(0.75, (2, 3), (2, 3), up=True, n=800),  # table
        _plane(2.6, (0, 8), (0, 6), up=False, n=1500),  # ceiling
        _plane(3.0, (0, 8), (0, 6), up=True, n=3000),  # first floor
        _plane(6.0, (0, 8), (0, 6), up=True, n=3000),  # roof, never walked
    ]
    pts = np.concatenate([p for p, _ in parts])
    nrm = np.concatenate([n for _, n in parts])
    surfaces = SurfaceSample(pts, nrm, np.ones(len(pts)))
    climb = np.linspace(1.4, 4.2, 8)
    cam_z = np.r_[np.full(40, 1.3), climb, np.full(40, 4.3)]
    cams = np.c_[np.r_[np.linspace(1, 6, 40), np.full(8, 7.0), np.linspace(6, 1, 40)],
                 np.r_[np.full(40, 3.0), np.linspace(1, 4, 8), np.full(40, 3.0)], cam_z]  # fmt: skip
    layout = floors_from_surfaces(cams, surfaces)
    assert [round(f.floor_z, 2) for f in layout.floors] == [0.0, 3.0]
    assert layout.floors[0].ceiling_z == pytest.approx(2.6)
    assert layout.floors[0].z_max == pytest.approx(2.8)  # the middle of the slab
    (stairs,) = layout.stairs
    assert stairs.floors == (0, 1) and stairs.source == "poses"
    assert stairs.xy_min[1] <= 1.0 and stairs.xy_max[1] >= 4.0
    # without the climbing frames the storeys stand, the stairs go
    walked = np.r_[np.arange(40), np.arange(48, 88)]
    assert floors_from_surfaces(cams[walked], surfaces).stairs == []


def test_floor_of_bands_and_clipping() -> None:
    floors = [Floor(0, -0.2, 2.8, 0.0), Floor(1, 2.8, 5.8, 3.0), Floor(2, 5.8, 8.6, 6.0)]
    z = np.array([-5.0, 0.0, 2.79, 2.8, 3.0, 5.9, 100.0])
    assert floor_of(floors, z).tolist() == [0, 0, 0, 1, 1, 2, 2]
    pts = np.c_[np.zeros((len(z), 2)), z]
    assert FloorLayout(floors, []).floor_of(pts).tolist() == [0, 0, 0, 1, 1, 2, 2]
    assert floor_of(floors[:1], z).tolist() == [0] * len(z)


def test_evaluation_counts_what_is_missed(building: Path) -> None:
    """A layout that misses a storey or the stairs scores below 1: the figures can fail."""
    scan = read_native(building)
    truth = _truth(building)
    layout = find_floors(scan)
    pts = surface_points(scan, stride=16)
    merged = FloorLayout([dataclasses.replace(layout.floors[0], z_max=1e9)], [])
    ev = evaluate_floors(merged, truth, pts)
    assert ev.floors_matched == 1 < ev.floors
    assert ev.points_right < 0.9
    assert ev.stairs_matched == 0 and ev.stairs_recall == 0.0
    # a storey found 40 cm off is no match
    shifted = FloorLayout(
        [dataclasses.replace(f, floor_z=f.floor_z + 0.4) for f in layout.floors], layout.stairs
    )
    assert match_floors(shifted, truth) == {}
    assert evaluate_floors(shifted, truth, pts).stairs_matched == 0
    # the true storeys come from the exactly placed points when given (a drifting scan)
    lifted = pts + np.array([0.0, 0.0, 3.0])
    assert evaluate_floors(layout, truth, pts, true_points=lifted).points_right < 0.6
    with pytest.raises(ValueError, match="pair"):
        evaluate_floors(layout, truth, pts, true_points=lifted[:-1])


def test_a_malformed_layout_record_is_refused() -> None:
    with pytest.raises(ValueError, match="malformed"):
        FloorLayout.from_dict({"floors": [{"index": 0}]})
    with pytest.raises(ValueError, match="indexed"):
        FloorLayout.from_dict({"floors": [], "stairs": []})


def test_find_floors_refuses_an_empty_scan(building: Path) -> None:
    scan = read_native(building)
    empty = dataclasses.replace(scan, frame_names=[], poses=np.zeros((0, 4, 4)), intrinsics=[])
    with pytest.raises(ValueError, match="no frames"):
        find_floors(empty, FloorConfig())
