"""The map of a two-storey building (issue 27, "floors"): a map per storey joined under floor
vertices with stairs between them; per-storey grids in the bundle and the Scene; the region
locator answering each point from its own storey."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from tests.scenes import BUILDING as BUILDING_SPEC
from tests.scenes import building_scan
from topofield.errors import InputError
from topofield.evaluation.floor_map import evaluate_floor_map
from topofield.evaluation.topomap import LayoutOracle
from topofield.floors import FloorLayout, find_floors
from topofield.pipeline import storey_occupancies
from topofield.scan import GroundTruth, OccupancyGrid, Scan, open_scan
from topofield.scan.ground_truth import BuildingTruth
from topofield.scan.occupancy import FREE
from topofield.scan.synthetic import SyntheticConfig
from topofield.store import SceneStore
from topofield.store.scene_bundle import FLOORS_FILE, floor_occupancy_files
from topofield.topomap import MapConfig, PriorValidator, TopoMap
from topofield.topomap.floors_map import build_floor_topomap, storey_frames

BUILDING = SyntheticConfig(**BUILDING_SPEC)
"""Two storeys of five rooms, a straight flight between them, 80 frames at 160x120."""


@dataclass
class Building:
    path: Path
    scan: Scan
    gt: GroundTruth
    floors: FloorLayout
    grids: list[OccupancyGrid]

    @property
    def truth(self) -> BuildingTruth:
        assert self.gt.building is not None
        return self.gt.building


@pytest.fixture(scope="module")
def building(tmp_path_factory: pytest.TempPathFactory) -> Building:
    path = building_scan(tmp_path_factory)
    scan = open_scan(path)
    floors = find_floors(scan)
    grids = storey_occupancies(scan, list(range(len(scan))), floors)
    return Building(path, scan, GroundTruth.load(path), floors, grids)


@pytest.fixture(scope="module")
def oracle_map(building: Building, prior: PriorValidator) -> TopoMap:
    """The building's map from the ground-truth region oracle (do not modify)."""
    return build_floor_topomap(
        building.scan,
        LayoutOracle(building.gt.regions),
        building.floors,
        building.grids,
        validator=prior,
        config=MapConfig(),
    )


def test_a_floor_vertex_per_storey_and_every_vertex_has_its_floor(
    building: Building, oracle_map: TopoMap
) -> None:
    assert len(building.floors.floors) == len(building.truth.floors) == 2
    floors = oracle_map.floor_vertices()
    assert [(f.name, f.floor) for f in floors] == [("floor 1", 0), ("floor 2", 1)]
    assert all(v.floor is not None for v in oracle_map.iter_vertices())
    for f, found in zip(floors, building.floors.floors, strict=True):
        # the box spans the storey's band and its rooms
        assert f.bbox_min[2] == pytest.approx(found.z_min) and f.bbox_max[2] == pytest.approx(
            found.z_max
        )
        rooms = oracle_map.regions_on_floor(found.index)
        assert {r.id for r in rooms} == set(oracle_map.neighbors(f.id, "floor_region"))
        for r in rooms:
            centre = np.asarray(r.bbox_center[:2])
            assert np.all(f.bbox_min[:2] <= centre) and np.all(centre <= f.bbox_max[:2])


def test_each_room_is_one_region_vertex_on_its_polygons_storey(
    building: Building, oracle_map: TopoMap
) -> None:
    storey_of_room = {rid: f.index for f in building.truth.floors for rid in f.regions}
    regions = oracle_map.regions()
    assert sorted(r.layout_id for r in regions) == sorted(storey_of_room)  # type: ignore[type-var]
    for r in regions:
        assert r.floor == storey_of_room[r.layout_id]  # type: ignore[index]
    # names are unique across the building, as the whole layout names its rooms
    names = building.gt.regions.names()
    assert [r.name for r in regions] == [names[r.layout_id] for r in regions]  # type: ignore[index]
    assert len({r.name for r in regions}) == len(regions)


def test_stairs_join_both_storeys_and_open_into_their_rooms(
    building: Building, oracle_map: TopoMap
) -> None:
    (stairs,) = oracle_map.stairs()
    (truth,) = building.truth.stairs
    assert stairs.floors == [0, 1] and stairs.floor == 0
    floor_ids = [f.id for f in oracle_map.floor_vertices()]
    assert oracle_map.neighbors(stairs.id, "stairs_floor") == floor_ids
    rooms = [oracle_map.vertex(n) for n in oracle_map.neighbors(stairs.id, "stairs_region")]
    assert sorted((r.floor, r.layout_id) for r in rooms) == [  # type: ignore[type-var]
        (0, truth.regions[0]),
        (1, truth.regions[1]),
    ]
    # the box spans the climb from one floor to the next over the true footprint
    lo, hi = np.asarray(truth.box_min), np.asarray(truth.box_max)
    assert stairs.bbox_min[2] == pytest.approx(lo[2], abs=0.05)
    assert stairs.bbox_max[2] == pytest.approx(hi[2], abs=0.05)
    inter = np.minimum(hi[:2], stairs.bbox_max[:2]) - np.maximum(lo[:2], stairs.bbox_min[:2])
    assert np.prod(np.maximum(inter, 0)) > 0.5 * np.prod(hi[:2] - lo[:2])


def test_entrances_and_objects_stay_on_their_storey(
    building: Building, oracle_map: TopoMap
) -> None:
    entrances = oracle_map.entrances()
    assert entrances
    for e in entrances:
        a, b = (oracle_map.vertex(r) for r in e.regions)
        assert a.floor == b.floor == e.floor
    objects = oracle_map.objects()
    assert {o.floor for o in objects} == {0, 1}
    for o in objects:
        assert building.floors.floor_of(np.array([o.bbox_center]))[0] == o.floor
        room = oracle_map.region_of_object(o.id)
        assert room is None or room.floor == o.floor


def test_the_building_evaluation_reports_per_storey(
    building: Building, oracle_map: TopoMap
) -> None:
    ev = evaluate_floor_map(oracle_map, building.gt, scan=building.scan)
    assert ev["floor_vertices"] == ev["storeys"] == 2
    assert ev["stairs_vertices"] == ev["stairs"] == 1
    assert ev["stairs_found"] == ev["stairs_rooms_right"] == 1.0
    assert ev["region_floors_right"] == 1.0 and ev["entrances_across_storeys"] == 0
    assert set(ev["per_floor"]) == {0, 1}
    for k, per in ev["per_floor"].items():
        assert per["one_vertex_per_room"] == 1.0, ev["failures"]
        assert per["entrance_recall"] >= 0.75, ev["failures"]
        assert per["counts"]["gt_regions"] == len(building.truth.floors[k].regions)


def test_storey_frames_and_grids(building: Building) -> None:
    frames = storey_frames(building.scan, building.floors, range(len(building.scan)))
    assert sorted(i for f in frames for i in f) == list(range(len(building.scan)))
    truth = np.array(building.truth.frame_floor)
    off = np.array(building.truth.frame_stairs) < 0
    for k, mine in enumerate(frames):
        mine_off = [i for i in mine if off[i]]
        assert mine_off and np.all(truth[mine_off] == k)
    # each storey's grid: free where its true grid is free, far more than chance
    for k, grid in enumerate(building.grids):
        true = building.gt.floor_occupancy[k]  # type: ignore[index]
        free = np.argwhere(grid.cells == FREE)
        xy = grid.cell_to_world(free[:, ::-1])
        c = true.world_to_cell(xy)
        ok = true.inside(c)
        agree = np.mean(true.cells[c[ok, 1], c[ok, 0]] == FREE)
        assert ok.mean() > 0.9 and agree > 0.9


def test_a_version_2_document_of_the_building_loads_as_one_storey(oracle_map: TopoMap) -> None:
    doc = oracle_map.to_dict()
    drop = {v["id"] for v in doc["vertices"] if v["node_type"] in ("floor", "stairs")}
    doc["schema_version"] = 2
    doc["vertices"] = [v for v in doc["vertices"] if v["id"] not in drop]
    for v in doc["vertices"]:
        v.pop("floor"), v.pop("floors")
    doc["edges"] = [e for e in doc["edges"] if not {e["start_node"], e["end_node"]} & drop]
    old = TopoMap.from_dict(json.loads(json.dumps(doc)))
    assert old.floor_vertices() == [] and old.floor_count == 1
    assert len(old.regions_on_floor(0)) == len(old.regions()) == 10
    assert old.counts()["entrance"] == oracle_map.counts()["entrance"]


@pytest.fixture(scope="module")
def built_scene(building: Building, tmp_path_factory: pytest.TempPathFactory) -> SceneStore:
    """The building built by the real pipeline (the short training of scene "small")."""
    from tests.scenes import building_store

    return SceneStore(building_store(tmp_path_factory) / "store")


def test_the_bundle_keeps_a_grid_per_storey_and_the_scene_reads_them(
    building: Building, built_scene: SceneStore
) -> None:
    from topofield.scene import Scene

    bundle = built_scene.open("b2")
    assert bundle.has(FLOORS_FILE)
    for k in range(2):
        assert all(bundle.has(name) for name in floor_occupancy_files(k))
    scene = Scene.load(built_scene, "b2", defer_encoders=True)
    assert scene.floors is not None and scene.floor_count == 2
    assert [f.index for f in scene.floors.floors] == [0, 1]
    assert len(scene.floors.stairs) == 1
    grids = scene.occupancies
    assert len(grids) == 2 and scene.occupancy is not None
    assert np.array_equal(scene.occupancy.cells, grids[0].cells)  # old readers: the lowest
    assert not np.array_equal(grids[0].cells, grids[1].cells)
    assert scene.occupancy_of(1) is grids[1]
    with pytest.raises(InputError, match="2 storey"):
        scene.occupancy_of(2)
    assert scene.topomap is not None
    assert [f.name for f in scene.topomap.floor_vertices()] == ["floor 1", "floor 2"]
    assert len(scene.topomap.stairs()) == 1


def test_the_locator_answers_each_storey_from_its_rooms(
    building: Building, built_scene: SceneStore
) -> None:
    from topofield.scene import Scene

    scene = Scene.load(built_scene, "b2", defer_encoders=True)
    layout = building.gt.regions
    pts, want = [], []
    for f in building.truth.floors:
        for rid in f.regions:
            lo, hi = layout[rid].bounds
            p = np.array([*(0.5 * (lo + hi)), f.floor_z + 1.0])
            if layout.region_of(p[None])[0] == rid:  # the box centre lies in the room
                pts.append(p)
                want.append(rid)
    assert len(set(want) & set(building.truth.floors[0].regions)) >= 3
    assert len(set(want) & set(building.truth.floors[1].regions)) >= 3
    answer = scene.region_locator().locate(np.array(pts))
    assert answer.region_id is not None
    assert answer.region_id.tolist() == want
    assert answer.label == [layout[r].label for r in want]
    # the same (x, y) one storey up is another room: the answer follows the height
    up = np.array(pts[0]) + np.array([0.0, 0.0, building.truth.floors[1].floor_z])
    (other,) = scene.region_locator().locate(up[None]).region_id.tolist()  # type: ignore[union-attr]
    assert other in building.truth.floors[1].regions and other == layout.region_of(up[None])[0]


def test_the_scene_is_evaluated_per_storey(building: Building, built_scene: SceneStore) -> None:
    from topofield.evaluation.floor_map import evaluate_storeys
    from topofield.evaluation.metrics import held_out_points
    from topofield.scene import Scene

    scene = Scene.load(built_scene, "b2", defer_encoders=True)
    pts, rid, _ = held_out_points(building.scan, scene.manifest.scan.test_frames)
    ev = evaluate_storeys(
        scene.query, scene.region_locator(), building.scan, building.gt, scene.topomap, (pts, rid)
    )
    assert ev["floor_vertices"] == ev["storeys"] == 2
    assert ev["stairs_vertices"] == ev["stairs"] == 1 and ev["stairs_found"] == 1.0
    assert ev["entrances_across_storeys"] == 0 and ev["region_floors_right"] == 1.0
    for k in (0, 1):
        per = ev["per_floor"][k]
        assert per["one_vertex_per_room"] == 1.0, ev["failures"]
        assert per["points"] > 1000 and per["accuracy"] > 0.8
        # the layout answers in the rooms' free space above the storey's own floor
        heights = per["free_space"]["heights"]
        assert min(h["answer"] for h in heights.values()) > 0.95, heights
        assert per["free_space"]["floor"] == building.truth.floors[k].floor_z


def test_retrieval_filters_by_node_type_and_floor(oracle_map: TopoMap) -> None:
    from topofield.topomap.retrieval import VertexFilter, find_vertices

    def ids(**kw: object) -> list[int]:
        return [h.vertex.id for h in find_vertices(oracle_map, VertexFilter(**kw))]  # type: ignore[arg-type]

    assert ids(node_type="floor") == [f.id for f in oracle_map.floor_vertices()]
    assert ids(node_type="stairs") == [s.id for s in oracle_map.stairs()]
    for k in (0, 1):
        assert ids(node_type="region", floor=k) == [r.id for r in oracle_map.regions_on_floor(k)]
        on = ids(floor=k)
        assert oracle_map.stairs()[0].id in on  # the stairs reach both storeys
        assert all(
            oracle_map.floor_of_vertex(v) == k for v in on if v not in ids(node_type="stairs")
        )
    assert VertexFilter(floor=1).key() != VertexFilter().key() == VertexFilter(floor=None).key()
    with pytest.raises(InputError, match="floor must be"):
        find_vertices(oracle_map, VertexFilter(floor=-1))


def test_a_building_map_renders_whole_and_per_storey(
    building: Building, oracle_map: TopoMap
) -> None:
    import io

    from PIL import Image

    from topofield.topomap.render import render_topomap_png

    pngs = [render_topomap_png(oracle_map, building.grids[0], dpi=40)]
    pngs += [render_topomap_png(oracle_map, building.grids[k], dpi=40, floor=k) for k in (0, 1)]
    images = [np.asarray(Image.open(io.BytesIO(p)).convert("L")) for p in pngs]
    assert all(im.shape == images[0].shape for im in images)
    assert not np.array_equal(images[1], images[2])  # each storey its own rooms and grid
    assert not np.array_equal(images[0], images[1])  # the whole building draws both
