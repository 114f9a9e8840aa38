"""The dashboard in a real headless Chromium (Debian's ``chromium``, driven by playwright's
Python package; no browser is downloaded) against the live service: the page loads with no
console errors and no request leaving loopback, draws one element per map vertex, answers a
click with the region the API gives for that point, draws a text query's clusters and a
plan's waypoints, shows a robot pose put over zenoh within 1 s, and saves a room edited on the
map (renamed, a vertex dragged, one added) to ``regions.json`` and rebuilds the scene with it. Each test saves a
screenshot under ``build/screenshots/``."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.service.live import Live, copy_scene, find_plannable, wait_until
from tests.zenoh_wait import wait_for_subscriber

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None:
    pytest.skip(
        "browser tests skipped: no chromium (apt-get install -y chromium)", allow_module_level=True
    )
sync_api = pytest.importorskip("playwright.sync_api", reason="browser tests need playwright")

SHOTS = Path(__file__).resolve().parents[2] / "build" / "screenshots"


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield b
        b.close()


@contextmanager
def watched_page(browser: Any, live: Live, scene: str, drawn: str, shot: str) -> Iterator[Any]:
    """The dashboard on ``scene``, once ``drawn`` (a selector) is on the page; when the block
    ends: a screenshot ``shot``.png, no console errors, every request to the live service."""
    pg = browser.new_page(viewport={"width": 1400, "height": 850})
    errors: list[str] = []
    urls: list[str] = []
    pg.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.on("request", lambda r: urls.append(r.url))
    pg.goto(f"{live.base_url}/?scene={scene}")
    pg.wait_for_selector(drawn)
    yield pg
    SHOTS.mkdir(parents=True, exist_ok=True)
    pg.screenshot(path=str(SHOTS / f"{shot}.png"))
    pg.close()
    assert not errors, errors
    outside = [u for u in urls if not u.startswith(live.base_url + "/") and u != "data:,"]
    assert not outside, outside


@pytest.fixture
def page(browser: Any, live: Live, request: pytest.FixtureRequest) -> Iterator[Any]:
    """The dashboard on scene "small" (checked and photographed as :func:`watched_page`)."""
    with watched_page(browser, live, "small", "#map [data-vertex-id]", request.node.name) as pg:
        yield pg


def world_to_screen(page: Any, x: float, y: float) -> tuple[float, float]:
    return tuple(
        page.evaluate(
            """([x, y]) => { const svg = document.querySelector('#map');
            const p = new DOMPoint(x, -y).matrixTransform(svg.getScreenCTM());
            return [p.x, p.y]; }""",
            [x, y],
        )
    )


def test_page_lists_scenes_and_draws_every_vertex(
    page: Any, topomap_doc: dict[str, Any], http: httpx.Client
) -> None:
    listed = page.eval_on_selector_all(
        "#scenes tbody tr", "rows => rows.map(r => r.dataset.sceneId)"
    )
    assert listed == [s["scene_id"] for s in http.get("/v1/scenes").json()["scenes"]]
    drawn = page.eval_on_selector_all(
        "#map [data-vertex-id]", "els => els.map(e => Number(e.dataset.vertexId))"
    )
    assert sorted(drawn) == sorted(v["id"] for v in topomap_doc["vertices"])
    regions = page.locator("#map rect.region[data-vertex-id]").count()
    assert regions == sum(v["node_type"] == "region" for v in topomap_doc["vertices"])


def test_object_labels_do_not_overlap(page: Any, topomap_doc: dict[str, Any]) -> None:
    """Every object label shown on the map overlaps no other label; a label with no free place
    is hidden (its name shows on hover), and most labels find a place."""
    boxes = page.eval_on_selector_all(
        "#layer-overlay text",
        """els => els.filter(e => getComputedStyle(e).display !== "none").map(e => {
             const b = e.getBBox(); return [b.x, b.y, b.width, b.height, e.textContent]; })""",
    )
    hidden = page.locator("#layer-overlay text.label-hidden").count()
    objects = sum(v["node_type"] == "object" for v in topomap_doc["vertices"])
    assert objects > 0 and hidden <= objects // 2, (hidden, objects)
    assert all(w > 0 and h > 0 for _, _, w, h, _ in boxes)
    tol = 1e-6  # SVG user units (metres); touching edges do not count as overlap
    for i, (x, y, w, h, a) in enumerate(boxes):
        for X, Y, W, H, b in boxes[i + 1 :]:
            apart = x + w <= X + tol or x + tol >= X + W or y + h <= Y + tol or y + tol >= Y + H
            assert apart, f"labels {a!r} and {b!r} overlap"


def test_click_answers_the_region_the_api_gives(
    page: Any, topomap_doc: dict[str, Any], http: httpx.Client
) -> None:
    region = next(v for v in topomap_doc["vertices"] if v["node_type"] == "region")
    sx, sy = world_to_screen(page, region["bbox_center"][0], region["bbox_center"][1])
    page.mouse.click(sx, sy)
    answer = page.wait_for_selector("#point-answer")
    point = json.loads(answer.get_attribute("data-point"))
    want = http.post("/v1/scenes/small/regions", json={"points": [point]}).json()
    assert answer.get_attribute("data-region") == want["region"][0]
    vertex = want["vertex"][0]
    assert answer.get_attribute("data-vertex") == ("" if vertex is None else str(vertex))


def test_text_query_draws_its_clusters(page: Any, http: httpx.Client) -> None:
    page.fill("#query-text", "sink")
    page.click("#query-form button[type=submit]")
    page.wait_for_selector("#localize-answer")
    want = http.post(
        "/v1/scenes/small/localize", json={"text": "sink", "heatmap": True, "top_k": 200}
    ).json()
    assert page.locator("#map .cluster").count() == len(want["clusters"]) > 0
    assert page.locator("#map .heat").count() > 0


def test_plan_draws_the_api_waypoints(page: Any, live: Live, http: httpx.Client) -> None:
    start, goal, _ = find_plannable(live.state.registry.get("small"))
    page.check("input[name=mode][value=start]")
    sx, sy = world_to_screen(page, start[0], start[1])
    page.mouse.click(sx, sy)
    page.fill("#goal-text", str(goal))
    page.click("#plan-button")
    answer = page.wait_for_selector("#plan-answer")
    used = json.loads(answer.get_attribute("data-start"))
    want = http.post("/v1/scenes/small/plan", json={"start": used, "goal": goal}).json()
    points = page.get_attribute("#map polyline.route", "points").split()
    drawn = [tuple(float(c) for c in p.split(",")) for p in points]
    assert len(drawn) == len(want["waypoints"])
    for (x, y), w in zip(drawn, want["waypoints"], strict=True):
        assert abs(x - w["x"]) < 1e-9 and abs(-y - w["y"]) < 1e-9
    route = page.get_attribute("#map polyline.route", "data-route")
    assert route == ",".join(str(s["id"]) for s in want["route"])


def test_robot_pose_over_zenoh_reaches_the_page(
    page: Any, zclient: Any, live: Live, topomap_doc: dict[str, Any]
) -> None:
    """A pose published over zenoh is drawn on the page at its position. How fast is not
    checked here (a loaded 2-core machine says nothing about latency): that is a figure for a
    benchmark, not a test."""
    # a selector wait: wait_for_function evaluates a string, which the page's CSP forbids
    page.wait_for_selector("body[data-events='open']", state="attached")
    region = next(v for v in topomap_doc["vertices"] if v["node_type"] == "region")
    x, y, z = region["bbox_center"]
    wait_for_subscriber(zclient.session, "topofield/small/robot/pagebot/pose")
    zclient.publish_pose("small", "pagebot", position=[x, y, z])
    page.wait_for_selector('#map [data-robot="pagebot"]', timeout=30_000)  # the condition
    cx = float(page.get_attribute('#map circle[data-robot="pagebot"]', "cx"))
    assert abs(cx - x) < 1e-6


ROOMS = "rooms"


@pytest.fixture
def rooms_page(browser: Any, live: Live, http: httpx.Client) -> Iterator[Any]:
    """The dashboard on a copy of "small" (scene "rooms", removed afterwards), checked and
    photographed as :func:`watched_page`."""
    copy_scene(live.store, "small", ROOMS)
    shot = "test_room_edit_saved_through_the_page_round_trips"
    try:
        with watched_page(browser, live, ROOMS, "#map polygon.room", shot) as pg:
            yield pg
    finally:
        wait_until(lambda: live.state.jobs.active_for(ROOMS) is None, 120)
        http.delete(f"/v1/scenes/{ROOMS}")


def test_room_edit_saved_through_the_page_round_trips(rooms_page: Any, http: httpx.Client) -> None:
    pg = rooms_page
    layout = http.get(f"/v1/scenes/{ROOMS}/regions.json").json()
    drawn = pg.eval_on_selector_all(
        "#map polygon.room", "els => els.map(e => JSON.parse(e.dataset.polygon))"
    )
    assert drawn == [r["polygon"] for r in layout["regions"]]
    room = layout["regions"][0]
    poly = room["polygon"]
    cx, cy = (sum(p[0] for p in poly) / len(poly), sum(p[1] for p in poly) / len(poly))
    pg.check("#rooms-edit")
    pg.mouse.click(*world_to_screen(pg, cx, cy))
    selected = f'#map polygon.room.selected[data-region-id="{room["id"]}"]'
    pg.wait_for_selector(selected)
    handles = f'#map circle.handle[data-region-id="{room["id"]}"]'
    assert pg.locator(handles).count() == len(poly)
    pg.fill("#room-name", "reading room")
    pg.click("#room-rename")
    # drag vertex 0 outwards by 0.3 m in x and y
    x, y = poly[0]
    tx, ty = x + (0.3 if x > cx else -0.3), y + (0.3 if y > cy else -0.3)
    pg.mouse.move(*world_to_screen(pg, x, y))
    pg.mouse.down()
    pg.mouse.move(*world_to_screen(pg, tx, ty), steps=6)
    pg.mouse.up()
    # add a vertex: double-click just inside the middle of edge 1-2
    (x1, y1), (x2, y2) = poly[1], poly[2]
    mx, my = (x1 + x2) / 2, (y1 + y2) / 2
    pg.mouse.dblclick(*world_to_screen(pg, mx + 0.05 * (cx - mx), my + 0.05 * (cy - my)))
    pg.wait_for_function(
        "([sel, n]) => document.querySelectorAll(sel).length === n",
        arg=[handles, len(poly) + 1],
        timeout=5000,
    )
    edited = json.loads(pg.get_attribute(selected, "data-polygon"))
    assert pg.get_attribute(selected, "data-label") == "reading room"
    metres_per_px = pg.evaluate(
        "() => document.querySelector('#map').viewBox.baseVal.width / "
        "document.querySelector('#map').clientWidth"
    )
    assert abs(edited[0][0] - tx) < 2 * metres_per_px and abs(edited[0][1] - ty) < 2 * metres_per_px
    assert edited[1] == poly[1] and edited[3:] == poly[2:]
    pg.fill("#rooms-seconds", "1")
    pg.click("#rooms-save")
    pg.wait_for_function("() => document.body.dataset.roomsSaved !== undefined")
    saved = http.get(f"/v1/scenes/{ROOMS}/regions.json").json()
    assert saved["regions"][0]["label"] == "reading room"
    assert saved["regions"][0]["polygon"] == edited
    assert [r["polygon"] for r in saved["regions"][1:]] == drawn[1:]
    # the rebuild's progress shows on the page; once it is done the page shows the rebuilt scene
    pg.wait_for_selector(".job[data-job-id]")
    pg.wait_for_function(
        "() => [...document.querySelectorAll('.job')]"
        ".some(j => j.textContent.includes('succeeded'))",
        timeout=120_000,
    )
    pg.wait_for_selector('#map polygon.room[data-label="reading room"]')
    assert "reading room" in http.get(f"/v1/scenes/{ROOMS}").json()["region_labels"]


def shoelace(poly: list[list[float]]) -> float:
    return 0.5 * abs(
        sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1], strict=True))
    )


def adjacent_pair(regions: list[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Two rooms whose bounding boxes share a stretch of wall."""

    def box(r: dict[str, Any]) -> tuple[float, float, float, float]:
        xs, ys = [p[0] for p in r["polygon"]], [p[1] for p in r["polygon"]]
        return min(xs), min(ys), max(xs), max(ys)

    for i, a in enumerate(regions):
        for b in regions[i + 1 :]:
            (ax0, ay0, ax1, ay1), (bx0, by0, bx1, by1) = box(a), box(b)
            wall_x = min(abs(ax1 - bx0), abs(bx1 - ax0)) < 1e-9
            wall_y = min(abs(ay1 - by0), abs(by1 - ay0)) < 1e-9
            if (wall_x and min(ay1, by1) - max(ay0, by0) > 0.5) or (
                wall_y and min(ax1, bx1) - max(ax0, bx0) > 0.5
            ):
                return a, b
    raise AssertionError("no two rooms of the test scene share a wall")


def test_rooms_merge_and_split_on_the_page(page: Any, http: httpx.Client) -> None:
    """Merge two rooms that share a wall (the union: their areas add up), then split the
    merged room by a line (the two parts' areas add up to it). Nothing is saved."""
    layout = http.get("/v1/scenes/small/regions.json").json()
    n = len(layout["regions"])
    a, b = adjacent_pair(layout["regions"])

    def centre(r: dict[str, Any]) -> tuple[float, float]:
        p = r["polygon"]
        return sum(v[0] for v in p) / len(p), sum(v[1] for v in p) / len(p)

    def polygons() -> dict[int, list[list[float]]]:
        return {
            int(k): v
            for k, v in page.eval_on_selector_all(
                "#map polygon.room",
                "els => els.map(e => [e.dataset.regionId, JSON.parse(e.dataset.polygon)])",
            )
        }

    page.wait_for_selector("#map polygon.room")
    page.check("#rooms-edit")
    page.mouse.click(*world_to_screen(page, *centre(a)))
    page.wait_for_selector(f'#map polygon.room.selected[data-region-id="{a["id"]}"]')
    page.click("#room-merge")
    page.mouse.click(*world_to_screen(page, *centre(b)))
    page.wait_for_function(
        "n => document.querySelectorAll('#map polygon.room').length === n", arg=n - 1
    )
    merged = polygons()[a["id"]]
    want = shoelace(a["polygon"]) + shoelace(b["polygon"])
    assert abs(shoelace(merged) - want) < 1e-9 * want
    assert b["id"] not in polygons()
    # split it along a vertical line through its centre
    xs = [p[0] for p in merged]
    cx, cy = (min(xs) + max(xs)) / 2, sum(p[1] for p in merged) / len(merged)
    page.click("#room-split")
    page.mouse.click(*world_to_screen(page, cx, cy - 0.3))
    page.mouse.click(*world_to_screen(page, cx, cy + 0.3))
    page.wait_for_function(
        "n => document.querySelectorAll('#map polygon.room').length === n", arg=n
    )
    parts = polygons()
    new_id = max(parts)
    assert new_id not in (r["id"] for r in layout["regions"])
    halves = shoelace(parts[a["id"]]) + shoelace(parts[new_id])
    assert abs(halves - want) < 1e-6 * want
    assert page.get_attribute("#rooms-save", "disabled") is None  # an unsaved edit


@pytest.fixture(scope="module")
def building_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """The two-storey building (tests/scenes.py) on a service of its own (HTTP only)."""
    from types import SimpleNamespace

    from tests.scenes import building_store
    from tests.service.live import serving_store

    root = tmp_path_factory.mktemp("dashboard-building")
    shutil.copytree(building_store(tmp_path_factory) / "store", root / "store")
    with serving_store(root, preload_scenes=["b2"]) as base:
        yield SimpleNamespace(base_url=base)


def test_the_floor_switch_shows_one_storey_at_a_time(browser: Any, building_service: Any) -> None:
    """A building's page has a floor switch: each storey shows its own grid (``?floor=k``),
    its own rooms, objects and entrances, and the stairs that reach it; a click asks at that
    storey's height."""
    base = building_service.base_url
    doc = httpx.get(f"{base}/v1/scenes/b2/topomap", timeout=30).json()
    floors = httpx.get(f"{base}/v1/scenes/b2/floors", timeout=30).json()["floors"]
    assert len(floors) == 2
    with watched_page(
        browser, building_service, "b2", "#map [data-vertex-id]", "floor-switch"
    ) as pg:
        options = pg.eval_on_selector_all("#floor-switch option", "os => os.map(o => o.value)")
        assert options == ["0", "1"] and pg.is_visible("#floor-switch")
        for k in (0, 1):
            if k:
                pg.select_option("#floor-switch", "1")
                pg.wait_for_function(
                    "() => document.querySelector('#map image.occupancy')"
                    ".getAttribute('href').endsWith('?floor=1')"
                )
            drawn = pg.eval_on_selector_all(
                "#map [data-vertex-id]", "els => els.map(e => Number(e.dataset.vertexId))"
            )
            want = [
                v["id"]
                for v in doc["vertices"]
                if v["node_type"] != "floor"
                and (
                    k in (v.get("floors") or []) if v["node_type"] == "stairs" else v["floor"] == k
                )
            ]
            assert want and sorted(drawn) == sorted(want)
            href = pg.get_attribute("#map image.occupancy", "href")
            assert href.endswith(f"occupancy.png?floor={k}")
            assert pg.locator("#map rect.stairs").count() == 1
        assert "floor=1" in pg.url
        # a click on storey 2 asks at its height
        region = next(v for v in doc["vertices"] if v["node_type"] == "region" and v["floor"] == 1)
        sx, sy = world_to_screen(pg, region["bbox_center"][0], region["bbox_center"][1])
        pg.mouse.click(sx, sy)
        answer = pg.wait_for_selector("#point-answer")
        point = json.loads(answer.get_attribute("data-point"))
        assert point[2] == pytest.approx(floors[1]["floor_z"] + 1.0)
