"""Plans between rooms on different storeys of a synthetic building (issue 27), for
``python -m benchmarks floors``.

The map is the build's map stage on the scan (:func:`~topofield.topomap.floors_map.
build_floor_topomap`: storeys from :func:`~topofield.floors.find_floors`, a grid per storey
from the scan's points, rooms, doorways, objects, stairs) with the ground-truth region oracle in
place of a trained field (with ``--map``: the scene built by the whole pipeline, planned with
its own planner). Every ordered pair of rooms on different
storeys is planned (or a sample of ``--plans`` pairs). A plan succeeds when

- its route takes a stairs vertex for each storey it climbs or descends,
- its last waypoint stands in the goal room (the drawn layout, at the goal storey's height),
- every waypoint off the stairs, and every point of the segments between them (5 cm apart),
  lies on a free cell of the true occupancy grid of its own storey,
- every waypoint on the stairs lies over a true flight (its footprint, 0.3 m margin).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from topofield.errors import PlanningError
from topofield.scan.ground_truth import GroundTruth
from topofield.scan.scan import Scan
from topofield.topomap.plan import PlanResult
from topofield.topomap.planning import Planner
from topofield.topomap.schema import TopoMap

__all__ = ["FloorPlans", "built_planner", "check_plan", "floor_plans", "oracle_planner"]

STAIRS_MARGIN = 0.3
"""Metres a waypoint on the stairs may lie off a true flight's footprint."""


@dataclass
class FloorPlans:
    """Plans between rooms on different storeys of one building."""

    planned: int
    succeeded: int
    ms: list[float]
    failures: list[str]

    def pct(self, q: float) -> float:
        return float(np.percentile(self.ms, q)) if self.ms else float("nan")


def oracle_planner(scan: Scan, gt: GroundTruth) -> tuple[Planner, TopoMap]:
    """The building's map from the map stage with the ground-truth region oracle, and its
    planner over the stage's own storey grids."""
    from topofield.evaluation.topomap import LayoutOracle
    from topofield.floors import find_floors
    from topofield.perception import get_text_encoder
    from topofield.pipeline import storey_occupancies
    from topofield.topomap import MapConfig, PriorValidator
    from topofield.topomap.floors_map import build_floor_topomap

    floors = find_floors(scan)
    grids = storey_occupancies(scan, list(range(len(scan))), floors)
    encoder = get_text_encoder("sbert")
    tm = build_floor_topomap(
        scan,
        LayoutOracle(gt.regions),
        floors,
        grids,
        validator=PriorValidator(encoder),
        config=MapConfig(),
    )
    planner = Planner(
        tm,
        grids[0],
        LayoutOracle(gt.regions, use_height=True),
        encoder,
        layout=gt.regions,
        occupancies=grids if len(grids) > 1 else None,
        floors=floors if len(grids) > 1 else None,
    )
    return planner, tm


def check_plan(res: PlanResult, goal_room: int, storeys: int, gt: GroundTruth) -> str | None:
    """Why a plan between storeys fails the checks of this module's docstring (None: it
    passes)."""
    truth = gt.building
    assert truth is not None and gt.floor_occupancy is not None
    steps = sum(1 for s in res.route if s.node_type == "stairs")
    if steps < storeys:
        return (
            f"route takes {steps} stairs for {storeys} storeys: {[s.class_name for s in res.route]}"
        )
    last = res.waypoints[-1]
    if last.floor is None:
        return "waypoints carry no floor"
    z = truth.floors[last.floor].floor_z + 1.0
    room = int(gt.regions.region_of(np.array([[last.x, last.y, z]]))[0])
    if room != goal_room:
        return f"ends in room {room}, not {goal_room}"
    for a, b in itertools.pairwise(res.waypoints):
        if a.stairs is not None or b.stairs is not None or a.floor != b.floor:
            continue
        n = max(2, int(np.ceil(np.hypot(b.x - a.x, b.y - a.y) / 0.05)) + 1)
        pts = np.linspace([a.x, a.y], [b.x, b.y], n)
        assert a.floor is not None
        if not gt.floor_occupancy[a.floor].is_free(pts).all():
            return f"segment ({a.x:.2f}, {a.y:.2f})-({b.x:.2f}, {b.y:.2f}) on floor {a.floor} leaves free space"
    for w in res.waypoints:
        if w.stairs is None:
            continue
        over = any(
            s.box_min[0] - STAIRS_MARGIN <= w.x <= s.box_max[0] + STAIRS_MARGIN
            and s.box_min[1] - STAIRS_MARGIN <= w.y <= s.box_max[1] + STAIRS_MARGIN
            for s in truth.stairs
        )
        if not over:
            return f"waypoint ({w.x:.2f}, {w.y:.2f}, {w.z:.2f}) on the stairs is over no flight"
    return None


def floor_plans(
    planner: Planner, tm: TopoMap, gt: GroundTruth, sample: int | None, seed: int = 0
) -> FloorPlans:
    """Plans between every ordered pair of region vertices on different storeys (or a
    ``sample`` of them), checked with :func:`check_plan`."""
    rooms = [r for r in tm.regions() if r.layout_id is not None]
    pairs = [
        (a, b) for a in rooms for b in rooms if a.id != b.id and (a.floor or 0) != (b.floor or 0)
    ]
    if sample is not None and len(pairs) > sample:
        keep = np.random.default_rng(seed).choice(len(pairs), sample, replace=False)
        pairs = [pairs[int(i)] for i in sorted(keep)]
    ok, ms, failures = 0, [], []
    for a, b in pairs:
        t0 = time.perf_counter()
        try:
            res = planner.plan(a.id, b.id)
        except PlanningError as exc:
            failures.append(f"{a.display_name} -> {b.display_name}: {exc}")
            continue
        ms.append(1000 * (time.perf_counter() - t0))
        assert b.layout_id is not None
        why = check_plan(res, b.layout_id, abs((a.floor or 0) - (b.floor or 0)), gt)
        if why is None:
            ok += 1
        else:
            failures.append(f"{a.display_name} -> {b.display_name}: {why}")
    return FloorPlans(len(pairs), ok, ms, failures)


def built_planner(store: Path, scene_id: str) -> tuple[Planner, TopoMap]:
    """(the scene's own planner, its map) of a building built in ``store``."""
    from topofield.scene import Scene
    from topofield.store import SceneStore

    scene = Scene.load(SceneStore(store), scene_id)
    assert scene.topomap is not None
    return scene.planner(), scene.topomap
