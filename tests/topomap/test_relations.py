"""Geometry words: compass directions (x = east, y = north), relations, captions."""

from __future__ import annotations

import numpy as np
import pytest

from topofield.topomap.relations import (
    article,
    box_distance,
    box_iou,
    compass,
    join_words,
    object_object_relation,
    position_in,
    position_relative,
    region_caption,
)


@pytest.mark.parametrize(
    ("dx", "dy", "word"),
    [
        (1, 0, "east"),
        (0, 1, "north"),
        (-1, 0, "west"),
        (0, -1, "south"),
        (1, 1, "northeast"),
        (1, -1, "southeast"),
        (-1, 1, "northwest"),
        (-1, -1, "southwest"),
    ],
)
def test_compass(dx: float, dy: float, word: str) -> None:
    assert compass(dx, dy) == word


def test_position_words() -> None:
    # the supplement's example: the end node lies at larger x and smaller y -> southeast
    assert position_relative((-8.82, 2.69), (-3.24, -0.28)) == "b to the southeast of a"
    assert position_relative((0, 0), (0.05, 0.05)) == "b at a"
    lo, hi = np.array([0.0, 0.0]), np.array([3.0, 3.0])
    assert position_in((1.5, 1.5), lo, hi) == "a in the center of b"
    assert position_in((2.9, 2.9), lo, hi) == "a in the northeast of b"
    assert position_in((0.1, 1.5), lo, hi) == "a in the west of b"
    assert position_in((5.0, 1.5), lo, hi) == "a outside b, to the east"


def test_boxes() -> None:
    a = (np.zeros(3), np.ones(3))
    assert box_iou(*a, *a) == pytest.approx(1.0)
    assert box_iou(*a, np.full(3, 0.5), np.full(3, 1.5)) == pytest.approx(0.125 / 1.875)
    assert box_iou(*a, np.full(3, 2.0), np.full(3, 3.0)) == 0.0
    assert box_distance(*a, np.array([2.0, 0, 0]), np.array([3.0, 1, 1])) == pytest.approx(1.0)
    assert box_distance(*a, np.full(3, 0.5), np.full(3, 2.0)) == 0.0


def test_object_relations() -> None:
    table = (np.array([0, 0, 0.0]), np.array([1, 1, 0.75]))
    lamp = (np.array([0.4, 0.4, 0.76]), np.array([0.6, 0.6, 1.2]))
    chair = (np.array([1.1, 0.2, 0.0]), np.array([1.5, 0.6, 0.9]))
    far = (np.array([5, 5, 0.0]), np.array([6, 6, 1.0]))
    assert object_object_relation(*lamp, *table) == ("on", "a above b")
    assert object_object_relation(*table, *lamp) == ("under", "a below b")
    rel, pos = object_object_relation(*chair, *table)
    assert rel == "next to" and pos == "b to the west of a"
    assert object_object_relation(*table, np.array([1.5, 0, 0]), np.array([2, 1, 1]))[0] == "near"
    assert object_object_relation(*table, *far) is None


def test_captions() -> None:
    assert article("oven") == "an oven" and article("sink") == "a sink"
    assert join_words(["a", "b", "c"]) == "a, b and c"
    text = region_caption(
        "kitchen",
        (1, 9),
        np.array([0, 0]),
        np.array([10, 10]),
        ["stove", "sink", "fridge", "chair"],
    )
    assert (
        text
        == "A kitchen at the northwest of the apartment. Main objects include a stove, a sink and a fridge."
    )
    assert (
        region_caption("hallway", (5, 5), np.array([0, 0]), np.array([10, 10]))
        == "A hallway in the center of the apartment."
    )
