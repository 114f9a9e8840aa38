"""A building's storeys on the service (issue 27, floors): ``GET .../floors``, one occupancy
grid per storey over HTTP (``?floor=k``) and on ROS 2 (``<ns>/<scene>/floor<k>/occupancy`` and
``.../floor<k>/get_map``: Nav2's one map per floor), a picture per storey."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
import zenoh
import zenoh.ext

from tests.scenes import building_store
from tests.service.live import Live, free_port, serving_store, wait_until
from tests.service.test_ros2 import PUBLISHED, TS, attachment, srv_type, tokens
from topofield.scan.occupancy import FREE, OCCUPIED, OccupancyGrid
from topofield.scene import Scene
from topofield.store import SceneStore
from topofield_client.zenoh import make_config

GRID = "nav_msgs::msg::dds_::OccupancyGrid_/" + PUBLISHED["nav_msgs/msg/OccupancyGrid"]
GET_MAP = "nav_msgs::srv::dds_::GetMap_/" + PUBLISHED["nav_msgs/srv/GetMap"]


def floor_key(k: int, what: str = "occupancy") -> str:
    """rmw_zenoh's key of storey ``k``'s grid topic (or its ``get_map`` service)."""
    return f"0/topofield/b2/floor{k}/{what}/{GRID if what == 'occupancy' else GET_MAP}"


class Served:
    def __init__(self, base: str, scene: Scene, zenoh_endpoint: str) -> None:
        self.base, self.scene, self.zenoh_endpoint = base, scene, zenoh_endpoint

    def get(self, path: str, **params: Any) -> httpx.Response:
        return httpx.get(f"{self.base}/v1/scenes/b2{path}", params=params, timeout=60)


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """The two-storey building served with zenoh and ROS 2 on loopback."""
    root = tmp_path_factory.mktemp("floors-service")
    shutil.copytree(building_store(tmp_path_factory) / "store", root / "store")
    scene = Scene.load(SceneStore(root / "store"), "b2")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with serving_store(
        root,
        zenoh_enabled=True,
        zenoh_listen=[endpoint],
        zenoh_multicast=False,
        ros2_enabled=True,
        preload_scenes=["b2"],
    ) as base:
        yield Served(base, scene, endpoint)


def cells_on_the_wire(grid: OccupancyGrid) -> np.ndarray:
    want = np.full(grid.cells.shape, -1, dtype=np.int8)
    want[grid.cells == FREE] = 0
    want[grid.cells == OCCUPIED] = 100
    return want


def test_floors_lists_each_storey_with_its_rooms_and_the_stairs(served: Served) -> None:
    r = served.get("/floors")
    assert r.status_code == 200, r.text
    doc = r.json()
    scene = served.scene
    assert scene.floors is not None and len(doc["floors"]) == len(scene.floors.floors) == 2
    tm = scene.topomap
    assert tm is not None
    for f, found in zip(doc["floors"], scene.floors.floors, strict=True):
        assert f["index"] == found.index and f["name"] == f"floor {found.index + 1}"
        assert f["floor_z"] == pytest.approx(found.floor_z)
        assert tm.vertex(f["vertex"]).node_type == "floor"
        assert f["regions"], f"storey {f['index']} lists no rooms"
        assert all(tm.vertex(r).floor == f["index"] for r in f["regions"])
    assert sorted(r for f in doc["floors"] for r in f["regions"]) == [r.id for r in tm.regions()]
    assert [s["floors"] for s in doc["stairs"]] == [[0, 1]]
    stairs = tm.vertex(doc["stairs"][0]["vertex"])
    assert stairs.node_type == "stairs" and stairs.floors == [0, 1]


def test_each_storey_has_its_own_grid_over_http(served: Served) -> None:
    scene = served.scene
    assert scene.floors is not None
    tags = set()
    for k in (0, 1):
        grid = scene.occupancy_of(k)
        meta = served.get("/occupancy", floor=k)
        assert meta.status_code == 200, meta.text
        m = meta.json()
        assert (m["floor"], m["width"], m["height"]) == (k, grid.shape[1], grid.shape[0])
        assert m["origin"] == pytest.approx(list(grid.origin))
        assert m["floor_z"] == pytest.approx(scene.floors.floors[k].floor_z)
        png = served.get("/occupancy.png", floor=k)
        assert png.status_code == 200 and png.headers["content-type"] == "image/png"
        assert png.content == grid.to_png_bytes()
        tags.add(png.headers["etag"])
    assert len(tags) == 2  # one representation per storey
    # the storeys' grids differ (each from the points of its own height band)
    assert not np.array_equal(scene.occupancy_of(0).cells, scene.occupancy_of(1).cells)
    # omitted: the lowest storey, as before floors
    assert served.get("/occupancy").json()["floor"] == 0


def test_a_storey_the_scene_lacks_is_404_and_a_negative_one_422(served: Served) -> None:
    for path in ("/occupancy", "/occupancy.png", "/topomap.png"):
        r = served.get(path, floor=2)
        assert r.status_code == 404, (path, r.text)
        assert r.headers["content-type"] == "application/problem+json"
        assert "2 storey(s)" in r.json()["detail"]
        assert served.get(path, floor=-1).status_code == 422


def test_a_picture_per_storey(served: Served) -> None:
    pics = [served.get("/topomap.png", floor=k) for k in (0, 1)]
    assert all(p.status_code == 200 and p.content[:8] == b"\x89PNG\r\n\x1a\n" for p in pics)
    assert pics[0].content != pics[1].content
    assert pics[0].headers["etag"] != pics[1].headers["etag"]
    again = served.get("/topomap.png", floor=1)
    assert again.headers["etag"] == pics[1].headers["etag"]


def test_ros2_publishes_a_grid_per_storey_at_its_floor_height(served: Served) -> None:
    scene = served.scene
    assert scene.floors is not None
    got: dict[int, Any] = {}
    session = zenoh.open(make_config("peer", connect=[served.zenoh_endpoint], multicast=False))
    try:
        for k in (0, 1):
            zenoh.ext.declare_advanced_subscriber(
                session,
                floor_key(k),
                lambda s, k=k: got.setdefault(k, s),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
                subscriber_detection=True,
            )
        wait_until(lambda: len(got) == 2, 30)
        for k, sample in got.items():
            msg = TS.deserialize_cdr(sample.payload.to_bytes(), "nav_msgs/msg/OccupancyGrid")
            grid = scene.occupancy_of(k)
            h, w = grid.shape
            assert (msg.info.width, msg.info.height) == (w, h)
            assert msg.header.frame_id == "map"  # one fixed frame for every storey (REP 105)
            assert msg.info.origin.position.z == pytest.approx(scene.floors.floors[k].floor_z)
            assert np.array_equal(np.asarray(msg.data).reshape(h, w), cells_on_the_wire(grid))
        # the storey's map on request (nav_msgs/srv/GetMap, as Nav2's map server answers)
        reply = wait_until(
            lambda: next(
                iter(
                    session.get(
                        floor_key(1, "get_map"),
                        payload=b"\x00\x01\x00\x00",
                        attachment=attachment(7, b"client-gid-16byt"),
                        target=zenoh.QueryTarget.ALL_COMPLETE,
                        timeout=5,
                    )
                ),
                None,
            ),
            30,
        )
        assert reply.ok is not None
        grid_msg = TS.deserialize_cdr(
            reply.ok.payload.to_bytes(), srv_type("nav_msgs/srv/GetMap", "Response")
        ).map
        assert np.array_equal(
            np.asarray(grid_msg.data).reshape(scene.occupancy_of(1).shape),
            cells_on_the_wire(scene.occupancy_of(1)),
        )
        assert grid_msg.info.origin.position.z == pytest.approx(scene.floors.floors[1].floor_z)
    finally:
        session.close()


def test_the_storeys_topics_are_declared_for_a_building_only(served: Served, live: Live) -> None:
    """The building's node declares ``floor0`` and ``floor1`` entities; scene "small" (one
    storey) none: its one grid stays on ``<ns>/small/occupancy``."""
    for endpoint, scene, want in (
        (served.zenoh_endpoint, "b2", {"floor0", "floor1"}),
        (live.zenoh_endpoint, "small", set()),
    ):
        session = zenoh.open(make_config("peer", connect=[endpoint], multicast=False))
        try:
            ours = f"%topofield%{scene}%occupancy"
            wait_until(
                lambda ours=ours, session=session: any(ours in t for t in tokens(session)), 30
            )
            found = {
                part
                for t in tokens(session)
                for part in t.split("%")
                if part.startswith("floor") and f"%{scene}%" in t
            }
            assert found == want
        finally:
            session.close()
    small = live.state.registry.get("small")
    assert small.floor_count == 1 and small.floors is None
    assert [g.shape for g in small.occupancies] == [small.occupancy.shape]
