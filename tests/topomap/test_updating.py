"""Updating: a map from the first half of a scan learns the objects of the second half."""

from __future__ import annotations

import numpy as np
import pytest

from topofield.evaluation.topomap import LayoutOracle, evaluate_topomap, instance_visibility
from topofield.perception import get_detector
from topofield.topomap import MapConfig, MapUpdater, TopoMap, UpdateConfig
from topofield.topomap.relations import box_iou


@pytest.fixture(scope="module")
def halves(apartment, prior):
    scan = apartment.scan
    n = len(scan)
    first, second = list(range(n // 2)), list(range(n // 2, n))
    tm = apartment.oracle_map(prior, frame_indices=first)
    return tm.to_json(), first, second, LayoutOracle(apartment.gt.regions)


def updater_for(tm: TopoMap, apartment, oracle, prior, **config) -> MapUpdater:
    detector = get_detector("annotations", min_score=0.6)
    return MapUpdater(
        tm,
        oracle,
        detector,
        UpdateConfig(**config),
        prior,
        instance_table=apartment.scan.instance_table,
        depth_range=apartment.scan.depth_range,
    )


def test_objects_of_the_second_half_appear(halves, apartment, prior) -> None:
    text, first, second, oracle = halves
    tm = TopoMap.from_json(text)
    before = evaluate_topomap(
        tm, apartment.gt, visibility=instance_visibility(apartment.scan, 50, first)
    )
    seen_first = instance_visibility(apartment.scan, 50, first)
    seen_second = instance_visibility(apartment.scan, 50, second)
    new_objects = [
        i
        for i in apartment.gt.instances
        if seen_first.get(i.id, 0) == 0 and seen_second.get(i.id, 0) >= 4
    ]
    assert new_objects, "the camera tour shows some objects only in the second half"
    n_objects = len(tm.objects())
    up = updater_for(tm, apartment, oracle, prior, revalidate_every=10_000)
    report = up.add_frames(apartment.scan.frames(second))
    assert report.frames == len(second) and report.new_vertices
    assert report.revision == tm.meta.revision == 1 and report.changed
    assert tm.meta.frames_seen == len(first) + len(second)
    assert len(tm.objects()) == n_objects + len(report.new_vertices)
    # the new objects are there, in their rooms, and nothing was duplicated
    after = evaluate_topomap(tm, apartment.gt, scan=apartment.scan)
    found = {
        f.split()[1] for f in after["failures"] if f.startswith("object ") and "not found" in f
    }
    missing = [i for i in new_objects if str(i.id) in found]
    assert len(missing) <= 0.1 * len(new_objects), missing
    # every object the paper's rules admit is there: seen in 3+ frames of the first half, or
    # in 4+ frames of the second
    admitted = {
        i.id
        for i in apartment.gt.instances
        if seen_first.get(i.id, 0) >= 3 or seen_second.get(i.id, 0) >= 4
    }
    missed = [i for i in admitted if str(i) in found]
    assert len(missed) <= 0.05 * len(admitted), missed
    assert before["object_recall"] >= 0.9
    assert after["object_region_edge_accuracy"] >= 0.95
    assert len(tm.objects()) <= len(apartment.gt.instances)
    for vid in report.new_vertices:
        v = tm.vertex(vid)
        assert v.observations >= 4 and v.regions and tm.region_of_object(vid) is not None
        assert v.caption.startswith(("A ", "An "))
    assert report.observed_vertices  # objects seen in both halves count up instead
    TopoMap.from_json(tm.to_json())  # still a valid document


def test_candidates_are_tracked_across_calls(halves, apartment, prior) -> None:
    text, _first, second, oracle = halves
    tm = TopoMap.from_json(text)
    up = updater_for(tm, apartment, oracle, prior, revalidate_every=10_000)
    new_total = 0
    for k in range(0, len(second), 2):  # two frames per call: no call alone sees 4 frames
        new_total += len(up.add_frames(apartment.scan.frames(second[k : k + 2])).new_vertices)
    assert new_total > 0


def test_edges_are_validated_again_every_n_frames(halves, apartment, prior) -> None:
    text, _first, second, oracle = halves
    tm = TopoMap.from_json(text)
    up = updater_for(tm, apartment, oracle, prior, revalidate_every=10)
    r1 = up.add_frames(apartment.scan.frames(second[:6]))
    assert not r1.revalidated
    r2 = up.add_frames(apartment.scan.frames(second[6:12]))
    assert r2.revalidated
    assert all(e.validation.source == "prior" for e in tm.edges_of_type("object_region"))


def test_region_grows_into_unclaimed_space_only(topomap: TopoMap, apartment, prior) -> None:
    gt = apartment.gt
    oracle = LayoutOracle(gt.regions)
    region = max(topomap.regions(), key=lambda r: r.bbox_extent[0] * r.bbox_extent[1])
    lo, hi = region.bbox_min.copy(), region.bbox_max.copy()
    cut = hi.copy()
    cut[0] = lo[0] + 0.6 * (hi[0] - lo[0])  # forget the east 40% of the room
    region.set_box(lo, cut)
    up = updater_for(topomap, apartment, oracle, prior, revalidate_every=10_000)
    report = up.add_frames(apartment.scan)
    assert region.id in report.grown_regions
    step = topomap.vertex(region.id).bbox_max[0] - cut[0]
    assert 0.5 < step <= up.config.max_region_growth + 1e-6  # at most 1 m per update
    up.add_frames(apartment.scan)  # more frames: more growth
    grown = topomap.vertex(region.id)
    match = next(r for r in gt.regions if r.label == region.class_name)
    assert box_iou(*match.bounds, grown.bbox_min[:2], grown.bbox_max[:2]) >= 0.8
    # no region grew into another one's room
    for r in topomap.regions():
        g = next(x for x in gt.regions if x.label == r.class_name)
        glo, ghi = g.bounds
        assert np.all(r.bbox_min[:2] >= glo - 0.25) and np.all(r.bbox_max[:2] <= ghi + 0.25), (
            r.class_name
        )


def test_plain_map_config_is_accepted(topomap: TopoMap, apartment, prior) -> None:
    up = MapUpdater(
        topomap,
        LayoutOracle(apartment.gt.regions),
        get_detector("annotations"),
        MapConfig(min_observations=5),
        prior,
    )
    assert isinstance(up.config, UpdateConfig) and up.config.min_observations == 5
