"""Rooms proposed in a building (issue 27): each storey on its own, bounded to its height band,
and the proposal measured against the drawn rooms storey by storey."""

from __future__ import annotations

import pytest

from tests.scenes import building_scan
from topofield.evaluation.rooms import evaluate_layout, layout_iou
from topofield.floors import find_floors
from topofield.rooms.segment import propose_layout
from topofield.scan import GroundTruth, open_scan
from topofield.scan.regions import Region, RegionLayout

SQUARE = [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0)]


def test_each_storey_gets_its_own_rooms_in_its_height_band(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    path = building_scan(tmp_path_factory)
    scan = open_scan(path)
    floors = find_floors(scan)
    truth = GroundTruth.load(path).regions
    assert truth is not None and len(floors.floors) == 2
    seg = propose_layout(scan)
    by_storey = [
        [r for r in seg.layout if (r.z_min, r.z_max) == (f.z_min, f.z_max)] for f in floors.floors
    ]
    # every proposed room is bounded to one storey's band, and both storeys have rooms
    assert sum(len(rooms) for rooms in by_storey) == len(seg.layout)
    assert all(by_storey)
    assert seg.layout.ids == list(range(len(seg.layout)))
    assert [r.label for r in seg.layout] == [f"room {i + 1}" for i in range(len(seg.layout))]
    # the doors join rooms of one storey
    storey_of = {r.id: k for k, rooms in enumerate(by_storey) for r in rooms}
    assert seg.doors and all(storey_of[a] == storey_of[b] for a, b, _ in seg.doors)
    # against the drawn rooms, storey by storey: every room found
    ev = evaluate_layout(seg.layout, truth)
    assert ev["matched"] == ev["rooms_true"] == len(truth), ev
    assert ev["extra"] == 0 and ev["mean_iou"] >= 0.9, ev  # the flight parts no hallway
    for pair in ev["pairs"]:  # a room matched to a room of its own storey
        t, p = truth[pair["true"]], seg.layout[pair["proposed"]]
        assert t.z_min is not None and t.z_max is not None and p.z_min is not None
        assert p.z_min < (t.z_min + t.z_max) / 2 < p.z_max


def test_rooms_stacked_on_two_storeys_are_told_apart_by_height() -> None:
    """Two storeys of the same plan: each true room matches the proposed room of its own storey
    (IoU 1), the other storey's (IoU 0 although it lies in the same x-y); layouts without
    heights compare on one plane as before."""
    truth = RegionLayout(
        [Region(0, "kitchen", SQUARE, 0.0, 2.8), Region(1, "office", SQUARE, 2.8, 5.6)]
    )
    proposed = RegionLayout(
        [Region(0, "room 1", SQUARE, 2.9, 5.5), Region(1, "room 2", SQUARE, -0.2, 2.8)]
    )
    iou, tid, pid = layout_iou(proposed, truth)
    assert (tid, pid) == ([0, 1], [0, 1])
    assert iou.tolist() == [[0.0, 1.0], [1.0, 0.0]]
    flat = RegionLayout([Region(0, "room 1", SQUARE), Region(1, "room 2", SQUARE)])
    iou, _, _ = layout_iou(flat, RegionLayout([Region(0, "kitchen", SQUARE)]))
    assert iou.tolist() == [[1.0, 0.0]]  # one plane: the first region wins the raster
