"""Plans across storeys (issue 27): a hand-made two-storey house — a kitchen on each storey
beside a hallway (floor 1) or a landing (floor 2), a straight flight from the hallway up to the
landing — and text goals that name a storey."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from topofield.errors import InputError, PlanningError
from topofield.evaluation.topomap import LayoutOracle
from topofield.floors import Floor, FloorLayout, Stairs
from topofield.scan.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from topofield.scan.regions import Region, RegionLayout
from topofield.topomap import Planner, TopoMap
from topofield.topomap.retrieval import resolve_region, resolve_text, search
from topofield.topomap.schema import Edge, Vertex
from topofield.topomap.storeys import named_floor

RES = 0.05
STOREY = 3.0
FLIGHT = (6.6, 0.9, 7.6, 3.1)
"""x0, y0, x1, y1 of the flight: it rises along +y from floor 1 (z 0) to floor 2 (z 3)."""


def _grid(upper: bool) -> OccupancyGrid:
    """One storey's grid: an 8 x 4 m box, a wall at x = 4 with a door at y 1.5-2.5; below the
    flight's treads (floor 1) or the hole in the slab with a railing on its -x and -y sides
    (floor 2)."""
    w, h = int(8.4 / RES), int(4.4 / RES)
    origin = (-0.2, -0.2)
    ys, xs = np.mgrid[0:h, 0:w]
    x, y = origin[0] + (xs + 0.5) * RES, origin[1] + (ys + 0.5) * RES
    cells = np.full((h, w), FREE, dtype=np.uint8)
    cells[(x < 0.05) | (x > 7.95) | (y < 0.05) | (y > 3.95)] = OCCUPIED
    cells[(np.abs(x - 4.0) < 0.05) & ~((y > 1.5) & (y < 2.5))] = OCCUPIED
    x0, y0, x1, y1 = FLIGHT
    flight = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    if upper:
        cells[flight] = UNKNOWN
        rail = ((np.abs(x - x0) < 0.05) & (y >= y0) & (y <= y1)) | (
            (np.abs(y - y0) < 0.05) & (x >= x0) & (x <= x1)
        )
        cells[rail] = OCCUPIED
    else:
        cells[flight] = OCCUPIED
    return OccupancyGrid(cells, RES, origin)


def _box(lo: tuple[float, ...], hi: tuple[float, ...]) -> dict[str, tuple[float, float, float]]:
    c = tuple((a + b) / 2 for a, b in zip(lo, hi, strict=True))
    e = tuple(b - a for a, b in zip(lo, hi, strict=True))
    return {"bbox_center": c, "bbox_extent": e}  # type: ignore[dict-item]


def house(with_ends: bool = True) -> tuple[TopoMap, RegionLayout, FloorLayout, list[OccupancyGrid]]:
    """The two-storey house: map, layout, floors, a grid per storey."""
    regions, vertices, edges = [], [], []
    tm = TopoMap()
    rooms: dict[tuple[int, str], int] = {}
    for k in range(2):
        z = k * STOREY
        hall = "hallway" if k == 0 else "landing"
        for j, (label, x0, x1) in enumerate((("kitchen", 0.0, 4.0), (hall, 4.0, 8.0))):
            rid = 2 * k + j
            regions.append(
                Region(
                    rid,
                    label,
                    np.array([[x0, 0], [x1, 0], [x1, 4], [x0, 4]], float),
                    z - 0.25,
                    z + 2.75,
                )
            )
            v = Vertex(
                id=len(vertices),
                node_type="region",
                class_name=label,
                name=f"{label} {k + 1}",
                layout_id=rid,
                floor=k,
                **_box((x0 + 0.05, 0.05, z), (x1 - 0.05, 3.95, z + 2.5)),
            )
            vertices.append(v)
            rooms[(k, label if label == "kitchen" else "hallway")] = v.id
        door = Vertex(
            id=len(vertices),
            node_type="entrance",
            class_name="entrance",
            regions=[rooms[(k, "kitchen")], rooms[(k, "hallway")]],
            floor=k,
            **_box((3.9, 1.5, z), (4.1, 2.5, z + 2.0)),
        )
        vertices.append(door)
        for r in door.regions:
            edges.append(("region_entrance", r, door.id, "connected"))
        sink = Vertex(
            id=len(vertices),
            node_type="object",
            class_name="sink",
            regions=[rooms[(k, "kitchen")]],
            floor=k,
            **_box((0.1, 3.3, z + 0.8), (0.7, 3.9, z + 0.9)),
        )
        vertices.append(sink)
        edges.append(("object_region", sink.id, rooms[(k, "kitchen")], "belong"))
        vertices.append(
            Vertex(
                id=len(vertices),
                node_type="floor",
                class_name="floor",
                name=f"floor {k + 1}",
                floor=k,
                **_box((0.0, 0.0, z - 0.25), (8.0, 4.0, z + 2.75)),
            )
        )
    x0, y0, x1, y1 = FLIGHT
    stairs = Vertex(
        id=len(vertices),
        node_type="stairs",
        class_name="stairs",
        name="stairs 1",
        floor=0,
        floors=[0, 1],
        **_box((x0, y0, 0.0), (x1, y1, STOREY)),
    )
    vertices.append(stairs)
    for v in vertices:
        tm.add_vertex(v)
    floor_ids = [v.id for v in vertices if v.node_type == "floor"]
    for k in range(2):
        edges.append(("stairs_floor", stairs.id, floor_ids[k], "connected"))
        edges.append(("stairs_region", stairs.id, rooms[(k, "hallway")], "in"))
        for label in ("kitchen", "hallway"):  # the landing: rooms[(1, "hallway")]
            edges.append(("floor_region", floor_ids[k], rooms[(k, label)], "contains"))
    for kind, a, b, rel in edges:
        tm.add_edge(
            Edge(id=tm.new_edge_id(), edge_type=kind, start_node=a, end_node=b, relationship=rel)
        )
    ends = {"foot": (7.1, 0.7), "head": (7.1, 3.3)} if with_ends else {}
    floors = FloorLayout(
        [Floor(0, -0.25, 2.75, 0.0, 2.5, 1.3), Floor(1, 2.75, 5.75, 3.0, 5.5, 4.3)],
        [Stairs(0, (0, 1), (x0, y0), (x1, y1), "both", **ends)],  # type: ignore[arg-type]
    )
    return tm, RegionLayout(regions), floors, [_grid(False), _grid(True)]


@pytest.fixture(scope="module")
def building(text_encoder) -> tuple[Planner, TopoMap, list[OccupancyGrid]]:
    tm, layout, floors, grids = house()
    planner = Planner(
        tm,
        grids[0],
        LayoutOracle(layout, use_height=True),
        text_encoder,
        layout=layout,
        occupancies=grids,
        floors=floors,
    )
    return planner, tm, grids


def room(tm: TopoMap, name: str) -> Vertex:
    return next(r for r in tm.regions() if r.name == name)


def check_path(res, grids: list[OccupancyGrid], spacing: float) -> None:
    """Waypoints no farther apart than ``spacing``; off the stairs each on a free cell of its
    own storey's grid."""
    xy = np.array([[w.x, w.y] for w in res.waypoints])
    gaps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    assert gaps.max() <= spacing + 1e-6
    for w in res.waypoints:
        if w.stairs is None:
            assert grids[w.floor].is_free(np.array([[w.x, w.y]]))[0], w


def test_a_plan_across_storeys_goes_up_the_stairs(building) -> None:
    planner, tm, grids = building
    res = planner.plan((1.0, 1.0, 0.0), room(tm, "kitchen 2").id)
    (stairs,) = tm.stairs()
    kinds = [s.node_type for s in res.route]
    assert "stairs" in kinds
    at = kinds.index("stairs")
    assert res.route[at].id == stairs.id
    assert res.route[at - 1].id == room(tm, "hallway 1").id
    assert res.route[at + 1].id == room(tm, "landing 2").id
    assert (
        res.route[0].id == room(tm, "kitchen 1").id and res.route[-1].id == room(tm, "kitchen 2").id
    )
    floors = [w.floor for w in res.waypoints]
    assert floors[0] == 0 and floors[-1] == 1 and floors == sorted(floors)
    climb = [w for w in res.waypoints if w.stairs == stairs.id]
    assert len(climb) >= 8
    z = [w.z for w in climb]
    assert all(b > a for a, b in itertools.pairwise(z)), z
    # the flight: inside its box, from its foot (low y) to its head
    x0, y0, x1, y1 = FLIGHT
    assert all(x0 - 0.1 < w.x < x1 + 0.1 for w in climb)
    assert climb[0].y < y0 + 0.3 and climb[-1].y > y1 - 0.3
    check_path(res, grids, planner.config.waypoint_spacing)
    assert res.waypoints[0].z == pytest.approx(planner.config.waypoint_height)
    assert res.goal_position[2] == pytest.approx(STOREY + planner.config.waypoint_height)
    assert res.waypoints[-1].region_vertex == room(tm, "kitchen 2").id
    xy = np.array([[w.x, w.y] for w in res.waypoints])
    assert res.length == pytest.approx(float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()))


def test_down_the_stairs_from_a_vertex(building) -> None:
    planner, tm, grids = building
    sinks = {o.floor: o for o in tm.objects()}
    res = planner.plan(sinks[1].id, sinks[0].id)
    climb = [w for w in res.waypoints if w.stairs is not None]
    z = [w.z for w in climb]
    assert climb and all(b < a for a, b in itertools.pairwise(z))
    floors = [w.floor for w in res.waypoints]
    assert floors[0] == 1 and floors[-1] == 0 and floors == sorted(floors, reverse=True)
    assert res.route[0].id == sinks[1].id and res.route[-1].id == sinks[0].id
    check_path(res, grids, planner.config.waypoint_spacing)


def test_a_plan_on_one_storey_never_takes_the_stairs(building) -> None:
    planner, tm, grids = building
    for k, start in ((0, (1.0, 1.0, 0.5)), (1, (1.0, 1.0, STOREY + 0.5))):
        res = planner.plan(start, room(tm, ("hallway 1", "landing 2")[k]).id)
        assert "stairs" not in [s.node_type for s in res.route]
        assert {w.floor for w in res.waypoints} == {k}
        assert all(w.stairs is None for w in res.waypoints)
        assert all(
            w.z == pytest.approx(k * STOREY + planner.config.waypoint_height) for w in res.waypoints
        )
        check_path(res, grids, planner.config.waypoint_spacing)


def test_the_flight_ends_come_from_the_grids_when_unknown(text_encoder) -> None:
    tm, layout, floors, grids = house(with_ends=False)
    planner = Planner(
        tm,
        grids[0],
        LayoutOracle(layout, use_height=True),
        text_encoder,
        layout=layout,
        occupancies=grids,
        floors=floors,
    )
    res = planner.plan((1.0, 1.0, 0.0), room(tm, "kitchen 2").id)
    climb = [w for w in res.waypoints if w.stairs is not None]
    assert climb and climb[0].y < climb[-1].y
    check_path(res, grids, planner.config.waypoint_spacing)


def test_text_goals_name_a_storey(building) -> None:
    planner, tm, _ = building
    start = (1.0, 1.0, 0.0)
    for text, name in (
        ("kitchen on floor 2", "kitchen 2"),
        ("the kitchen on the second floor", "kitchen 2"),
        ("kitchen on the first floor", "kitchen 1"),
        ("kitchen on the ground floor", "kitchen 1"),
        ("the kitchen upstairs", "kitchen 2"),
        ("kitchen", "kitchen 1"),  # the start's storey first
    ):
        res = planner.plan(start, text)
        assert res.goal_vertex == room(tm, name).id, text
        assert res.goal_match is not None and res.goal_match.kind == "region"
    res = planner.plan((1.0, 1.0, STOREY), "the kitchen downstairs")
    assert res.goal_vertex == room(tm, "kitchen 1").id and res.goal_match.floor == 0
    sink2 = next(o for o in tm.objects() if o.floor == 1)
    res = planner.plan(start, "sink on floor 2")
    assert res.goal_vertex == sink2.id and res.goal_match.kind == "object"
    assert res.goal_match.floor == 1 and res.waypoints[-1].floor == 1


def test_a_floor_the_scene_lacks_is_an_input_error(building) -> None:
    planner, _, _ = building
    with pytest.raises(InputError, match="the scene has 2 floors"):
        planner.plan((1.0, 1.0, 0.0), "kitchen on floor 3")
    with pytest.raises(InputError, match="the scene has 2 floors"):
        planner.plan((1.0, 1.0, STOREY), "the bathroom upstairs")
    with pytest.raises(InputError, match="the scene has 2 floors"):
        planner.plan((1.0, 1.0, 0.0), "the kitchen downstairs")
    with pytest.raises(PlanningError, match="no hallway on floor 2") as err:
        planner.plan((1.0, 1.0, 0.0), "the hallway on floor 2")
    assert err.value.reason == "unknown_target"
    with pytest.raises(PlanningError, match="kitchen 1 is on floor 1, not on floor 2"):
        planner.plan((1.0, 1.0, 0.0), "sink in kitchen 1 on floor 2")


def test_retrieval_filters_by_storey(building, text_encoder) -> None:
    _, tm, _ = building
    embed = text_encoder.encode_texts
    assert resolve_region(tm, "kitchen on floor 2") == [room(tm, "kitchen 2").id]
    assert sorted(resolve_region(tm, "kitchen")) == sorted(
        r.id for r in tm.regions() if r.class_name == "kitchen"
    )
    with pytest.raises(InputError, match="the scene has 2 floors"):
        resolve_region(tm, "kitchen on floor 5")
    res = resolve_text(tm, "sink on the first floor", embed)
    assert [v.floor for v in res.candidates] == [0] and res.floor == 0
    hits = search(tm, "sink on floor 2", embed).hits
    assert hits and all(1 in (h.vertex.floors or [h.vertex.floor]) for h in hits)
    assert any(h.vertex.node_type == "stairs" for h in hits)  # they reach floor 2 too
    assert hits[0].vertex.class_name == "sink" and hits[0].matched


def test_storey_words() -> None:
    assert named_floor("bed in bedroom 2 on floor 2", 2).floor == 1
    assert named_floor("bed in bedroom 2 on floor 2", 2).rest == "bed in bedroom 2"
    assert named_floor("the 3rd floor office", 3).floor == 2
    assert named_floor("office on the top floor", 3).floor == 2
    assert named_floor("the bathroom upstairs", 3, from_floor=1).floor == 2
    assert named_floor("floor lamp on the floor", 2).floor is None
    assert named_floor("Office 2.14", 2).floor is None
    with pytest.raises(InputError, match="the scene has 1 floor "):
        named_floor("kitchen on the second floor", 1)


# --- a real building: the synthetic two-storey house of tests/topomap/test_floors_map.py,
# built by the whole pipeline (the short training of scene "small") once per run ---------------
def built_building(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the building's scan, a folder whose ``store`` holds it built as scene "b2"; the one
    build of tests/scenes.py, made once per run)."""
    from tests.scenes import building_scan, building_store

    return building_scan(tmp_path_factory), building_store(tmp_path_factory)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return built_building(tmp_path_factory)


def test_a_built_building_plans_between_its_storeys(built) -> None:
    from topofield.scan import GroundTruth
    from topofield.scene import Scene
    from topofield.store import SceneStore

    scan, root = built
    gt = GroundTruth.load(scan)
    assert gt.building is not None and gt.floor_occupancy is not None
    scene = Scene.load(SceneStore(root / "store"), "b2")
    planner = scene.planner()
    tm = scene.topomap
    assert tm is not None and len(tm.stairs()) == 1 and planner.floors is not None
    rooms = {k: [r for r in tm.regions() if r.floor == k] for k in (0, 1)}
    assert rooms[0] and rooms[1]
    truth = gt.building.stairs[0]
    for a, b in ((rooms[0][0], rooms[1][-1]), (rooms[1][0], rooms[0][-1])):
        res = planner.plan(a.id, b.id)
        assert [s.node_type for s in res.route].count("stairs") == 1
        floors = [w.floor for w in res.waypoints]
        assert floors[0] == a.floor and floors[-1] == b.floor
        assert floors == sorted(floors, reverse=a.floor == 1)
        climb = [w for w in res.waypoints if w.stairs is not None]
        assert len(climb) >= 5
        # over the true flight, z rising or falling with the steps
        assert all(truth.box_min[0] - 0.3 <= w.x <= truth.box_max[0] + 0.3 for w in climb)
        z = [w.z for w in climb]
        assert all((q > p) if a.floor == 0 else (q < p) for p, q in itertools.pairwise(z))
        # off the stairs, every waypoint stands on true free floor of its own storey
        for w in res.waypoints:
            if w.stairs is None:
                assert gt.floor_occupancy[w.floor].is_free(np.array([[w.x, w.y]]))[0], w
        assert res.waypoints[-1].region_vertex == b.id


def test_the_plan_command_says_the_floors_along_the_way(built, capsys) -> None:
    from topofield.cli import main

    _, root = built
    store = str(root / "store")
    args = ["plan", "b2", "--from", "1.0,1.0,1.0", "--store", store]
    assert main([*args, "--to", "the hallway upstairs"]) == 0
    out = capsys.readouterr().out
    assert "floors along the way: floor 1 -> stairs -> floor 2" in out, out
    assert "stairs[" in out
    assert main([*args, "--to", "the kitchen on floor 3"]) == 2
    assert "the scene has 2 floors" in capsys.readouterr().err


def test_the_pictures_of_a_building_are_one_per_storey(built, tmp_path, capsys) -> None:
    """``topofield map --png`` draws each storey in its own file; ``plan --png`` the storeys the
    route visits, each with its own stretch of the route; ``--floor`` picks one."""
    from PIL import Image

    from topofield.cli import main

    _, root = built
    store = str(root / "store")
    assert main(["map", "b2", "--store", store, "--png", str(tmp_path / "m.png")]) == 0
    shots = [tmp_path / "m.floor0.png", tmp_path / "m.floor1.png"]
    for shot in shots:
        with Image.open(shot) as im:
            assert im.format == "PNG"
    assert shots[0].read_bytes() != shots[1].read_bytes()
    assert f"picture: {shots[1]}" in capsys.readouterr().out
    plan = ["plan", "b2", "--from", "1.0,1.0,1.0", "--store", store, "--to", "the hallway upstairs"]
    assert main([*plan, "--png", str(tmp_path / "p.png")]) == 0
    out = capsys.readouterr().out
    assert (tmp_path / "p.floor0.png").is_file() and (tmp_path / "p.floor1.png").is_file(), out
    assert main([*plan, "--png", str(tmp_path / "one.png"), "--floor", "1"]) == 0
    assert (tmp_path / "one.png").is_file() and not (tmp_path / "one.floor1.png").exists()
    capsys.readouterr()
    assert (
        main(["map", "b2", "--store", store, "--png", str(tmp_path / "x.png"), "--floor", "5"]) == 2
    )
    assert "storey" in capsys.readouterr().err


def test_found_stairs_know_their_foot_and_head(tmp_path_factory: pytest.TempPathFactory) -> None:
    from tests.scenes import building_scan
    from topofield.floors import find_floors
    from topofield.scan import GroundTruth, open_scan

    scan = building_scan(tmp_path_factory)
    truth = GroundTruth.load(scan).building
    assert truth is not None
    (st,) = find_floors(open_scan(scan)).stairs
    assert st.foot is not None and st.head is not None
    (flight,) = truth.stairs  # the generator's flight rises along +y
    assert st.foot[1] < flight.box_min[1] + 0.6 and st.head[1] > flight.box_max[1] - 0.6
    # floors.json keeps them; a record without them (written before) still reads
    layout = FloorLayout([Floor(0, -0.2, 2.7, 0.0), Floor(1, 2.7, 5.7, 3.0)], [st])
    assert FloorLayout.from_dict(layout.to_dict()).stairs == [st]
    old = layout.to_dict()
    for s in old["stairs"]:
        del s["foot"], s["head"]
    (back,) = FloorLayout.from_dict(old).stairs
    assert back.foot is None and back.head is None and back.xy_min == st.xy_min
