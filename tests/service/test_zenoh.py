"""The zenoh bridge of the live service, from a second peer on loopback (multicast off):
every queryable, its errors, map publication after a frames update, robot pose -> region."""

from __future__ import annotations

import base64
import json
import threading
from pathlib import Path
from typing import Any

import httpx
import pytest
import zenoh

from tests.service.live import (
    MAX_POINTS,
    Live,
    find_plannable,
    frames_payload,
    free_port,
    wait_until,
)
from tests.zenoh_wait import wait_for_scenes, wait_for_subscriber
from topofield_client.errors import (
    InvalidInputError,
    NotFoundError,
    PayloadTooLargeError,
    PlanningFailedError,
)
from topofield_client.models import RegionResult, RobotRegion, TopoMapPublic


def test_declared_scenes(live: Live) -> None:
    assert "small" in live.state.bridge.scenes()


def test_regions_and_objects_match_http(
    zclient: Any, http: httpx.Client, topomap_doc: dict[str, Any]
) -> None:
    pts = [v["bbox_center"] for v in topomap_doc["vertices"]][:5]
    z = zclient.regions("small", pts)
    h = http.post("/v1/scenes/small/regions", json={"points": pts}).json()
    assert z.model_dump() == RegionResult.model_validate(h).model_dump()
    assert z.region == h["region"] and z.probabilities == h["probabilities"]
    zo = zclient.objects("small", pts)
    assert zo.object == http.post("/v1/scenes/small/objects", json={"points": pts}).json()["object"]


def test_localize_text_and_image(zclient: Any, small_scan_dir: Path) -> None:
    t = zclient.localize_text("small", "bed in the bedroom", top_k=16, heatmap=True)
    assert t.kind == "text" and len(t.points) == 16 and t.heatmap is not None
    png = (small_scan_dir / "rgb" / "000003.png").read_bytes()
    i = zclient.localize_image("small", png, top_k=8)
    assert i.kind == "image" and len(i.points) == 8 and i.view_region is not None


def test_topomap_both_formats(zclient: Any, http: httpx.Client) -> None:
    tm = zclient.topomap("small")
    assert isinstance(tm, TopoMapPublic)
    served = http.get("/v1/scenes/small/topomap").json()
    assert [v.id for v in tm.vertices] == [v["id"] for v in served["vertices"]]
    nl = zclient.topomap_node_link("small")
    assert {n["id"] for n in nl["nodes"]} == {v.id for v in tm.vertices}
    via_param = zclient.session.get("topofield/small/topomap?format=node-link", timeout=10)
    assert "links" in json.loads(next(iter(via_param)).ok.payload.to_bytes())


def test_plan_and_its_errors(zclient: Any, live: Live, topomap_doc: dict[str, Any]) -> None:
    start, goal, text = find_plannable(live.state.registry.get("small"))
    route = zclient.plan("small", start, goal)
    assert route.goal_vertex == goal and route.waypoints and route.length >= 0
    assert zclient.plan("small", start, text).goal_match is not None
    start = next(v for v in topomap_doc["vertices"] if v["node_type"] == "region")["bbox_center"]
    with pytest.raises(PlanningFailedError, match="goal vertex 99999 is not in the map") as err:
        zclient.plan("small", start, 99999)
    assert err.value.status == 422 and err.value.reason == "unknown_target"
    with pytest.raises(
        InvalidInputError, match=r"goal\.constrained-str: String should match pattern"
    ):
        zclient.plan("small", start, " ")


def test_errors_reply_and_the_queryable_survives(zclient: Any) -> None:
    with pytest.raises(
        InvalidInputError, match=r"points\.0\.0: Input should be a finite number"
    ) as err:
        zclient.regions("small", [[float("nan"), 0.0, 1.0]])  # json.dumps writes NaN
    assert "points.0.0" in err.value.detail and "finite" in err.value.detail
    with pytest.raises(InvalidInputError, match=r"points\.0: List should have at least 3 items"):
        zclient.regions("small", [[1.0, 2.0]])
    with pytest.raises(PayloadTooLargeError, match="too many points: 5001 > 5000"):
        zclient.regions("small", [[0.0, 0.0, 0.0]] * (MAX_POINTS + 1))
    raw = zclient.session.get("topofield/small/regions", payload=b"{not json", timeout=10)
    reply = next(iter(raw))
    assert reply.err is not None
    problem = json.loads(reply.err.payload.to_bytes())  # the problem itself, as HTTP's body
    assert problem["status"] == 422 and problem["type"].startswith("urn:topofield:problem:")
    assert str(reply.err.encoding) == "application/problem+json"
    assert zclient.regions("small", [[1.0, 1.0, 1.0]]).region  # still serving


def test_an_unknown_scene_is_a_404_at_once(live: Live, http: httpx.Client) -> None:
    """A query for a scene nobody serves gets the 404 problem HTTP gives (the catch-all
    queryable under the prefix), not a wait for the timeout; served scenes answer as before."""
    from topofield_client.zenoh import ZenohTopoFieldClient

    rest = http.post("/v1/scenes/no-such-scene/regions", json={"points": [[0, 0, 0]]}).json()
    with ZenohTopoFieldClient(connect=[live.zenoh_endpoint], timeout=30.0) as z:
        wait_for_scenes(z.session, live.state.bridge.scenes(), live.settings.zenoh_prefix)
        for resource in ("regions", "graph/vertices", "anything/else"):
            with pytest.raises(NotFoundError, match="no scene 'no-such-scene'") as err:
                z.get_json("no-such-scene", resource, {"points": [[0.0, 0.0, 0.0]]})
            assert err.value.status == 404 and err.value.problem.type == rest["type"]
        replies = list(z.session.get("topofield/small/regions", payload=b'{"points": [[1, 1, 1]]}',
                                     timeout=30))  # fmt: skip
        assert len(replies) == 1 and replies[0].ok is not None  # the catch-all stays quiet


def test_robot_pose_gets_its_region(
    zclient: Any, http: httpx.Client, live: Live, topomap_doc: dict[str, Any]
) -> None:
    region = next(v for v in topomap_doc["vertices"] if v["node_type"] == "region")
    x, y, z = region["bbox_center"]
    answers: list[RobotRegion] = []
    errors: list[Any] = []
    got = threading.Event()

    def on_region(a: RobotRegion) -> None:
        answers.append(a)
        if len(answers) >= 2:
            got.set()

    zclient.subscribe_region("small", "r2d2", on_region)
    err_sub = zclient.session.declare_subscriber(
        "topofield/small/robot/r2d2/error",
        lambda s: errors.append(json.loads(s.payload.to_bytes())),
    )
    try:
        # the service knows both subscriptions, and this peer the service's pose subscriber
        service: zenoh.Session = live.state.bridge.session
        for what in ("region", "error"):
            wait_for_subscriber(service, f"topofield/small/robot/r2d2/{what}")
        wait_for_subscriber(zclient.session, "topofield/small/robot/r2d2/pose")
        zclient.publish_pose("small", "r2d2", position=[x, y, z], stamp=1.5)
        assert wait_until(lambda: answers, 20)
        zclient.publish_pose(
            "small", "r2d2", pose=[1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, z, 0, 0, 0, 1], stamp=2.5
        )
        assert got.wait(20)
        expected = http.post("/v1/scenes/small/regions", json={"points": [[x, y, z]]}).json()
        first = answers[0]
        assert first.robot == "r2d2" and first.stamp == 1.5 and first.position == [x, y, z]
        assert first.region == expected["region"][0] and first.vertex == expected["vertex"][0]
        assert answers[1].stamp == 2.5 and answers[1].region == first.region
        # a malformed pose is answered on the error key, and poses keep being answered
        zclient.session.put("topofield/small/robot/r2d2/pose", b'{"position": [1, 2]}')
        assert wait_until(lambda: errors, 20)[0]["status"] == 422
        zclient.publish_pose("small", "r2d2", position=[x, y, z], stamp=3.5)
        assert wait_until(lambda: any(a.stamp == 3.5 for a in answers), 20)
    finally:
        err_sub.undeclare()


def test_frames_update_is_saved_and_published(
    zclient: Any, http: httpx.Client, live: Live, small_scan_dir: Path
) -> None:
    maps: list[TopoMapPublic] = []
    zclient.subscribe_topomap("small", maps.append)
    wait_for_subscriber(live.state.bridge.session, "topofield/small/topomap")
    before = http.get("/v1/scenes/small").json()["revision"]
    before_map = http.get("/v1/scenes/small/topomap").json()["meta"]
    frames, labels = frames_payload(small_scan_dir, [1, 3, 5, 7, 9, 11])
    r = http.post("/v1/scenes/small/frames", json={"frames": frames, "instance_labels": labels})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["kind"] == "update"
    done = wait_until(
        lambda: (
            (j := http.get(f"/v1/jobs/{job['id']}").json())["state"] in ("succeeded", "failed")
            and j
        ),
        120,
    )
    assert done["state"] == "succeeded", done
    result = done["result"]
    assert result["frames"] == 6 and result["revision"] == before + 1
    # saved into the bundle (a new revision on disk) ...
    manifest = json.loads((live.store / "small" / "manifest.json").read_text())
    on_disk = json.loads((live.store / "small" / "topomap.json").read_text())
    assert manifest["revision"] == before + 1
    assert on_disk["meta"]["frames_seen"] == before_map["frames_seen"] + 6
    # ... served ...
    served = http.get("/v1/scenes/small/topomap").json()
    assert served["meta"]["frames_seen"] == before_map["frames_seen"] + 6
    assert http.get("/v1/scenes/small").json()["revision"] == before + 1
    # ... and published
    assert wait_until(lambda: maps, 10)
    assert maps[-1].meta.frames_seen == before_map["frames_seen"] + 6


def test_frames_bad_input(http: httpx.Client, small_scan_dir: Path) -> None:
    frames, labels = frames_payload(small_scan_dir, [1])
    f = frames[0]
    bad = [
        {**f, "pose": [float("nan")] * 16},
        {**f, "pose": [2.0] * 16},
        {**f, "pose": [1.0] * 15},
        {**f, "rgb_base64": base64.b64encode(b"not an image").decode()},
        {**f, "depth_base64": f["rgb_base64"]},  # colour is not uint16 depth
        {**f, "intrinsics": {**f["intrinsics"], "width": 999}},
    ]
    for frame in bad:
        body = json.dumps({"frames": [frame], "instance_labels": labels})  # NaN tokens too
        r = http.post(
            "/v1/scenes/small/frames", content=body, headers={"content-type": "application/json"}
        )
        assert r.status_code == 422, (r.text, frame.get("pose"))
    r = http.post("/v1/scenes/small/frames", json={"frames": [f], "instance_labels": {"x": "sofa"}})
    assert r.status_code == 422
    assert http.post("/v1/scenes/small/frames", json={"frames": []}).status_code == 422


def test_bridge_opens_its_session_with_multicast_off(
    live: Live, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The config the bridge hands to ``zenoh.open`` (read back from zenoh), for a service
    whose settings leave multicast scouting at its default."""
    from topofield_service.registry import SceneRegistry, ServiceStore
    from topofield_service.settings import Settings
    from topofield_service.zenoh_bridge import ZenohBridge

    assert not live.state.bridge.session.is_closed()
    opened: list[zenoh.Config] = []
    real_open = zenoh.open

    def spy(config: zenoh.Config) -> zenoh.Session:
        opened.append(config)
        return real_open(config)

    monkeypatch.setattr(zenoh, "open", spy)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = Settings(store_path=tmp_path / "s", zenoh_enabled=True, zenoh_listen=[endpoint])
    store = ServiceStore(settings.store_path)
    registry = SceneRegistry(store, live.state.registry.pool)
    bridge = ZenohBridge(settings, store, registry, live.state.limits, live.state.executor)
    bridge.start()
    try:
        assert bridge.session is not None and not bridge.session.is_closed()
        (config,) = opened
        # zenoh's own reading of the config the session was opened with
        assert json.loads(config.get_json("scouting/multicast/enabled")) is False
        assert json.loads(config.get_json("listen/endpoints")) == [endpoint]
        assert json.loads(config.get_json("mode")) == "peer"
    finally:
        bridge.close()
