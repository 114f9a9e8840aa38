"""Every script in ``examples/`` runs as a robot developer would run it, against the live
service (uvicorn + zenoh on loopback), and prints what the API answers for the same question.
Each runs in a subprocess of this interpreter with nothing but its command line."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.service.live import Live, find_plannable
from topofield.scan.formats import read_native
from topofield.scan.synthetic.rosbag import write_scan_bag

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _run(name: str, *args: str, timeout: float = 120) -> str:
    p = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        capture_output=True, text=True, timeout=timeout, cwd="/",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    return p.stdout


def _csv(p: list[float]) -> str:
    return ",".join(map(str, p))


def test_every_example_is_tested_here() -> None:
    here = Path(__file__).read_text()
    names = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert names and all(f'"{n}"' in here for n in names), names


def test_http_sync(live: Live, http: httpx.Client) -> None:
    start, _, text = find_plannable(live.state.registry.get("small"))
    out = _run("http_sync.py", "--url", live.base_url, "--scene", "small", "--at", _csv(start),
               "--text", text)  # fmt: skip
    region = http.post("/v1/scenes/small/regions", json={"points": [start]}).json()["region"][0]
    assert f"region of {start}: {region} " in out
    best = http.post("/v1/scenes/small/localize", json={"text": text, "top_k": 1}).json()
    assert f"score {best['clusters'][0]['score']:.2f}" in out
    plan = http.post("/v1/scenes/small/plan", json={"start": start, "goal": text}).json()
    assert f"route: {len(plan['waypoints'])} waypoints, {plan['length']:.2f} m" in out


def test_http_async(live: Live, http: httpx.Client) -> None:
    regions = live.state.registry.get("small").topomap.regions()
    points = [[float(x) for x in r.bbox_center] for r in regions[:3]]
    args = [a for p in points for a in ("--at", _csv(p))]
    out = _run("http_async.py", "--url", live.base_url, "--scene", "small", *args)
    rest = http.post("/v1/scenes/small/regions", json={"points": points}).json()["region"]
    lines = out.splitlines()
    assert len(lines) == len(points)
    for p, r, line in zip(points, rest, lines, strict=True):
        assert line.startswith(f"{p} -> {r} (confidence "), line


def test_zenoh_query_and_subscription(live: Live, http: httpx.Client) -> None:
    scene = live.state.registry.get("small")
    at = [float(x) for x in scene.topomap.regions()[0].bbox_center]
    cmd = [sys.executable, str(EXAMPLES / "zenoh_query_subscribe.py"), "--connect",
           live.zenoh_endpoint, "--scene", "small", "--at", _csv(at), "--revisions", "1",
           "--listen-seconds", "60"]  # fmt: skip
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        try:
            assert proc.stdout is not None and proc.stderr is not None
            first, subscribed = proc.stdout.readline(), proc.stdout.readline()
            region = http.post("/v1/scenes/small/regions", json={"points": [at]}).json()
            assert first.strip() == f"region of {at}: {region['region'][0]}", first
            assert subscribed.strip() == "subscribed"
            # the service publishes the map (as on every change) until the subscriber has one
            deadline = time.monotonic() + 60
            while proc.poll() is None and time.monotonic() < deadline:
                live.state.bridge.publish_topomap(scene)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(0.2)
            out, err = proc.communicate(timeout=30)
            assert proc.returncode == 0, err
        finally:
            proc.kill()
    revision = http.get("/v1/scenes/small/topomap").json()["meta"]["revision"]
    assert f"map revision {revision}: {len(scene.topomap.vertices)} vertices" in out


def test_ros2_follow_region(live: Live, http: httpx.Client) -> None:
    tm = live.state.registry.get("small").topomap
    a, b = (tm.regions()[i].bbox_center for i in (0, -1))
    out = _run("ros2_follow_region.py", "--connect", live.zenoh_endpoint, "--scene", "small",
               "--robot", "example", "--steps", "2", "--from", _csv(a), "--to", _csv(b),
               timeout=60)  # fmt: skip
    lines = [line for line in out.splitlines() if "->" in line]
    labels = set(http.get("/v1/scenes/small").json()["region_labels"])
    assert lines and all("(vertex" in line for line in lines)
    assert {line.split("-> ")[1].split(" (vertex")[0] for line in lines} <= labels | {"None"}


@pytest.mark.slow
def test_upload_bag_and_build(live: Live, tiny_scan_dir: Path, tmp_path: Path) -> None:
    native = read_native(tiny_scan_dir)
    bag = write_scan_bag(native, tmp_path / "robot.bag", "ros1", "16UC1", "jpeg")
    out = _run("upload_bag_and_build.py", "--url", live.base_url, "--scan", str(bag),
               "--scene-id", "from-example", "--max-seconds", "2", timeout=300)  # fmt: skip
    size = bag.stat().st_size
    assert f"uploaded {size} of {size} bytes" in out
    assert f"rosbag1, {len(native)} frames" in out
    got = httpx.get(f"{live.base_url}/v1/scenes/from-example", timeout=30).json()
    assert f"rooms {', '.join(sorted(got['region_labels']))}" in out
    assert got["region_labels"]  # a bag has no drawn rooms: they are proposed from its depth
    httpx.delete(f"{live.base_url}/v1/scenes/from-example", timeout=30)


def test_mcp_agent(live: Live, http: httpx.Client) -> None:
    pytest.importorskip("mcp")
    start, _, text = find_plannable(live.state.registry.get("small"))
    out = _run("mcp_agent.py", "--url", f"{live.base_url}/mcp", "--scene", "small",
               "--at", _csv(start), "--text", text)  # fmt: skip
    rest = http.post("/v1/scenes/small/regions", json={"points": [start]}).json()
    assert f"region_at {start}: {rest['region'][0]} (vertex {rest['vertex'][0]})" in out
    hits = http.post("/v1/scenes/small/topomap/search", json={"text": text, "limit": 5}).json()
    assert f"locate {text!r}: vertex {hits['hits'][0]['id']}" in out
    assert "region_at" in out.split("tools:")[1] and out.startswith("server topofield ")
