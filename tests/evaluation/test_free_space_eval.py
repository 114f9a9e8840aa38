"""The evaluation measures where robots are (issue 25): free space at four heights, camera
poses, outside, calibration; and a scene built with its own layout is measured by it."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.scenes import building_scan, building_store
from topofield.evaluation.free_space import (
    HEIGHTS,
    INSET,
    _edge_distance,
    evaluate_free_space,
    free_space_points,
    pool_free_space,
)
from topofield.evaluation.metrics import held_out_points
from topofield.evaluation.report import evaluate_built_scene, evaluate_scene, markdown_tables
from topofield.scan.formats import read_native
from topofield.scan.ground_truth import GroundTruth
from topofield.scan.regions import Region, RegionLayout
from topofield.scene import Scene
from topofield.store import SceneStore, read_regions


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


def _same(a: object, b: object) -> bool:
    """Equal as JSON (NaN equals NaN)."""
    return json.dumps(a, sort_keys=True, default=float) == json.dumps(
        b, sort_keys=True, default=float
    )


def _evaluate(scene: Scene, scan_dir: Path) -> dict[str, Any]:
    """The scene's evaluation against its scan, without the text and image queries."""
    scan = read_native(scan_dir)
    m = scene.manifest
    return evaluate_scene(
        scene.query,
        scan,
        m.scan.train_frames,
        m.scan.test_frames,
        scene.topomap,
        scene.planner(),
        text=False,
        image=False,
        locator=scene.region_locator(),
    )


def test_one_storey_free_space_figures_are_measured_as_before(
    small_scene: Scene, small_scan_dir: Path
) -> None:
    ev = _evaluate(small_scene, small_scan_dir)
    scan = read_native(small_scan_dir)
    assert scan.regions is not None and "floors" not in ev
    held = held_out_points(scan, small_scene.manifest.scan.test_frames)
    direct = evaluate_free_space(
        small_scene.region_locator(), scan.regions, scan.camera_centers, held[:2]
    )
    assert _same(ev["free_space"], direct)
    assert isinstance(ev["free_space"]["floor"], float) and "storeys" not in ev["free_space"]


def test_pooled_blocks_weigh_each_storey_by_its_points() -> None:
    def block(answer: float, points: int, floor: float) -> dict[str, Any]:
        return {
            "heights": {"0.1": {"answer": answer, "field": answer / 2, "points": points}},
            "floor": floor,
            "poses": {"answer": answer, "field": answer, "points": points},
            "surface_answer": answer,
            "outside": {"none": answer, "points": points, "reasons": {"below floor": points}},
            "calibration": [
                {"band": "0-0.5", "points": points, "accuracy": answer, "confidence": 0.4}
            ],
            "worst_height": answer,
        }

    pooled = pool_free_space([block(1.0, 30, 0.0), block(0.5, 10, 3.2)], [100, 300])
    assert pooled["storeys"] == 2 and pooled["floor"] == [0.0, 3.2]
    h = pooled["heights"]["0.1"]
    assert h["points"] == 40 and h["answer"] == (30 * 1.0 + 10 * 0.5) / 40
    assert h["field"] == (30 * 0.5 + 10 * 0.25) / 40
    assert pooled["poses"]["points"] == 40
    assert pooled["surface_answer"] == (100 * 1.0 + 300 * 0.5) / 400
    assert pooled["outside"]["reasons"] == {"below floor": 40}
    assert pooled["calibration"][0]["points"] == 40
    assert pooled["worst_height"] == h["answer"]


def test_a_buildings_free_space_figure_pools_its_storeys(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    """Each room measured above its own storey's floor (before: every room above storey 0's
    floor, the upper storey's grid points in the storey below)."""
    made = building_store(tmp_path_factory)
    scene = Scene.load(SceneStore(made / "store"), "b2")
    scan_dir = building_scan(tmp_path_factory)
    ev = _evaluate(scene, scan_dir)
    gt = GroundTruth.load(scan_dir)
    assert gt.building is not None and len(gt.building.floors) == 2
    per = [ev["floors"]["per_floor"][f.index] for f in gt.building.floors]
    fs = ev["free_space"]
    assert fs["storeys"] == 2
    assert fs["floor"] == [p["free_space"]["floor"] for p in per]
    assert fs["floor"] == [f.floor_z for f in gt.building.floors]
    assert fs["floor"][1] > fs["floor"][0] + 2.0
    for key, h in fs["heights"].items():
        rows = [p["free_space"]["heights"][key] for p in per]
        assert all(r["points"] > 0 for r in rows)  # every storey's rooms are measured
        assert h["points"] == sum(r["points"] for r in rows)
        want = sum(r["answer"] * r["points"] for r in rows) / h["points"]
        assert abs(h["answer"] - want) < 1e-12
    surface = [p["points"] for p in per]
    want = sum(p["free_space"]["surface_answer"] * n for p, n in zip(per, surface, strict=True))
    assert abs(fs["surface_answer"] - want / sum(surface)) < 1e-12
    assert fs["poses"]["points"] == sum(p["free_space"]["poses"]["points"] for p in per)
    # one region vertex per room: each room counts the vertices of its own storey only
    rooms = [p["counts"]["gt_regions"] for p in per]
    want = sum(p["one_vertex_per_room"] * n for p, n in zip(per, rooms, strict=True))
    assert abs(ev["topomap"]["one_vertex_per_room"] - want / sum(rooms)) < 1e-12
    assert ev["topomap"]["counts"]["gt_regions"] == sum(rooms)
