"""Entrances move into the doorway the two rooms' polygons share (issue 25): a door seen only
briefly comes out where the field's labels meet, up to metres from the door."""

from __future__ import annotations

import numpy as np

from topofield.scan.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from topofield.scan.regions import RegionLayout
from topofield.topomap.config import MapConfig
from topofield.topomap.entrances import EntranceCandidate, doorway_entrances
from topofield.topomap.schema import TopoMap, Vertex

RES = 0.05


def two_rooms(door_y: tuple[float, float]) -> tuple[RegionLayout, OccupancyGrid, np.ndarray]:
    """Kitchen x 0-4 m and hallway x 4-8 m (y 0-4 m), one wall at x = 4 m (0.1 m thick) with
    a door over ``door_y``; the outer walls around."""
    layout = RegionLayout.from_boxes([("kitchen", 0, 0, 4, 4), ("hallway", 4, 0, 8, 4)])
    h, w = int(4.2 / RES), int(8.2 / RES)
    cells = np.full((h, w), FREE, np.uint8)
    origin = (-0.1, -0.1)
    x = origin[0] + (np.arange(w) + 0.5) * RES
    y = origin[1] + (np.arange(h) + 0.5) * RES
    gx, gy = np.meshgrid(x, y)
    wall = (np.abs(gx - 4.0) < 0.05) & ~((gy > door_y[0]) & (gy < door_y[1]))
    wall |= (gx < 0.05) | (gx > 7.95) | (gy < 0.05) | (gy > 3.95)
    cells[wall] = OCCUPIED
    cells[(gx > 6.5) & (gy > 3.0) & ~wall] = UNKNOWN  # a corner never seen
    return layout, OccupancyGrid(cells, RES, origin), wall


def region_map() -> TopoMap:
    tm = TopoMap({"region_labels": ["kitchen", "hallway"]})
    for i, (label, cx) in enumerate((("kitchen", 2.0), ("hallway", 6.0))):
        tm.add_vertex(
            Vertex(
                id=i,
                node_type="region",
                class_name=label,
                bbox_center=(cx, 2.0, 1.3),
                bbox_extent=(3.8, 3.8, 2.6),
            )
        )
    return tm


def test_an_entrance_where_the_labels_met_moves_into_the_doorway() -> None:
    layout, occ, walls = two_rooms((2.6, 3.5))
    far = EntranceCandidate((0, 1), np.array([3.9, 0.6]), np.array([4.3, 1.4]), crossings=3)
    out, moved = doorway_entrances([far], region_map(), layout, occ, walls, MapConfig())
    assert moved == 1 and len(out) == 1
    c = out[0]
    mid = (c.lo + c.hi) / 2
    assert abs(mid[0] - 4.0) < 0.1 and 2.6 <= mid[1] <= 3.5  # in the gap of the wall
    assert c.lo[1] >= 2.6 - RES and c.hi[1] <= 3.5 + RES  # as wide as the door
    assert c.regions == (0, 1) and c.crossings == 3


def test_two_entrances_of_one_door_are_one_and_no_gap_keeps_them() -> None:
    layout, occ, walls = two_rooms((1.0, 1.9))
    a = EntranceCandidate((0, 1), np.array([3.9, 1.1]), np.array([4.1, 1.8]), crossings=2)
    b = EntranceCandidate((0, 1), np.array([3.9, 2.6]), np.array([4.1, 3.2]), crossings=1)
    out, _ = doorway_entrances([a, b], region_map(), layout, occ, walls, MapConfig())
    assert len(out) == 1 and 1.0 <= ((out[0].lo + out[0].hi) / 2)[1] <= 1.9
    # a wall without a door: the entrance stays where it was found
    closed, occ2, walls2 = two_rooms((5.0, 5.0))
    kept, moved = doorway_entrances([a], region_map(), closed, occ2, walls2, MapConfig())
    assert moved == 0 and kept == [a]


def test_a_doorway_no_entrance_came_near_gets_one_but_not_inside_one_room() -> None:
    layout, occ, walls = two_rooms((2.6, 3.5))
    out, added = doorway_entrances([], region_map(), layout, occ, walls, MapConfig())
    assert added == 1 and len(out) == 1 and out[0].regions == (0, 1)
    assert 2.6 <= ((out[0].lo + out[0].hi) / 2)[1] <= 3.5
    # two region vertices in one room (pieces of one polygon): no doorway between them
    one = TopoMap({"region_labels": ["kitchen"]})
    for i, cx in enumerate((1.0, 3.0)):
        one.add_vertex(
            Vertex(
                id=i,
                node_type="region",
                class_name="kitchen",
                bbox_center=(cx, 2.0, 1.3),
                bbox_extent=(1.8, 3.8, 2.6),
            )
        )
    cand = EntranceCandidate((0, 1), np.array([1.9, 1.0]), np.array([2.1, 2.0]), crossings=2)
    kept, moved = doorway_entrances([cand], one, layout, occ, walls, MapConfig())
    assert moved == 0 and kept == [cand]
