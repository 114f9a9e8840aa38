"""Region and entrance vertices on hand-built two-room worlds (no scan needed)."""

from __future__ import annotations

import numpy as np
import pytest

from topofield.evaluation.topomap import LayoutOracle, NoisyOracle
from topofield.topomap import MapConfig, TopoMap, oracle_labels
from topofield.topomap.entrances import add_entrance_vertices, find_entrances
from topofield.topomap.free_space import label_free_space
from topofield.topomap.regions import add_region_vertices, find_region_pieces, grow_regions
from topofield.topomap.relations import box_iou

from .conftest import toy_world


def regions_and_entrances(layout, occ, oracle=None, config=None):
    config = config or MapConfig()
    oracle = oracle or LayoutOracle(layout)
    tm = TopoMap()
    labels = label_free_space(occ, oracle, 0.0, config)
    add_region_vertices(tm, labels, find_region_pieces(labels, config), 0.0, 2.6, config)
    add_entrance_vertices(tm, find_entrances(labels, config), 0.0, config)
    return tm, labels


def test_oracle_labels_margin() -> None:
    class Flat:
        def __init__(self) -> None:
            self.region_labels = ["a", "b"]

        def region_scores(self, p):
            out = np.zeros((len(p), 2), np.float32)
            out[p[:, 0] > 0, 1] = 1.0
            return out

    pts = np.array([[-1.0, 0, 0], [1.0, 0, 0]])
    assert oracle_labels(Flat(), pts).tolist() == [-1, 1]


def test_two_rooms_and_a_door() -> None:
    layout, occ = toy_world()
    tm, _ = regions_and_entrances(layout, occ)
    regions = {v.class_name: v for v in tm.regions()}
    assert set(regions) == {"kitchen", "hallway"}
    for r in layout:
        v = regions[r.label]
        assert box_iou(*r.bounds, v.bbox_min[:2], v.bbox_max[:2]) > 0.9
        assert v.bbox_min[2] == 0.0 and v.bbox_max[2] == pytest.approx(2.6)
    (door,) = tm.entrances()
    assert sorted(door.regions) == sorted(v.id for v in regions.values())
    assert np.allclose(door.bbox_center[:2], (4.0, 1.5), atol=0.15)
    assert door.bbox_extent[2] == pytest.approx(MapConfig().entrance_height)
    assert door.caption == "Entrance connecting kitchen and hallway."


def test_no_door_no_entrance() -> None:
    layout, occ = toy_world(door=False)
    tm, _ = regions_and_entrances(layout, occ)
    assert len(tm.regions()) == 2 and tm.entrances() == []


def test_same_label_rooms_split_by_walls() -> None:
    layout, occ = toy_world(door=False, same_label=True)
    tm, _ = regions_and_entrances(layout, occ)
    boxes = sorted((v.bbox_min[0], v.class_name) for v in tm.regions())
    assert [b[1] for b in boxes] == ["bedroom", "bedroom"]
    assert boxes[0][0] < 1.0 < 4.0 < boxes[1][0]


def test_paper_grid_spacing_still_works() -> None:
    layout, occ = toy_world()
    tm, _ = regions_and_entrances(
        layout, occ, config=MapConfig(region_resolution=0.5, label_smoothing=0.0)
    )
    assert len(tm.regions()) == 2
    for r, v in zip(layout, sorted(tm.regions(), key=lambda v: v.bbox_center[0]), strict=True):
        assert box_iou(*r.bounds, v.bbox_min[:2], v.bbox_max[:2]) > 0.7


def test_wrong_labels_in_the_middle_of_a_room_make_no_entrance() -> None:
    layout, occ = toy_world()
    base = LayoutOracle(layout)

    class Patchy:
        region_labels = base.region_labels

        def region_scores(self, p):
            out = base.region_scores(p)
            # a 0.6 m patch of "hallway" in the middle of the kitchen, and a 0.3 m one
            patch = (np.abs(p[:, 0] - 2.0) < 0.3) & (np.abs(p[:, 1] - 1.5) < 0.3)
            patch |= (np.abs(p[:, 0] - 1.0) < 0.15) & (np.abs(p[:, 1] - 0.8) < 0.15)
            out[patch] = [0.0, 1.0]
            return out

    tm, labels = regions_and_entrances(layout, occ, Patchy())
    assert len(tm.regions()) == 2
    assert len(tm.entrances()) == 1
    # the patch is absorbed by the kitchen
    k = next(v for v in tm.regions() if v.class_name == "kitchen")
    assert labels.vertex_at(np.array([[2.0, 1.5]]))[0] == k.id


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_field_keeps_the_layout(seed: int) -> None:
    layout, occ = toy_world()
    tm, _ = regions_and_entrances(layout, occ, NoisyOracle(layout, seed=seed))
    assert sorted(v.class_name for v in tm.regions()) == ["hallway", "kitchen"]
    (door,) = tm.entrances()
    assert np.allclose(door.bbox_center[:2], (4.0, 1.5), atol=0.4)


def test_grow_regions_fills_gaps_through_free_space_only() -> None:
    free = np.ones((5, 9), dtype=bool)
    free[:, 4] = False  # a wall
    seeds = np.full((5, 9), -1)
    seeds[2, 0] = 1
    seeds[2, 8] = 2
    out = grow_regions(seeds, free)
    assert (out[:, :4] == 1).all() and (out[:, 5:] == 2).all() and (out[:, 4] == -1).all()
