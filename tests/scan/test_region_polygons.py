"""``polygon_problems`` / ``RegionLayout.problems``: what makes a room polygon unusable."""

from __future__ import annotations

import numpy as np
import pytest

from topofield.scan.regions import Region, RegionLayout, polygon_problems

L_SHAPE = [[0, 0], [4, 0], [4, 1], [1, 1], [1, 3], [0, 3]]


@pytest.mark.parametrize(
    "polygon",
    [
        [[0, 0], [1, 0], [0, 1]],
        L_SHAPE,
        L_SHAPE[::-1],  # either winding
        [[x + 1e5, y - 1e5] for x, y in L_SHAPE],  # far from the origin
        [[np.cos(t), np.sin(t)] for t in np.linspace(0, 2 * np.pi, 400, endpoint=False)],
    ],
)
def test_simple_polygons_have_no_problems(polygon: list[list[float]]) -> None:
    assert polygon_problems(np.asarray(polygon, dtype=np.float64)) == []


@pytest.mark.parametrize(
    ("polygon", "words"),
    [
        ([[0, 0], [2, 2], [2, 0], [0, 2]], "intersects itself"),
        ([[0, 0], [1, 0], [2, 0]], "degenerate"),
        ([[0, 0], [1, 0], [1, 0], [1, 1]], "coincide"),
        ([[0, 0], [1, 0], [1, 1], [0, 0]], "coincide"),  # the closing edge
        ([[0, 0], [2, 0], [2, 2], [1, 0], [0, 2]], "intersects itself"),  # touches an edge
        ([[0, 0], [3, 0], [3, 1], [1, 1], [2, 1], [2, 2], [0, 2]], "intersects itself"),
        ([[0, 0], [0.005, 0], [0.005, 0.005]], "degenerate"),  # 12.5 cm^2 < 1 cm x 1 cm
    ],
)
def test_bad_polygons_are_named(polygon: list[list[float]], words: str) -> None:
    problems = polygon_problems(np.asarray(polygon, dtype=np.float64))
    assert problems and words in problems[0], problems


def test_layout_problems_name_the_region() -> None:
    layout = RegionLayout(
        [
            Region(0, "hall", np.array(L_SHAPE, dtype=np.float64)),
            Region(1, "bath", np.array([[0, 0], [2, 2], [2, 0], [0, 2]], dtype=np.float64)),
            Region(2, "attic", np.array(L_SHAPE, dtype=np.float64), z_min=3.0, z_max=2.0),
        ]
    )
    problems = layout.problems()
    assert problems[0].startswith("region 1 (bath): the polygon intersects itself")
    assert problems[-1] == "region 2 (attic): z_min 3.0 is not below z_max 2.0"
    assert not any(p.startswith("region 0") for p in problems)
