"""Issue 17: one region vertex per room (furniture and unobserved floor do not split a room,
walls and doors part two rooms of one type) and entrances from the camera's own path (never
through a wall), on hand-built worlds."""

from __future__ import annotations

import numpy as np
import pytest

from topofield.errors import PlanningError
from topofield.evaluation.topomap import LayoutOracle
from topofield.scan.occupancy import OCCUPIED, UNKNOWN, OccupancyGrid
from topofield.topomap import MapConfig, Planner, PlannerConfig, TopoMap
from topofield.topomap.edges import region_edges
from topofield.topomap.entrances import add_entrance_vertices, find_entrances, trajectory_entrances
from topofield.topomap.free_space import label_free_space
from topofield.topomap.pathfinding import grid_astar
from topofield.topomap.region_boxes import extend_region_boxes, label_hidden_cells
from topofield.topomap.regions import add_region_vertices, find_region_pieces
from topofield.topomap.relations import box_iou
from topofield.topomap.walls import wall_cells

from .conftest import toy_world

SOFA = (np.array([5.6, 0.05, 0.0]), np.array([6.5, 2.95, 0.9]))
"""A sofa from wall to wall across the hallway side of the toy world (x 5.6-6.5): it parts
the room's free floor in two."""


def build(layout, occ, objects=(), camera_xy=None, walls_known=True, config=None):
    """Region and entrance vertices as :func:`build_topomap` makes them."""
    config = config or MapConfig()
    oracle = LayoutOracle(layout)
    tm = TopoMap()
    labels = label_free_space(occ, oracle, 0.0, config)
    occ_walls, label_walls = wall_cells(occ, labels, list(objects))
    add_region_vertices(
        tm,
        labels,
        find_region_pieces(labels, config),
        0.0,
        2.6,
        config,
        walls=label_walls if walls_known else None,
    )
    cands = find_entrances(labels, config)
    refused = 0
    if camera_xy is not None:
        extra, refused = trajectory_entrances(
            labels, occ, occ_walls, np.asarray(camera_xy), cands, config
        )
        cands = cands + extra
    add_entrance_vertices(tm, cands, 0.0, config)
    for e in region_edges(tm):
        tm.add_edge(e)
    return tm, labels, refused


def with_sofa(occ: OccupancyGrid) -> OccupancyGrid:
    cells = occ.cells.copy()
    ys, xs = np.mgrid[0 : occ.shape[0], 0 : occ.shape[1]]
    xy = occ.cell_to_world(np.stack([xs.ravel(), ys.ravel()], axis=1)).reshape(*occ.shape, 2)
    lo, hi = SOFA
    inside = np.all((xy >= lo[:2]) & (xy <= hi[:2]), axis=2)
    cells[inside] = OCCUPIED
    return OccupancyGrid(cells, occ.resolution, occ.origin)


def test_a_sofa_across_the_room_leaves_one_region_vertex(text_encoder) -> None:
    layout, occ = toy_world()
    occ = with_sofa(occ)
    tm, labels, _ = build(layout, occ, objects=[SOFA])
    hall = [v for v in tm.regions() if v.class_name == "hallway"]
    assert len(hall) == 1, [(v.id, v.bbox_min, v.bbox_max) for v in hall]
    # the box covers both sides of the sofa
    assert box_iou(*layout[1].bounds, hall[0].bbox_min[:2], hall[0].bbox_max[:2]) > 0.9
    assert labels.vertex_at(np.array([[5.0, 1.5], [7.5, 1.5]])).tolist() == [hall[0].id] * 2
    assert len(tm.entrances()) == 1
    # planning into the hallway targets its reachable part (the door side of the sofa)
    planner = Planner(tm, occ, LayoutOracle(layout), text_encoder)
    res = planner.plan((2.0, 1.5), hall[0].id)
    end = np.array(res.goal_position[:2])
    assert 4.0 < end[0] < SOFA[0][0], end


def test_without_the_object_the_sofa_is_a_wall() -> None:
    """The same occupied cells with no object vertex on them part the floor like a wall."""
    layout, occ = toy_world()
    occ = with_sofa(occ)
    tm, _, _ = build(layout, occ, objects=[])
    assert [v.class_name for v in tm.regions()].count("hallway") == 2


def test_unobserved_floor_inside_a_room_does_not_split_it() -> None:
    layout, occ = toy_world()
    cells = occ.cells.copy()
    ys, xs = np.mgrid[0 : occ.shape[0], 0 : occ.shape[1]]
    x = occ.origin[0] + (xs + 0.5) * occ.resolution
    y = occ.origin[1] + (ys + 0.5) * occ.resolution
    band = (x > 5.8) & (x < 6.4) & (y > 0.05) & (y < 2.95)
    cells[band] = UNKNOWN
    tm, _, _ = build(layout, OccupancyGrid(cells, occ.resolution, occ.origin))
    assert [v.class_name for v in tm.regions()].count("hallway") == 1


def test_two_bedrooms_joined_by_a_door_stay_two() -> None:
    layout, occ = toy_world(door=True, same_label=True)
    tm, _, _ = build(layout, occ)
    rooms = sorted(tm.regions(), key=lambda v: v.bbox_center[0])
    assert [v.class_name for v in rooms] == ["bedroom", "bedroom"]
    assert rooms[0].bbox_max[0] < 4.3 and rooms[1].bbox_min[0] > 3.7
    (door,) = tm.entrances()
    assert sorted(door.regions) == sorted(v.id for v in rooms)
    # by label alone (the old rule) they merged into one vertex
    old, _, _ = build(layout, occ, walls_known=False)
    assert len(old.regions()) == 1


def with_unknown(occ: OccupancyGrid, x0: float, x1: float, y0: float = 0.05, y1: float = 2.95):
    """``occ`` with its free cells in x ``x0``-``x1``, y ``y0``-``y1`` never observed."""
    cells = occ.cells.copy()
    ys, xs = np.mgrid[0 : occ.shape[0], 0 : occ.shape[1]]
    x = occ.origin[0] + (xs + 0.5) * occ.resolution
    y = occ.origin[1] + (ys + 0.5) * occ.resolution
    band = (x > x0) & (x < x1) & (y > y0) & (y < y1) & (cells != OCCUPIED)
    cells[band] = UNKNOWN
    return OccupancyGrid(cells, occ.resolution, occ.origin)


def test_a_box_grows_to_the_wall_across_unseen_floor() -> None:
    """The hallway's floor along its far wall (x 7.0-8) and along its top wall (y 2.2-3) was
    never seen: its box grows to those walls, not beyond, and not into the kitchen."""
    layout, occ = toy_world()
    occ = with_unknown(with_unknown(occ, 7.0, 7.96), 4.05, 7.96, 2.2, 2.96)
    tm, labels, _ = build(layout, occ)
    hall = next(v for v in tm.regions() if v.class_name == "hallway")
    kitchen = next(v for v in tm.regions() if v.class_name == "kitchen")
    assert hall.bbox_max[0] < 7.1 and hall.bbox_max[1] < 2.3  # the seen floor only
    before = box_iou(*layout[1].bounds, hall.bbox_min[:2], hall.bbox_max[:2])
    k_before = (kitchen.bbox_min.copy(), kitchen.bbox_max.copy())
    _, walls = wall_cells(occ, labels, [])
    extend_region_boxes(tm, labels, walls, MapConfig())
    assert 7.85 <= hall.bbox_max[0] <= 8.0 and 2.85 <= hall.bbox_max[1] <= 3.0
    assert hall.bbox_min[0] > 3.9  # not through the door into the kitchen
    after = box_iou(*layout[1].bounds, hall.bbox_min[:2], hall.bbox_max[:2])
    assert before < 0.75 and after > 0.9, (before, after)
    np.testing.assert_allclose(kitchen.bbox_min, k_before[0])
    np.testing.assert_allclose(kitchen.bbox_max, k_before[1])


def test_a_box_does_not_grow_without_a_wall_in_sight() -> None:
    """Unseen floor with no wall within ``wall_extension`` (here the far wall is unseen too, and
    the run is longer than the limit) leaves the box as it was."""
    layout, occ = toy_world()
    cells = with_unknown(occ, 6.0, 8.3, -0.3, 3.3).cells  # floor and the far wall unseen
    occ = OccupancyGrid(cells, occ.resolution, occ.origin)
    tm, labels, _ = build(layout, occ)
    hall = next(v for v in tm.regions() if v.class_name == "hallway")
    hi = hall.bbox_max.copy()
    _, walls = wall_cells(occ, labels, [])
    extend_region_boxes(tm, labels, walls, MapConfig(wall_extension=1.0))
    np.testing.assert_allclose(hall.bbox_max, hi)


def test_a_box_covers_hidden_floor_of_its_own_label_only() -> None:
    """Floor and wall between the rooms unseen (x 2.4-5), and a field that blurs the hallway's
    label over all of it: the hallway's box takes the hidden cells nearer to its box than to
    the kitchen's, never the kitchen's side; the kitchen takes none (not its label)."""
    layout, occ = toy_world()
    cells = occ.cells.copy()
    ys, xs = np.mgrid[0 : occ.shape[0], 0 : occ.shape[1]]
    x = occ.origin[0] + (xs + 0.5) * occ.resolution
    y = occ.origin[1] + (ys + 0.5) * occ.resolution
    cells[(x > 2.4) & (x < 5.0) & (y > 0.05) & (y < 2.95)] = UNKNOWN  # the wall at x 4 too
    occ = OccupancyGrid(cells, occ.resolution, occ.origin)
    tm, labels, _ = build(layout, occ)
    kitchen = next(v for v in tm.regions() if v.class_name == "kitchen")
    hall = next(v for v in tm.regions() if v.class_name == "hallway")
    assert kitchen.bbox_max[0] < 2.5 and hall.bbox_min[0] > 4.9
    from topofield.scan.regions import RegionLayout

    blurred = RegionLayout.from_boxes([("kitchen", 0, 0, 2.4, 3), ("hallway", 2.4, 0, 8, 3)])
    _, walls = wall_cells(occ, labels, [])
    config = MapConfig(wall_extension=0.0)
    hidden = label_hidden_cells(labels, walls, LayoutOracle(blurred), config)
    assert (hidden == labels.region_labels.index("hallway")).any()
    extend_region_boxes(tm, labels, walls, config, hidden)
    assert 3.5 < hall.bbox_min[0] < 4.0, hall.bbox_min  # halfway between the boxes
    assert kitchen.bbox_max[0] < 2.5
    # with the true labels each takes its own side, up to the unseen wall at x 4
    tm, labels, _ = build(layout, occ)
    hidden = label_hidden_cells(labels, walls, LayoutOracle(layout), config)
    extend_region_boxes(tm, labels, walls, config, hidden)
    kitchen = next(v for v in tm.regions() if v.class_name == "kitchen")
    hall = next(v for v in tm.regions() if v.class_name == "hallway")
    # (the kitchen stops a little short: cells past the midpoint are nearer the hallway box)
    assert 3.5 < kitchen.bbox_max[0] <= 4.1 and 3.9 <= hall.bbox_min[0] < 4.2


def test_grid_astar_pays_for_costly_cells() -> None:
    free = np.ones((5, 9), dtype=bool)
    free[1:, 4] = False  # a wall with a gap at the top row
    cost = np.ones(free.shape)
    straight = grid_astar(free, (0, 0), (0, 8), cost=cost)
    assert straight is not None and len(straight) == 9
    cost[0, 2:7] = 10.0  # the top row is dear, but the only way through the wall
    dear = grid_astar(free, (4, 0), (4, 8), cost=cost)
    assert dear is not None and (0, 4) in dear
    free[0, 4] = False
    assert grid_astar(free, (4, 0), (4, 8), cost=cost) is None


def test_planning_crosses_unseen_floor_inside_a_room(text_encoder) -> None:
    """A start beyond a band of floor the camera never saw (the pocket behind a sofa) reaches
    the kitchen through the unseen cells; with ``unknown_cost`` 0 it cannot."""
    layout, occ = toy_world()
    occ = with_unknown(occ, 5.8, 6.6)
    tm, _, _ = build(layout, occ)
    oracle = LayoutOracle(layout)
    kitchen = next(v for v in tm.regions() if v.class_name == "kitchen")
    res = Planner(tm, occ, oracle, text_encoder).plan((7.5, 1.5), kitchen.id)
    xy = np.array([(w.x, w.y) for w in res.waypoints])
    assert xy[-1, 0] < 4.0 and xy[0, 0] > 7.0
    # the path keeps off the walls: every waypoint is in free or unseen space, none occupied
    assert not np.any(occ.cells[tuple(occ.world_to_cell(xy)[:, ::-1].T)] == OCCUPIED)
    with pytest.raises(
        PlanningError, match=r"no free space near the kitchen .* is connected to the start"
    ):
        Planner(tm, occ, oracle, text_encoder, PlannerConfig(unknown_cost=0.0)).plan(
            (7.5, 1.5), kitchen.id
        )


def test_planning_never_crosses_a_wall_between_unseen_cells(text_encoder) -> None:
    """Unseen floor on both sides of the wall below the door: the path still goes through
    the door, never through the wall; a wall without a door parts the rooms."""
    layout, occ = toy_world()
    occ = with_unknown(occ, 3.0, 5.0, 0.05, 1.0)
    tm, _, _ = build(layout, occ)
    kitchen = next(v for v in tm.regions() if v.class_name == "kitchen")
    res = Planner(tm, occ, LayoutOracle(layout), text_encoder).plan((4.6, 0.6), kitchen.id)
    xy = np.array([(w.x, w.y) for w in res.waypoints])
    assert not np.any(occ.cells[tuple(occ.world_to_cell(xy)[:, ::-1].T)] == OCCUPIED)
    k = int(np.argmax(xy[:, 0] < 4.0))  # the first waypoint past the wall
    assert 1.05 < (xy[k - 1, 1] + xy[k, 1]) / 2 < 1.95, xy
    layout, occ = toy_world(door=False)
    occ = with_unknown(occ, 3.0, 5.0)
    tm, _, _ = build(layout, occ)
    kitchen = next(v for v in tm.regions() if v.class_name == "kitchen")
    with pytest.raises(
        PlanningError, match="no route through the map's entrances from the hallway"
    ):
        Planner(tm, occ, LayoutOracle(layout), text_encoder).plan((7.0, 1.5), kitchen.id)


def unseen_doorway(occ: OccupancyGrid) -> OccupancyGrid:
    """The doorway floor (x 3.5-4.5 around the door) never observed."""
    cells = occ.cells.copy()
    ys, xs = np.mgrid[0 : occ.shape[0], 0 : occ.shape[1]]
    x = occ.origin[0] + (xs + 0.5) * occ.resolution
    y = occ.origin[1] + (ys + 0.5) * occ.resolution
    cells[(np.abs(x - 4.0) < 0.5) & (y > 1.0) & (y < 2.0) & (cells != OCCUPIED)] = UNKNOWN
    return OccupancyGrid(cells, occ.resolution, occ.origin)


def test_the_path_through_an_unseen_doorway_is_an_entrance() -> None:
    layout, occ = toy_world()
    occ = unseen_doorway(occ)
    tm, _, _ = build(layout, occ)
    assert tm.entrances() == []  # the occupancy alone has no contact between the rooms
    path = np.stack([np.linspace(1.0, 7.0, 31), np.full(31, 1.5)], axis=1)
    tm, _, refused = build(layout, occ, camera_xy=path)
    (door,) = tm.entrances()
    assert refused == 0
    assert np.allclose(door.bbox_center[:2], (4.0, 1.5), atol=0.2)
    assert 0.6 <= door.bbox_max[1] - door.bbox_min[1] <= 1.2  # the opening between the jambs
    # crossing it again confirms it: still one entrance
    back = np.concatenate([path, path[::-1]])
    tm, _, _ = build(layout, occ, camera_xy=back)
    assert len(tm.entrances()) == 1


@pytest.mark.parametrize("door", [False, True])
def test_no_entrance_through_a_wall(door: bool) -> None:
    """Poses that jump across the wall (a gap in the path, or a pose glitch) make no entrance,
    with or without a real door elsewhere in that wall."""
    layout, occ = toy_world(door=door)
    path = np.array([[3.0, 0.5], [3.6, 0.5], [4.4, 0.5], [5.0, 0.5]])  # the wall at y 0.5
    tm, _, refused = build(layout, occ, camera_xy=path)
    assert refused == 1
    ents = tm.entrances()
    assert len(ents) == (1 if door else 0)
    for e in ents:
        assert abs(e.bbox_center[1] - 1.5) < 0.3  # the real door, not the jump


@pytest.fixture(scope="module")
def hard_apartment(tmp_path_factory: pytest.TempPathFactory):
    """A small apartment of the hard preset: two bedrooms joined by a double door, each with
    its bed free in the middle, a table free in the kitchen, a glancing trajectory."""
    from topofield.scan import GroundTruth, open_scan
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    # rectangular rooms: the L-shaped ones have their own test below
    cfg = SyntheticConfig.preset(
        "hard", seed=1, frames=96, width=160, height=120, l_shaped_fraction=0.0
    )
    path = write_synthetic_scan(tmp_path_factory.mktemp("hard") / "apt", cfg)
    return open_scan(path), GroundTruth.load(path)


@pytest.mark.parametrize("occupancy", ["truth", "scan"])
def test_hard_apartment_map(hard_apartment, prior, text_encoder, occupancy: str) -> None:
    from topofield.evaluation.topomap import evaluate_topomap
    from topofield.pipeline import occupancy_from_scan
    from topofield.topomap import build_topomap

    scan, gt = hard_apartment
    frames = list(range(0, len(scan), 2))
    occ = gt.occupancy if occupancy == "truth" else occupancy_from_scan(scan, frames)
    oracle = LayoutOracle(gt.regions)
    tm = build_topomap(scan, oracle, occ, validator=prior, frame_indices=frames)
    m = evaluate_topomap(tm, gt, lambda t: Planner(t, occ, oracle, text_encoder), scan=scan)
    why = "\n".join(f for f in m["failures"] if not f.startswith("object"))
    assert m["entrances_through_walls"] == 0, why
    assert [v.class_name for v in tm.regions()].count("bedroom") == 2, why
    assert m["one_vertex_per_room"] == 1.0, why
    assert m["entrance_recall"] >= 0.9 and m["entrance_precision"] >= 0.9, why
    assert m["plan_success_rate"] >= (1.0 if occupancy == "truth" else 0.9), why
    assert m["region_iou_min"] >= 0.6, why


def test_l_shaped_rooms_map_to_their_bounding_boxes(prior, text_encoder, tmp_path) -> None:
    """An apartment of L-shaped rooms (each corner block occupied in the true occupancy): one
    region vertex per room, whose box is the L's bounding box (what the metric compares), no
    entrance through a wall, every door-connected pair planned."""
    from topofield.evaluation.topomap import evaluate_topomap
    from topofield.scan import GroundTruth, open_scan
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
    from topofield.topomap import build_topomap

    cfg = SyntheticConfig(seed=2, rooms=5, l_shaped_fraction=1.0, frames=40, width=64, height=48)
    path = write_synthetic_scan(tmp_path / "ell", cfg)
    scan, gt = open_scan(path), GroundTruth.load(path)
    assert sum(len(r.polygon) == 6 for r in gt.regions) >= 2
    oracle = LayoutOracle(gt.regions)
    tm = build_topomap(scan, oracle, gt.occupancy, validator=prior)
    m = evaluate_topomap(
        tm, gt, lambda t: Planner(t, gt.occupancy, oracle, text_encoder), scan=scan
    )
    why = "\n".join(f for f in m["failures"] if not f.startswith("object"))
    assert m["one_vertex_per_room"] == 1.0, why
    assert m["entrances_through_walls"] == 0 and m["entrance_recall"] == 1.0, why
    assert m["plan_success_rate"] == 1.0, why
    assert m["region_iou_min"] >= 0.85, why


def test_a_route_through_a_wrong_entrance_still_ends_in_the_room(text_encoder) -> None:
    """The map's only entrance between the rooms lies in the wall below the door (a false one)
    and the room boxes stop short of the door: the route's corridor cannot reach the kitchen,
    so the plan goes through the free space that does, and ends in the kitchen's box, not at
    the free cell of the corridor nearest to it."""
    layout, occ = toy_world()
    tm, _, _ = build(layout, occ)
    kitchen = next(v for v in tm.regions() if v.class_name == "kitchen")
    hallway = next(v for v in tm.regions() if v.class_name == "hallway")
    (door,) = tm.entrances()
    door.set_box(np.array([3.85, 0.25, 0.0]), np.array([4.15, 0.55, 2.1]))
    kitchen.set_box(np.array([0.05, 0.05, 0.0]), np.array([3.5, 2.95, 2.6]))
    hallway.set_box(np.array([4.5, 0.05, 0.0]), np.array([7.95, 2.95, 2.6]))
    res = Planner(tm, occ, LayoutOracle(layout), text_encoder).plan((7.5, 0.4), kitchen.id)
    xy = np.array([(w.x, w.y) for w in res.waypoints])
    assert np.all(xy[-1] >= kitchen.bbox_min[:2]) and np.all(xy[-1] <= kitchen.bbox_max[:2])
    assert not np.any(occ.cells[tuple(occ.world_to_cell(xy)[:, ::-1].T)] == OCCUPIED)
    k = int(np.argmax(xy[:, 0] < 4.0))  # through the real door
    assert 1.05 < (xy[k - 1, 1] + xy[k, 1]) / 2 < 1.95, xy


def test_a_bedroom_seen_only_through_its_door_stays_a_room() -> None:
    """Two bedrooms joined by a door, the second one seen only in a strip behind the door
    (under 4 m² of free floor beside the door, the rest never observed): the door parts them, so it is a room
    of its own, not a labelling patch of the first."""
    layout, occ = toy_world(door=True, same_label=True)
    occ = with_unknown(with_unknown(occ, 6.0, 7.95), 4.1, 6.0, 1.9, 2.95)
    tm, labels, _ = build(layout, occ)
    seen = labels.free & (
        labels.cell_centers(*np.nonzero(np.ones(labels.shape, bool)))[:, 0] > 4.05
    ).reshape(labels.shape)
    assert 1.0 < seen.sum() * labels.resolution**2 < 4.0
    rooms = sorted(tm.regions(), key=lambda v: v.bbox_center[0])
    assert [v.class_name for v in rooms] == ["bedroom", "bedroom"]
    (door,) = tm.entrances()
    assert sorted(door.regions) == sorted(v.id for v in rooms)
