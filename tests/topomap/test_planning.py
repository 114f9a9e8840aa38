"""Planning: A* on the region/entrance graph, metric waypoints, text targets, clear failures."""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import pytest

from topofield.errors import InputError, PlanningError
from topofield.evaluation.topomap import LayoutOracle, grid_distances
from topofield.topomap import Planner, PlannerConfig, TopoMap, astar, grid_astar
from topofield.topomap.pathfinding import path_length


@pytest.fixture()
def planner(topomap: TopoMap, apartment, text_encoder) -> Planner:
    return Planner(topomap, apartment.occupancy, LayoutOracle(apartment.gt.regions), text_encoder)


def region_named(tm: TopoMap, label: str):
    return next(r for r in tm.regions() if r.class_name == label)


def test_astar_matches_networkx() -> None:
    rng = np.random.default_rng(0)
    pos = {i: rng.uniform(0, 10, 2) for i in range(30)}
    g = nx.random_geometric_graph(30, 0.35, seed=1, pos={i: tuple(p / 10) for i, p in pos.items()})
    nbrs = {n: list(g.neighbors(n)) for n in g.nodes}
    for u, v in g.edges:
        g.edges[u, v]["w"] = float(np.linalg.norm(pos[u] - pos[v]))
    for s, t in [(0, 29), (3, 17), (5, 5)]:
        got = astar(nbrs, pos, s, t)
        if nx.has_path(g, s, t):
            want = nx.shortest_path_length(g, s, t, weight="w")
            assert got is not None and got[0] == s and got[-1] == t
            length = sum(np.linalg.norm(pos[a] - pos[b]) for a, b in itertools.pairwise(got))
            assert length == pytest.approx(want)
        else:
            assert got is None
    assert astar({0: [], 1: []}, {0: np.zeros(2), 1: np.ones(2)}, 0, 1) is None


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_grid_astar_is_shortest(seed: int) -> None:
    rng = np.random.default_rng(seed)
    free = rng.random((40, 50)) > 0.25
    free[0, 0] = free[-1, -1] = True
    dist = grid_distances(free, (0, 0), 1.0)
    path = grid_astar(free, (0, 0), (39, 49))
    if not np.isfinite(dist[39, 49]):
        assert path is None
        return
    assert path[0] == (0, 0) and path[-1] == (39, 49)
    assert all(free[c] for c in path)
    steps = np.abs(np.diff(np.array(path), axis=0))
    assert steps.max() == 1
    assert path_length(np.array(path, dtype=float)) == pytest.approx(dist[39, 49])


def test_plan_between_rooms(planner: Planner, topomap: TopoMap, apartment) -> None:
    gt = apartment.gt
    inflated = apartment.occupancy.inflated(planner.config.robot_radius)
    regions = topomap.regions()
    a, b = regions[0], regions[-1]
    start = inflated.nearest_free(np.asarray(a.bbox_center[:2]), 2.0)
    res = planner.plan((*start, 1.0), b.id)
    assert res.route[0].id == a.id and res.route[-1].id == b.id
    kinds = [s.node_type for s in res.route]
    assert kinds[::2] == ["region"] * len(kinds[::2]) and set(kinds[1::2]) <= {"entrance"}
    xy = np.array([[w.x, w.y] for w in res.waypoints])
    assert np.allclose(xy[0], start, atol=planner.resolution)
    gaps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    assert gaps.max() <= planner.config.waypoint_spacing + 1e-9
    assert res.length == pytest.approx(gaps.sum())
    # every waypoint stands in free space for the robot and carries its region
    assert apartment.occupancy.is_free(xy).all()
    assert res.waypoints[0].region == a.class_name and res.waypoints[-1].region == b.class_name
    assert int(gt.regions.region_of(xy[-1:])[0]) in [
        r.id for r in gt.regions if r.label == b.class_name
    ]
    assert {w.region_vertex for w in res.waypoints} >= {a.id, b.id}
    d = res.to_dict()
    assert d["route"][0]["class"] == a.class_name and len(d["waypoints"]) == len(res.waypoints)


def test_text_goals(planner: Planner, topomap: TopoMap) -> None:
    kitchen = region_named(topomap, "kitchen")
    bathroom = region_named(topomap, "bathroom")
    start = region_named(topomap, "living room").id
    res = planner.plan(start, "kitchen")
    assert res.goal_vertex == kitchen.id and res.goal_match.kind == "region"
    assert planner.plan(start, "go to the bathroom").goal_vertex == bathroom.id
    sinks = {
        topomap.vertex(o.regions[0]).class_name: o.id
        for o in topomap.objects()
        if o.class_name == "sink"
    }
    assert {"kitchen", "bathroom"} <= set(sinks), (
        "the synthetic kitchen and bathroom both have a sink"
    )
    for room in ("kitchen", "bathroom"):
        res = planner.plan(start, f"sink in the {room}")
        assert res.goal_vertex == sinks[room] and res.goal_match.region_named == room
        assert res.route[-1].id == sinks[room] and res.route[-2].class_name == room
        # the path ends next to the sink
        sink = topomap.vertex(sinks[room])
        end = np.array(res.goal_position[:2])
        gap = np.maximum(0, np.maximum(sink.bbox_min[:2] - end, end - sink.bbox_max[:2]))
        assert np.linalg.norm(gap) < planner.config.robot_radius + 0.3
    toilet = next(o for o in topomap.objects() if o.class_name == "toilet")
    assert planner.plan(start, "toilet").goal_vertex == toilet.id
    assert planner.plan("sofa", "kitchen").route[0].class_name == "sofa"


def test_unknown_targets_say_why(planner: Planner, topomap: TopoMap) -> None:
    start = topomap.regions()[0].id
    with pytest.raises(PlanningError, match="no toilet in the kitchen") as err:
        planner.plan(start, "toilet in the kitchen")
    assert err.value.reason == "unknown_target"
    with pytest.raises(PlanningError, match="nothing in the map matches") as err:
        planner.plan(start, "quantum flux capacitor")
    assert err.value.reason == "unknown_target"
    with pytest.raises(PlanningError, match="goal vertex 9999 is not in the map") as err:
        planner.plan(start, 9999)
    assert err.value.reason == "unknown_target"
    with pytest.raises(PlanningError, match="start vertex 9999 is not in the map") as err:
        planner.plan(9999, start)
    assert err.value.reason == "unknown_start"
    with pytest.raises(InputError, match="a text target must be a non-empty string"):
        planner.plan(start, "   ")
    with pytest.raises(InputError, match="start position must be 2 or 3 finite numbers"):
        planner.plan((float("nan"), 0.0, 1.0), start)
    with pytest.raises(InputError, match=r"goal must be a vertex id or a text, got 1\.5"):
        planner.plan(start, 1.5)


def test_start_not_free(planner: Planner, topomap: TopoMap) -> None:
    with pytest.raises(PlanningError, match="not in free space") as err:
        planner.plan((-20.0, -20.0, 1.0), topomap.regions()[0].id)
    assert err.value.reason == "start_not_free"


def test_start_in_an_obstacle_snaps_to_free_space(
    planner: Planner, topomap: TopoMap, apartment
) -> None:
    obj = max(topomap.objects(), key=lambda o: o.bbox_extent[0] * o.bbox_extent[1])
    res = planner.plan(obj.bbox_center, topomap.regions()[0].id)
    assert apartment.occupancy.is_free(np.array([res.start[:2]]))[0]


def test_unreachable_when_the_entrances_are_gone(topomap: TopoMap, apartment) -> None:
    target = topomap.regions()[-1]
    for e in list(topomap.edges_of_type("region_entrance")):
        if target.id in (e.start_node, e.end_node):
            topomap.remove_edge(e.start_node, e.end_node)
    planner = Planner(topomap, apartment.occupancy, LayoutOracle(apartment.gt.regions))
    with pytest.raises(PlanningError, match="no route through the map's entrances") as err:
        planner.plan(topomap.regions()[0].id, target.id)
    assert err.value.reason == "unreachable"


def test_waypoints_without_smoothing_follow_the_grid(topomap: TopoMap, apartment) -> None:
    oracle = LayoutOracle(apartment.gt.regions)
    rough = Planner(topomap, apartment.occupancy, oracle, config=PlannerConfig(smooth=False))
    smooth = Planner(topomap, apartment.occupancy, oracle)
    a, b = topomap.regions()[0].id, topomap.regions()[-1].id
    assert smooth.plan(a, b).length <= rough.plan(a, b).length + 1e-9


@pytest.mark.parametrize("route_cost", ["doors", "centers"])
def test_waypoints_stay_on_the_route(topomap: TopoMap, apartment, route_cost: str) -> None:
    """With a perfect field every waypoint lies in a region of the vertex route, for both the
    supplement's centre-to-centre A* and the door-to-door one."""
    oracle = LayoutOracle(apartment.gt.regions)
    planner = Planner(
        topomap, apartment.occupancy, oracle, config=PlannerConfig(route_cost=route_cost)
    )
    regions = topomap.regions()
    for a in regions:
        for b in regions:
            if a.id >= b.id:
                continue
            res = planner.plan(a.id, b.id)
            on_route = {s.id for s in res.route if s.node_type == "region"}
            assert res.route[0].id == a.id and res.route[-1].id == b.id
            seen = {w.region_vertex for w in res.waypoints} - {None}
            assert seen <= on_route, (route_cost, [s.class_name for s in res.route])


def test_goal_without_free_space(topomap: TopoMap, apartment) -> None:
    from topofield.topomap import Vertex

    ghost = topomap.add_vertex(
        Vertex(
            id=topomap.new_vertex_id(),
            node_type="object",
            class_name="safe",
            bbox_center=(-30.0, -30.0, 0.5),
            bbox_extent=(0.5, 0.5, 1.0),
            regions=[topomap.regions()[0].id],
        )
    )
    planner = Planner(topomap, apartment.occupancy, LayoutOracle(apartment.gt.regions))
    with pytest.raises(PlanningError, match="no free space near the safe") as err:
        planner.plan(topomap.regions()[0].id, ghost.id)
    assert err.value.reason == "goal_not_free"


class _Counting:
    """A text encoder that records what it is asked to embed."""

    def __init__(self, encoder) -> None:  # type: ignore[no-untyped-def]
        self.encoder, self.asked = encoder, []
        self.name, self.dim = encoder.name, encoder.dim

    def encode_texts(self, texts: list[str]) -> np.ndarray:
        self.asked.append(list(texts))
        return self.encoder.encode_texts(texts)


def test_warmed_texts_leave_a_text_goal_only_its_own(
    topomap: TopoMap, apartment, text_encoder
) -> None:
    """After ``warm_texts`` (what ``Scene.warm`` does to a new snapshot's planner) a plan to
    "the sofa" embeds only that text: the region names and the objects' descriptions are in
    the cache already; without the warm-up its first plan embeds them."""
    oracle = LayoutOracle(apartment.gt.regions)
    start = next(r for r in topomap.regions() if r.class_name != "living room").id
    goal = "the sofa"
    cold = _Counting(text_encoder)
    want = Planner(topomap, apartment.occupancy, oracle, cold).plan(start, goal)
    embedded = {t for call in cold.asked for t in call}
    assert embedded - {goal} and {r.class_name.lower() for r in topomap.regions()} <= embedded
    warm = _Counting(text_encoder)
    planner = Planner(topomap, apartment.occupancy, oracle, warm)
    n = planner.warm_texts()
    assert n == len(warm.asked[0]) and n >= len(topomap.regions()) + 1
    warm.asked.clear()
    got = planner.plan(start, goal)
    assert {t for call in warm.asked for t in call} == {goal}
    assert got.goal_vertex == want.goal_vertex and got.length == pytest.approx(want.length)
