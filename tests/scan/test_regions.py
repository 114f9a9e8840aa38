from __future__ import annotations

import json

import numpy as np
import pytest

from topofield.errors import ScanFormatError
from topofield.scan.regions import Region, RegionLayout


def _layout() -> RegionLayout:
    l_shape = np.array([[0, 0], [4, 0], [4, 1], [1, 1], [1, 3], [0, 3]], dtype=float)
    return RegionLayout(
        [
            Region(0, "hallway", l_shape),
            Region(
                1,
                "kitchen",
                np.array([[1, 1], [4, 1], [4, 3], [1, 3]], dtype=float),
                z_min=0.0,
                z_max=2.5,
            ),
            Region(2, "bedroom", np.array([[4, 0], [7, 0], [7, 3], [4, 3]], dtype=float)),
        ]
    )


def test_region_of_points_in_nonconvex_polygons() -> None:
    layout = _layout()
    pts = np.array(
        [
            [0.5, 2.5, 1.0],  # L arm -> hallway
            [3.0, 0.5, 1.0],  # L base -> hallway
            [2.0, 2.0, 1.0],  # notch of the L -> kitchen
            [2.0, 2.0, 3.0],  # above the kitchen's z range -> outside
            [5.0, 1.0, 5.0],  # bedroom has no z range
            [-1.0, 0.0, 1.0],  # outside
        ]
    )
    np.testing.assert_array_equal(layout.region_of(pts), [0, 0, 1, -1, 2, -1])
    np.testing.assert_array_equal(layout.region_of(pts[:, :2])[:3], [0, 0, 1])
    assert layout.labels == ["hallway", "kitchen", "bedroom"]
    np.testing.assert_array_equal(layout.label_index_of(pts), [0, 0, 1, -1, 2, -1])


def test_region_of_matches_bruteforce_on_many_points() -> None:
    layout = _layout()
    rng = np.random.default_rng(1)
    pts = rng.uniform([-1, -1, 0], [8, 4, 2], size=(200_000, 3))
    ids = layout.region_of(pts)
    x, y = pts[:, 0], pts[:, 1]
    expect = np.full(len(pts), -1)
    in_bed = (x >= 4) & (x <= 7) & (y >= 0) & (y <= 3)
    in_hall = ((x >= 0) & (x <= 4) & (y >= 0) & (y <= 1)) | (
        (x >= 0) & (x <= 1) & (y >= 0) & (y <= 3)
    )
    in_kitchen = (x >= 1) & (x <= 4) & (y >= 1) & (y <= 3)
    expect[in_bed] = 2
    expect[in_kitchen] = 1
    expect[in_hall] = 0
    interior = (
        np.min(np.abs(np.stack([x - 0, x - 1, x - 4, x - 7, y - 0, y - 1, y - 3])), axis=0) > 1e-6
    )
    np.testing.assert_array_equal(ids[interior], expect[interior])


def test_json_round_trip_and_errors(tmp_path) -> None:
    layout = _layout()
    path = tmp_path / "regions.json"
    layout.save(path)
    again = RegionLayout.load(path)
    assert [r.label for r in again] == [r.label for r in layout]
    np.testing.assert_allclose(again[1].polygon, layout[1].polygon)
    assert again[1].z_max == 2.5 and again[0].z_min is None
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"regions": [{"id": 0, "label": "x", "polygon": [[0, 0], [1, 1]]}]}))
    with pytest.raises(ScanFormatError, match=r"bad\.json.*polygon"):
        RegionLayout.load(bad)
    bad.write_text("{not json")
    with pytest.raises(ScanFormatError, match="not valid JSON"):
        RegionLayout.load(bad)
    with pytest.raises(ScanFormatError, match="not found"):
        RegionLayout.load(tmp_path / "missing.json")


def test_duplicate_ids_rejected() -> None:
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    with pytest.raises(ValueError, match="unique"):
        RegionLayout([Region(0, "a", sq), Region(0, "b", sq)])
