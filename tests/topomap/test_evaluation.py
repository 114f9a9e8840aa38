"""The map metrics and the ground-truth oracles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from topofield.evaluation.topomap import (
    MAP_METRICS,
    LayoutOracle,
    NoisyOracle,
    evaluate_topomap,
    grid_distances,
    instance_visibility,
    match_regions,
)
from topofield.topomap import TopoMap, oracle_labels

from .conftest import toy_world


def test_oracles() -> None:
    layout, _ = toy_world()
    pts = np.array([[1.0, 1.0, 1.0], [6.0, 2.0, 1.0], [20.0, 0.0, 1.0]])
    scores = LayoutOracle(layout).region_scores(pts)
    assert scores.tolist() == [[1, 0], [0, 1], [0, 0]]
    assert oracle_labels(LayoutOracle(layout), pts).tolist() == [0, 1, -1]
    rng = np.random.default_rng(0)
    grid = np.column_stack([rng.uniform(0, 8, 20000), rng.uniform(0, 3, 20000), np.ones(20000)])
    truth = layout.label_index_of(grid[:, :2])
    for confuse in ("random", "across"):
        noisy = NoisyOracle(layout, seed=3, confuse=confuse)
        a, b = noisy.region_scores(grid), noisy.region_scores(grid)
        assert np.array_equal(a, b)  # deterministic, like a field
        wrong = np.argmax(a, axis=1) != truth
        assert 0.05 < wrong.mean() < 0.3
        # the mistakes sit near the boundaries (walls at x = 0, 4, 8, y = 0, 3)
        d = np.minimum.reduce(
            [grid[:, 0], np.abs(grid[:, 0] - 4), 8 - grid[:, 0], grid[:, 1], 3 - grid[:, 1]]
        )
        assert np.median(d[wrong]) < 0.4
    with pytest.raises(ValueError, match="confuse must be 'random' or 'across'"):
        NoisyOracle(layout, confuse="sideways")


def test_grid_distances() -> None:
    free = np.ones((5, 5), dtype=bool)
    free[1:4, 2] = False
    d = grid_distances(free, (2, 0), 0.5)
    assert d[2, 0] == 0 and d[2, 1] == 0.5
    # around the wall, without cutting its corners: 2 diagonal and 4 straight steps
    assert d[2, 4] == pytest.approx(0.5 * (4 + 2 * math.sqrt(2)))
    assert np.isinf(grid_distances(np.array([[True, False, True]]), (0, 0), 1.0)[0, 2])


def test_perfect_map_scores_perfectly(topomap: TopoMap, apartment) -> None:
    m = evaluate_topomap(topomap, apartment.gt, scan=apartment.scan)
    assert set(MAP_METRICS) <= set(m)
    assert math.isnan(m["plan_success_rate"])  # no planner given
    assert m["entrance_recall"] == m["entrance_precision"] == 1.0
    assert m["object_recall"] >= 0.9 and m["object_region_edge_accuracy"] == 1.0
    assert m["counts"]["gt_regions"] == m["counts"]["region_vertices"]


def test_metrics_notice_damage(topomap: TopoMap, apartment) -> None:
    ent = topomap.entrances()[0]
    topomap.remove_vertex(ent.id)
    obj = topomap.objects()[0]
    topomap.remove_vertex(obj.id)
    region = topomap.regions()[0]
    lo, hi = region.bbox_min, region.bbox_max
    region.set_box(lo, lo + 0.5 * (hi - lo))
    vis = instance_visibility(apartment.scan, 50)
    m = evaluate_topomap(topomap, apartment.gt, visibility=vis)
    n_doors = len(apartment.gt.entrances)
    assert m["entrance_recall"] == pytest.approx((n_doors - 1) / n_doors)
    assert m["object_recall"] < 1.0
    _, ious = match_regions(topomap, apartment.gt.regions)
    assert min(ious.values()) < 0.4 and m["region_iou_mean"] < 0.95
    assert any("not found" in f for f in m["failures"])


def test_visibility_counts(apartment) -> None:
    vis = instance_visibility(apartment.scan, 50)
    assert vis and all(v >= 1 for v in vis.values())
    fewer = instance_visibility(apartment.scan, 50, range(0, len(apartment.scan), 2))
    assert all(fewer.get(k, 0) <= v for k, v in vis.items())
