"""Acceptance on synthetic apartments (4, 5 and 6 rooms), with a perfect field and with a
noisy one (labels bleed across walls and doors near every boundary).

Bars with the ground-truth oracle: one region vertex per room with box IoU >= 0.7 each and
>= 0.9 on average (above the noisy oracle's bar; measured 0.950-0.967 on a-c), entrances
for >= 90% of the doors and no spurious ones, object recall >= 0.9 (objects in 3+ frames),
object-region edges right for >= 0.95 of the objects, every room reachable from every room
with a path at most 1.2x the shortest one on the occupancy grid.

Noisy oracle (30% of the 0.25 m cells within 0.4 m of a boundary take the label across it, 2%
elsewhere a random one): region IoU >= 0.6 each and >= 0.85 on average, entrance recall and
precision >= 0.9, object recall >= 0.9, object-region edges >= 0.9, planning >= 0.9 of the
pairs within 1.2x.
"""

from __future__ import annotations

import pytest

from topofield.evaluation.topomap import LayoutOracle, NoisyOracle, evaluate_topomap, match_regions
from topofield.topomap import MapConfig, Planner, build_topomap

BARS = {
    "gt": dict(
        iou_each=0.7,
        iou_mean=0.9,  # a perfect field must beat the noisy one's 0.85 on average
        ent_recall=0.9,
        ent_precision=1.0,
        objects=0.9,
        edges=0.95,
        plans=1.0,
    ),
    "noisy": dict(
        iou_each=0.6,
        iou_mean=0.85,
        ent_recall=0.9,
        ent_precision=0.9,
        objects=0.9,
        edges=0.9,
        plans=0.9,
    ),
}


@pytest.mark.parametrize("oracle_kind", ["gt", "noisy"])
@pytest.mark.parametrize("name", ["a", "b", "c"])
def test_acceptance(apartments, prior, text_encoder, name: str, oracle_kind: str) -> None:
    apt = apartments[name]
    gt = apt.gt
    oracle = (
        LayoutOracle(gt.regions)
        if oracle_kind == "gt"
        else NoisyOracle(gt.regions, seed=ord(name), confuse="across")
    )
    tm = build_topomap(apt.scan, oracle, apt.occupancy, validator=prior, config=MapConfig())
    m = evaluate_topomap(
        tm, gt, lambda t: Planner(t, apt.occupancy, oracle, text_encoder), scan=apt.scan
    )
    bars = BARS[oracle_kind]
    why = "\n".join(m["failures"])
    assert len(tm.regions()) == len(gt.regions), why
    _, ious = match_regions(tm, gt.regions)
    assert min(ious.values()) >= bars["iou_each"], why
    assert m["region_iou_min"] == min(ious.values())
    assert m["region_iou_mean"] >= bars["iou_mean"], why
    assert m["entrance_recall"] >= bars["ent_recall"], why
    assert m["entrance_precision"] >= bars["ent_precision"], why
    assert m["counts"]["gt_objects_visible"] >= 10
    assert m["object_recall"] >= bars["objects"], why
    assert m["object_region_edge_accuracy"] >= bars["edges"], why
    assert m["counts"]["plan_pairs"] == len(gt.regions) * (len(gt.regions) - 1) // 2
    assert m["plan_success_rate"] >= bars["plans"], why
    assert m["plan_length_ratio_max"] <= 1.2, why
