"""A scene's region layout over real HTTP: ``GET /v1/scenes/{id}/regions.json`` is the layout
the scene was built with (``ETag``, 304); ``PUT`` refuses bad layouts (self-intersecting,
degenerate, repeated vertices, duplicate ids, blank names, empty z ranges) with 422 problem
documents and changes nothing, saves a good one (a new bundle revision; the sync and async
clients round-trip it), refuses a second edit while the rebuild runs (409), and the rebuild
trains the scene on the saved layout (its region labels are the edited names)."""

from __future__ import annotations

import asyncio
import copy
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.service.live import Live, copy_scene
from topofield.scan.regions import RegionLayout
from topofield_client import AsyncTopoFieldClient, TopoFieldClient
from topofield_client.errors import TopoFieldAPIError

SCENE = "layout-api"


@pytest.fixture(scope="module")
def scene(live: Live, http: httpx.Client) -> Iterator[str]:
    """A copy of scene "small" that the tests may edit and rebuild."""
    copy_scene(live.store, "small", SCENE)
    yield SCENE
    http.delete(f"/v1/scenes/{SCENE}")


def square(x0: float, y0: float, side: float) -> list[list[float]]:
    return [[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side]]


def test_the_layout_is_the_one_the_scene_was_built_with(
    http: httpx.Client, small_scan_dir: Path
) -> None:
    r = http.get("/v1/scenes/small/regions.json")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/json")
    scan = RegionLayout.load(small_scan_dir / "regions.json")
    assert r.json()["regions"] == scan.to_dict()["regions"]
    again = http.get("/v1/scenes/small/regions.json", headers={"If-None-Match": r.headers["etag"]})
    assert again.status_code == 304
    missing = http.get("/v1/scenes/no-such-scene/regions.json")
    assert missing.status_code == 404
    assert missing.headers["content-type"].startswith("application/problem+json")


BOWTIE = [[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 2.0]]
BAD_GEOMETRY = {
    "self-intersecting": BOWTIE,
    "collinear": [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]],
    "repeated vertex": [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]],
    "a vertex on another edge": [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [1.0, 0.0], [0.0, 2.0]],
}


@pytest.mark.parametrize("polygon", BAD_GEOMETRY.values(), ids=list(BAD_GEOMETRY))
def test_bad_polygons_are_422_and_change_nothing(
    http: httpx.Client, polygon: list[list[float]]
) -> None:
    before = http.get("/v1/scenes/small/regions.json")
    body = {"regions": [{"id": 0, "label": "hall", "polygon": polygon}]}
    r = http.put("/v1/scenes/small/regions.json", json=body)
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    problem = r.json()
    assert problem["errors"][0]["loc"] == ["body", "regions", 0, "polygon"]
    assert "hall" in problem["detail"]
    after = http.get("/v1/scenes/small/regions.json")
    assert after.headers["etag"] == before.headers["etag"]


@pytest.mark.parametrize(
    "regions",
    [
        [
            {"id": 0, "label": "a", "polygon": square(0, 0, 1)},
            {"id": 0, "label": "b", "polygon": square(2, 0, 1)},
        ],
        [{"id": 0, "label": "   ", "polygon": square(0, 0, 1)}],
        [{"id": 0, "label": "a", "polygon": [[0.0, 0.0], [1.0, 0.0]]}],
        [{"id": 0, "label": "a", "polygon": square(0, 0, 1), "z_min": 2.0, "z_max": 1.0}],
        [{"id": -1, "label": "a", "polygon": square(0, 0, 1)}],
        [{"id": 0, "label": "a", "polygon": square(0, 0, 1), "colour": "red"}],
        [],
    ],
    ids=[
        "duplicate ids",
        "blank name",
        "two vertices",
        "empty z range",
        "negative id",
        "unknown field",
        "no rooms",
    ],
)
def test_malformed_layouts_are_422(http: httpx.Client, regions: list[dict[str, Any]]) -> None:
    r = http.put("/v1/scenes/small/regions.json", json={"regions": regions})
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    unknown = http.put(
        "/v1/scenes/no-such-scene/regions.json",
        json={"regions": [{"id": 0, "label": "a", "polygon": square(0, 0, 1)}]},
    )
    assert unknown.status_code == 404


def test_saved_layout_round_trips_and_the_rebuild_uses_it(
    live: Live, http: httpx.Client, scene: str
) -> None:
    with TopoFieldClient(live.base_url) as tf:
        layout = tf.region_layout(scene)
        tag = http.get(f"/v1/scenes/{scene}/regions.json").headers["etag"]
        revision = tf.get_scene(scene).revision
        edited = layout.to_update()
        edited.regions[0].label = "reading room"
        x, y = edited.regions[0].polygon[0]
        edited.regions[0].polygon[0] = [x - 0.25, y - 0.125]
        saved = tf.save_region_layout(scene, edited, rebuild=False)
        assert saved.job is None and saved.revision == revision + 1
        assert saved.regions == len(layout.regions)
        back = tf.region_layout(scene)
        assert back.regions[0].label == "reading room"
        assert back.regions[0].polygon == edited.regions[0].polygon
        assert [r.polygon for r in back.regions[1:]] == [r.polygon for r in layout.regions[1:]]
        assert "edited" in back.meta
        assert http.get(f"/v1/scenes/{scene}/regions.json").headers["etag"] != tag
        assert tf.get_scene(scene).revision == revision + 1  # the loaded scene's bundle too

        async def rename_async() -> str:
            async with AsyncTopoFieldClient(live.base_url) as atf:
                doc = (await atf.region_layout(scene)).model_dump(mode="json")
                doc2 = copy.deepcopy(doc)
                doc2["regions"][-1]["label"] = "pantry"
                await atf.save_region_layout(scene, doc2, rebuild=False)
                return (await atf.region_layout(scene)).regions[-1].label

        assert asyncio.run(rename_async()) == "pantry"

        started = tf.save_region_layout(scene, tf.region_layout(scene), max_seconds=1.0)
        assert started.job is not None and started.job.kind == "build"
        with pytest.raises(
            TopoFieldAPIError, match=r"is busy: job \w+ \(build\) is running"
        ) as busy:  # one rebuild at a time
            tf.save_region_layout(scene, tf.region_layout(scene), rebuild=False)
        assert busy.value.status == 409
        job = tf.wait_for_job(started.job.id, timeout=120)
        assert job.state == "succeeded", job.error
        rebuilt = tf.get_scene(scene)
        assert {"reading room", "pantry"} <= set(rebuilt.region_labels)
        assert rebuilt.revision > started.revision
        assert tf.region_layout(scene).regions[0].label == "reading room"
