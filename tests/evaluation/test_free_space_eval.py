"""The evaluation measures where robots are (issue 25): free space at four heights, camera
poses, outside, calibration; and a scene built with its own layout is measured by it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from topofield.evaluation.free_space import (
    HEIGHTS,
    INSET,
    _edge_distance,
    evaluate_free_space,
    free_space_points,
)
from topofield.evaluation.report import evaluate_built_scene, markdown_tables
from topofield.scan.formats import read_native
from topofield.scan.regions import Region, RegionLayout
from topofield.scene import Scene
from topofield.store import read_regions


def test_grid_keeps_inside_an_l_and_off_its_walls() -> None:
    ell = np.array([[0, 0], [4, 0], [4, 2], [2, 2], [2, 4], [0, 4]], dtype=float)
    lay = RegionLayout([Region(0, "hall", ell), Region(1, "box", ell + np.array([10.0, 0.0]))])
    pts = free_space_points(lay)
    mine = pts[pts[:, 2] == 0, :2]
    assert 0 < len(mine) < 25  # the notch's grid points are gone
    assert np.all(lay.region_of(mine) == 0)
    assert np.all(_edge_distance(mine, ell) >= INSET - 1e-9)
    assert not np.any((mine[:, 0] > 2) & (mine[:, 1] > 2))


def test_free_space_block_of_the_drawn_layout(small_scene: Scene, small_scan_dir: Path) -> None:
    scan = read_native(small_scan_dir)
    layout = scan.regions
    assert layout is not None
    fs = evaluate_free_space(small_scene.region_locator(), layout, scan.camera_centers)
    assert set(fs["heights"]) == {f"{h:g}" for h in HEIGHTS}
    for h in fs["heights"].values():
        assert h["points"] >= 4 * len(layout) and h["answer"] == 1.0  # the layout itself
        assert 0.0 <= h["field"] <= 1.0
    assert fs["poses"]["points"] > 0 and fs["poses"]["answer"] == 1.0
    assert fs["outside"]["none"] == 1.0 and fs["outside"]["points"] >= 4 * 7
    n = sum(h["points"] for h in fs["heights"].values()) + fs["poses"]["points"]
    assert sum(row["points"] for row in fs["calibration"]) == n


def test_a_scene_built_with_its_own_layout_is_measured_by_it(
    small_scene: Scene, small_scan_dir: Path
) -> None:
    """As `topofield build SCAN --regions FILE`: the scan the manifest names has no layout;
    the evaluation takes the one the bundle stores (before: no region figure at all)."""
    truth = dataclasses.replace(read_native(small_scan_dir), regions=None)
    ev = evaluate_built_scene(small_scene, truth)
    assert ev["region_accuracy"] > 0.5 and ev["region_points"] > 100
    assert ev["free_space"]["heights"]["1.2"]["answer"] == 1.0
    stored = read_regions(small_scene.bundle)
    assert stored is not None and ev["free_space"]["poses"]["points"] > 0
    text = markdown_tables([{"scene_id": "small", "mode": "topofield", **ev}])
    assert "free space 1.8 m" in text and "camera poses (floor)" in text
    assert "Calibration" in text
