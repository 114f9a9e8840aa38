"""Issue 17, second round, on hand-built worlds: what is a wall (furniture edges are not), an
L-shaped room's arm is part of the room (a room behind a door is not), boxes grow past free
floor no vertex holds, and the planner finds passages its coarse grid closes and starts from
floor the scan never saw."""

from __future__ import annotations

import numpy as np
import pytest

from topofield.errors import PlanningError
from topofield.evaluation.topomap import LayoutOracle
from topofield.scan.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from topofield.scan.regions import RegionLayout
from topofield.topomap import MapConfig, Planner, PlannerConfig
from topofield.topomap.free_space import label_free_space
from topofield.topomap.region_boxes import extend_region_boxes
from topofield.topomap.walls import wall_cells

from .conftest import toy_world
from .test_hard_maps import build, with_unknown


def paint(occ: OccupancyGrid, x0: float, x1: float, y0: float, y1: float, value: int):
    """``occ`` with the cells whose centres lie in the box set to ``value``."""
    cells = occ.cells.copy()
    ys, xs = np.mgrid[0 : occ.shape[0], 0 : occ.shape[1]]
    x = occ.origin[0] + (xs + 0.5) * occ.resolution
    y = occ.origin[1] + (ys + 0.5) * occ.resolution
    cells[(x > x0) & (x < x1) & (y > y0) & (y < y1)] = value
    return OccupancyGrid(cells, occ.resolution, occ.origin)


def wall_at(labels, walls: np.ndarray, x: float, y: float) -> bool:
    c = labels.cell_of(np.array([[x, y]]))[0]
    return bool(walls[c[1], c[0]])


def test_stray_wall_pieces_are_furniture_and_jambs_are_walls() -> None:
    """In the kitchen (x 0-4): a 0.6 m occupied strip in the open (a bed's foot its mask left
    out) and a fat blob (a nightstand) are no walls. In the hallway (x 4-8) a 0.5 m piece on
    the line y = 1.5, 0.9 m across a gap from a wall that runs from the shared wall, is a
    jamb: a wall; without that wall it is a stray piece too."""
    _, occ = toy_world()
    occ = paint(occ, 1.7, 2.3, 2.0, 2.1, OCCUPIED)  # foot strip, nothing on its line
    occ = paint(occ, 1.8, 2.2, 0.8, 1.2, OCCUPIED)  # a 0.4 m blob
    jamb = paint(occ, 5.4, 5.9, 1.45, 1.55, OCCUPIED)
    occ = paint(jamb, 4.0, 4.5, 1.45, 1.55, OCCUPIED)  # the wall across the 0.9 m gap
    labels = label_free_space(occ, LayoutOracle(toy_world()[0]), 0.0, MapConfig())
    _, walls = wall_cells(occ, labels, [])
    assert not wall_at(labels, walls, 2.0, 2.05)
    assert not wall_at(labels, walls, 2.0, 1.0)
    assert wall_at(labels, walls, 5.6, 1.5) and wall_at(labels, walls, 4.3, 1.5)
    assert wall_at(labels, walls, 4.0, 0.5)  # the long shared wall stays
    _, walls = wall_cells(jamb, labels, [])
    assert not wall_at(labels, walls, 5.6, 1.5)
    # the strip touching the room's wall is part of the wall network
    _, walls = wall_cells(paint(occ, 1.7, 2.3, 2.9, 3.0, OCCUPIED), labels, [])
    assert wall_at(labels, walls, 2.0, 2.95)
    # with the rules off (the old behaviour) the strip and the blob were walls
    _, old = wall_cells(occ, labels, [], min_wall_cells=0, min_wall_length=0.0)
    assert wall_at(labels, old, 2.0, 2.05) and wall_at(labels, old, 2.0, 1.0)


def test_a_piece_beside_one_object_box_is_its_side() -> None:
    """A 1.4 m strip just outside a bed's box (the foot its box left out) is the bed's, a wall
    strip that runs on beyond the box is a wall; points of the object mark its cells too."""
    _, occ = toy_world()
    occ = paint(occ, 5.0, 6.4, 1.75, 1.85, OCCUPIED)  # beyond the box's side at y 1.95
    bed = (np.array([5.0, 1.95, 0.0]), np.array([6.4, 2.9, 0.6]))
    labels = label_free_space(occ, LayoutOracle(toy_world()[0]), 0.0, MapConfig())
    _, walls = wall_cells(occ, labels, [])
    assert wall_at(labels, walls, 5.7, 1.8)  # 1.4 m long: no stray piece
    _, walls = wall_cells(occ, labels, [bed])
    assert not wall_at(labels, walls, 5.7, 1.8)
    _, walls = wall_cells(occ, labels, [], face_boxes=[bed])  # seen from above only
    assert not wall_at(labels, walls, 5.7, 1.8)
    _, walls = wall_cells(occ, labels, [bed], face_margin=0.0)
    assert wall_at(labels, walls, 5.7, 1.8)
    longer = paint(occ, 4.1, 7.9, 1.75, 1.85, OCCUPIED)  # runs on to x 4.1 - 7.9
    _, walls = wall_cells(longer, labels, [bed])
    assert wall_at(labels, walls, 7.5, 1.8) and wall_at(labels, walls, 5.7, 1.8)
    # a sofa's end seen from the side, outside its robust box: its points cover it
    side = np.column_stack([np.linspace(6.0, 6.4, 20), np.full(20, 1.8)])
    _, walls = wall_cells(occ, labels, [], object_points=[side])
    assert not wall_at(labels, walls, 6.2, 1.8)


def l_world(arm: bool) -> tuple[RegionLayout, OccupancyGrid]:
    """A 5 x 4 m living room (x 0-5, y 0-4). ``arm``: an arm x 5-7, y 0-2.2 of the same room
    joins it where a 0.6 m wall stub (x 5, y 1.6-2.2) narrows the opening to 1.6 m; else a
    3 x 3 m second living room (x 5-8, y 0-3) behind a 1.5 m double door (y 0.75-2.25)."""
    res = 0.05
    origin = (-0.25, -0.25)
    w, h = int(8.5 / res), int(4.5 / res)
    ys, xs = np.mgrid[0:h, 0:w]
    x = origin[0] + (xs + 0.5) * res
    y = origin[1] + (ys + 0.5) * res
    inside = (x > 0) & (x < 5) & (y > 0) & (y < 4)
    if arm:
        inside |= (x > 5) & (x < 7) & (y > 0) & (y < 2.2)
        inside &= ~((np.abs(x - 5) < 0.05) & (y > 1.6) & (y < 2.2))
        boxes = [("living room", 0, 0, 5, 4), ("living room", 5, 0, 7, 2.2)]
    else:
        inside |= (x > 5) & (x < 8) & (y > 0) & (y < 3)
        inside &= ~((np.abs(x - 5) < 0.05) & ~((y > 0.75) & (y < 2.25)))
        boxes = [("living room", 0, 0, 5, 4), ("living room", 5, 0, 8, 3)]
    room = ndimage_dilate(inside)
    cells = np.full((h, w), UNKNOWN, dtype=np.uint8)
    cells[room] = OCCUPIED
    cells[inside] = FREE
    return RegionLayout.from_boxes(boxes), OccupancyGrid(cells, res, origin)


def ndimage_dilate(mask: np.ndarray) -> np.ndarray:
    from scipy import ndimage

    return ndimage.binary_dilation(mask, iterations=2)


def test_an_l_shaped_rooms_arm_is_the_room_and_a_room_behind_a_door_is_not() -> None:
    layout, occ = l_world(arm=True)
    tm, _, _ = build(layout, occ)
    assert [v.class_name for v in tm.regions()] == ["living room"]
    (room,) = tm.regions()
    assert room.bbox_max[0] > 6.8 and room.bbox_max[1] > 3.8
    # the arm rule off: the arm, cut off at the stub, is a room of its own
    tm, _, _ = build(layout, occ, config=MapConfig(same_room_arm=0.0))
    assert len(tm.regions()) == 2
    layout, occ = l_world(arm=False)
    tm, _, _ = build(layout, occ)
    assert [v.class_name for v in tm.regions()] == ["living room", "living room"]
    assert len(tm.entrances()) == 1


def test_free_floor_no_vertex_holds_does_not_stop_a_box() -> None:
    """A small free patch seen beyond unseen floor (x 7.3-7.5, too small to be a region) is
    no other room's floor: the hallway's box still grows to its far wall."""
    layout, occ = toy_world()
    occ = with_unknown(occ, 6.6, 7.96)
    occ = paint(occ, 7.3, 7.5, 1.3, 1.5, FREE)
    tm, labels, _ = build(layout, occ)
    hall = next(v for v in tm.regions() if v.class_name == "hallway")
    assert hall.bbox_max[0] < 6.7
    c = labels.cell_of(np.array([[7.4, 1.4]]))[0]
    assert labels.free[c[1], c[0]] and labels.vertex_of_cell[c[1], c[0]] < 0
    _, walls = wall_cells(occ, labels, [])
    extend_region_boxes(tm, labels, walls, MapConfig())
    assert 7.85 <= hall.bbox_max[0] <= 8.0, hall.bbox_max


def test_a_passage_the_coarse_grid_closes_is_planned_on_the_fine_one(text_encoder) -> None:
    """A 0.5 m door: a robot of radius 0.2 fits through on the 0.05 m occupancy grid, the
    0.1 m planning grid (a cell free only when all its fine cells are) closes it."""
    layout, occ = toy_world()
    tm, _, _ = build(layout, occ)  # the map of the 0.9 m door; the grid narrows it to 0.5 m
    occ = paint(occ, 3.9, 4.1, 1.0, 2.0, OCCUPIED)
    occ = paint(occ, 3.9, 4.1, 1.3, 1.8, FREE)
    kitchen = next(v for v in tm.regions() if v.class_name == "kitchen")
    planner = Planner(tm, occ, LayoutOracle(layout), text_encoder)
    c = planner._cell(np.array([4.0, 1.55]))
    assert not planner.free[c[0] - 3 : c[0] + 4, c[1]].any()  # closed on the coarse grid
    res = planner.plan((7.0, 1.5), kitchen.id)
    assert res.waypoints[-1].x < 4.0
    xy = np.array([(w.x, w.y) for w in res.waypoints])
    assert not np.any(occ.cells[tuple(occ.world_to_cell(xy)[:, ::-1].T)] == OCCUPIED)
    # a door 0.1 m narrower is shut on the fine grid too: the plan cannot end in the kitchen
    occ2 = paint(occ, 3.9, 4.1, 1.0, 2.0, OCCUPIED)
    occ2 = paint(occ2, 3.9, 4.1, 1.35, 1.75, FREE)
    try:
        shut = Planner(tm, occ2, LayoutOracle(layout), text_encoder).plan((7.0, 1.5), kitchen.id)
        assert shut.waypoints[-1].x > 4.0
    except PlanningError as exc:
        assert exc.reason == "unreachable"


def test_a_start_on_floor_never_seen_joins_the_free_space(text_encoder) -> None:
    """The robot stands at x 7.6 where the scan saw nothing (x 6.7-8, outside every box): it
    plans through the unseen cells to the seen floor; never through a wall, and with
    ``unknown_start`` 0 the start is refused."""
    layout, occ = toy_world()
    occ = with_unknown(occ, 6.7, 7.96)
    tm, _, _ = build(layout, occ)
    hall = next(v for v in tm.regions() if v.class_name == "hallway")
    kitchen = next(v for v in tm.regions() if v.class_name == "kitchen")
    assert hall.bbox_max[0] < 6.8
    planner = Planner(tm, occ, LayoutOracle(layout), text_encoder)
    res = planner.plan((7.6, 1.5), kitchen.id)
    assert res.start[0] > 7.3 and res.waypoints[-1].x < 4.0
    xy = np.array([(w.x, w.y) for w in res.waypoints])
    assert not np.any(occ.cells[tuple(occ.world_to_cell(xy)[:, ::-1].T)] == OCCUPIED)
    with pytest.raises(PlanningError, match=r"start \(7\.60, 1\.50\) is not in free space") as err:
        Planner(tm, occ, LayoutOracle(layout), text_encoder, PlannerConfig(unknown_start=0)).plan(
            (7.6, 1.5), kitchen.id
        )
    assert err.value.reason == "start_not_free"
    # beyond the reach of unseen floor (a start walled in on its own) it is refused as well
    walled = paint(occ, 7.2, 7.3, 0.0, 3.0, OCCUPIED)
    with pytest.raises(PlanningError, match=r"start \(7\.60, 1\.50\) is not in free space") as err:
        Planner(tm, walled, LayoutOracle(layout), text_encoder).plan((7.6, 1.5), kitchen.id)
    assert err.value.reason == "start_not_free"
