"""``POST /v1/scenes/{id}/plan`` in a two-storey building (issue 27): a plan between storeys
answers waypoints with their ``floor`` and the stairs they climb; a text goal may name a
storey, a storey the building lacks is a problem document."""

from __future__ import annotations

import itertools
from pathlib import Path

import httpx
import pytest

from tests.service.live import serving_store
from tests.topomap.test_floor_planning import built_building
from topofield_client.models import PlanResult


@pytest.fixture(scope="module")
def building_base(tmp_path_factory: pytest.TempPathFactory):
    """A service over a store holding the built building, scene "b2"; yields its base URL."""
    _, root = built_building(tmp_path_factory)
    with serving_store(Path(root)) as base:
        yield base


def test_a_plan_across_floors_answers_waypoints_with_their_floor(building_base: str) -> None:
    with httpx.Client(base_url=building_base, timeout=120) as http:
        doc = http.get("/v1/scenes/b2/topomap").json()
        regions = [v for v in doc["vertices"] if v["node_type"] == "region"]
        (stairs,) = [v for v in doc["vertices"] if v["node_type"] == "stairs"]
        low = next(r for r in regions if r["floor"] == 0)
        high = next(r for r in regions if r["floor"] == 1)
        r = http.post("/v1/scenes/b2/plan", json={"start": low["id"], "goal": high["id"]})
        assert r.status_code == 200, r.text
        res = PlanResult.model_validate(r.json())
        assert stairs["id"] in [s.id for s in res.route]
        floors = [w.floor for w in res.waypoints]
        assert floors[0] == 0 and floors[-1] == 1 and floors == sorted(floors)
        climb = [w for w in res.waypoints if w.stairs == stairs["id"]]
        assert climb and all(b.z > a.z for a, b in itertools.pairwise(climb))
        assert res.goal_vertex == high["id"]
        # a text goal naming a storey; the start a position on the upper storey (its z)
        name = high.get("name") or high["class"]
        start = [*high["bbox_center"][:2], high["bbox_center"][2]]
        down = http.post(
            "/v1/scenes/b2/plan", json={"start": start, "goal": f"{low['class']} downstairs"}
        )
        assert down.status_code == 200, down.text
        body = down.json()
        assert body["goal_match"]["floor"] == 0 and body["waypoints"][-1]["floor"] == 0
        assert body["waypoints"][0]["floor"] == 1, name
        bad = http.post(
            "/v1/scenes/b2/plan", json={"start": low["id"], "goal": "kitchen on floor 7"}
        )
        assert bad.status_code == 422, bad.text
        assert bad.headers["content-type"].startswith("application/problem+json")
        assert "the scene has 2 floors" in bad.json()["detail"]
