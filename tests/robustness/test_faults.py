"""Faults, nothing lost:

- ``topofield serve`` killed with SIGKILL in the middle of a rebuild: after a restart the job
  reads failed (never running forever) and the old bundle of the scene still answers;
- a kill at random moments of ``SceneStore.update_files`` (what a map update writes with):
  every bundle left behind verifies and holds one revision;
- the LLM edge validator's server answering a little, then going away mid-build: the build
  succeeds, and the edges record the fallback to the prior;
- zenoh peers going away: a client peer killed with SIGKILL, a new one connecting; a router
  the service is a client of going away and coming back (the session reconnects).
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import httpx
import pytest
import zenoh

from tests.forked import forking
from tests.robustness.service import (
    REPO,
    STATS,
    TOKEN,
    Served,
    serve_log,
    serve_process,
    start_service,
)
from tests.service.live import free_port, wait_until
from tests.zenoh_wait import wait_for_scenes
from topofield.store import SceneStore
from topofield_client.errors import TopoFieldTimeoutError
from topofield_client.zenoh import ZenohTopoFieldClient, make_config
from topofield_service.jobs import INTERRUPTED

SCENE = "small"
TINY = {"seed": 2, "rooms": 4, "frames": 12, "width": 64, "height": 48}


# --- a service process killed mid-build -----------------------------------------------------
def test_sigkill_during_a_rebuild_keeps_the_old_bundle(scene_store: Path, tmp_path: Path) -> None:
    import shutil

    store = tmp_path / "store"
    shutil.copytree(scene_store, store)
    old = SceneStore(store).open(SCENE).manifest["revision"]
    port = free_port()
    # with a token and debug logs (uvicorn's access log included): the token must not show
    env = {"TOPOFIELD_API_TOKEN": TOKEN}
    proc = serve_process(store, port, env=env, log_level="debug")
    first_log = serve_log(store, port)
    base = f"http://127.0.0.1:{port}"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    try:
        with httpx.Client(base_url=base, timeout=30, headers=auth) as http:
            body = {
                "scene_id": SCENE,
                "synthetic": TINY,
                "build": {"max_seconds": 120, "evaluate": False},
                "replace": True,
            }
            r = http.post("/v1/scenes", json=body)
            assert r.status_code == 202, r.text
            job_id = r.json()["id"]
            wait_until(lambda: http.get(f"/v1/jobs/{job_id}").json()["stage"] == "train", 120)
            during = http.post(f"/v1/scenes/{SCENE}/regions", json={"points": [[1, 1, 1]]})
            assert during.status_code == 200 and during.json()["revision"] == old
            time.sleep(random.Random(3).uniform(0.2, 1.0))  # somewhere inside training
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    assert proc.returncode == -signal.SIGKILL
    record = json.loads((store / ".jobs" / f"{job_id}.json").read_text())
    assert record["state"] == "running"  # what the killed process left

    port = free_port()
    proc = serve_process(store, port, env=env)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as http:
            job = http.get(f"/v1/jobs/{job_id}").json()
            assert job["state"] == "failed" and job["error"] == INTERRUPTED, job
            assert job["finished"] is not None
            scene = http.get(f"/v1/scenes/{SCENE}").json()
            assert scene["revision"] == old and scene["active_job"] is None
            q = http.post(f"/v1/scenes/{SCENE}/regions", json={"points": [[1, 1, 1]]})
            assert q.status_code == 200 and q.json()["revision"] == old and q.json()["region"]
            assert http.get(f"/v1/scenes/{SCENE}/topomap").json()["vertices"]
    finally:
        proc.terminate()
        proc.wait(30)
    SceneStore(store).open(SCENE, verify=True)
    assert not [p.name for p in store.iterdir() if ".new-" in p.name or ".old-" in p.name]
    logs = first_log.read_text(errors="replace") + serve_log(store, port).read_text()
    assert "POST /v1/scenes" in logs  # the access log was on
    assert TOKEN not in logs
    STATS["SIGKILL of topofield serve mid-build"] += 1


# --- kill during update_files ---------------------------------------------------------------
UPDATER = textwrap.dedent(
    """
    import sys
    from topofield.store import SceneStore

    def child():
        store = SceneStore(sys.argv[2])
        rev = 0
        while True:
            rev += 1
            store.update_files("scene", {"topomap.json": str(rev).encode() * 5000},
                               {"generation": rev})
            print(rev, flush=True)
    """
)


def test_sigkill_during_update_files_never_leaves_a_mixed_bundle(tmp_path: Path) -> None:
    """update_files copies the files it keeps (a field of a few MB here) beside the one it
    replaces; its process killed at random moments (22 processes, each SIGKILLed 0-0.12 s
    after its first revision: tests/forked.py), the bundle is always one whole revision."""
    store_dir = tmp_path / "store"
    field = os.urandom(3_000_000)
    SceneStore(store_dir).write(
        "scene", {"field.bin": field, "topomap.json": b"0"}, {"generation": 0}
    )
    rng = random.Random(11)
    kills, generations = 0, set()
    with forking(UPDATER, str(store_dir)) as kill_after:
        for _ in range(22):
            kill_after(rng.uniform(0.0, 0.12))
            kills += 1
            bundle = SceneStore(store_dir).open("scene", verify=True)  # recovery runs here
            gen = bundle.manifest["generation"]
            assert bundle.read_bytes("field.bin") == field
            expected = str(gen).encode() * 5000 if gen else b"0"
            assert bundle.read_bytes("topomap.json") == expected
            generations.add(gen)
    assert kills >= 20 and len(generations) > 1
    assert [p.name for p in store_dir.iterdir()] == ["scene"]
    STATS["SIGKILL during update_files"] += kills


# --- the LLM validator's server going away --------------------------------------------------
class ChatServer:
    """An OpenAI-compatible ``/v1/chat/completions`` server on loopback that keeps every edge it
    is asked about for ``answers`` requests, then drops the next request without an answer and
    goes away (connections refused from then on)."""

    def __init__(self, answers: int) -> None:
        self.answers = answers
        self.requests = 0
        self.answered = 0
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:  # quiet
                pass

            def do_POST(self) -> None:
                body = json.loads(self.rfile.read(int(self.headers["content-length"])))
                outer.requests += 1
                if outer.answered >= outer.answers:
                    self.close_connection = True
                    threading.Thread(target=outer.go_away, daemon=True).start()
                    return  # no response: the server dies mid-request
                assert self.path == "/v1/chat/completions" and body["model"] == "tiny-llm"
                edges = json.loads(body["messages"][-1]["content"])["candidate_edges"]
                decisions = [
                    {
                        "id": e["id"],
                        "relationship": e["relationship"],
                        "position_relation": "a near b",
                        "caption": "an LLM said so",
                    }
                    for e in edges
                ]
                content = json.dumps(decisions)
                reply = {"choices": [{"message": {"role": "assistant", "content": content}}]}
                data = json.dumps(reply).encode()
                self.send_response(200)
                self.send_header("content-type", "application/json")
                self.send_header("content-length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)
                outer.answered += 1

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.gone = threading.Event()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/v1"

    def go_away(self) -> None:
        """Stop serving and close the listening socket: connections are refused from now."""
        self.server.shutdown()
        self.server.server_close()
        self.gone.set()

    def __enter__(self) -> ChatServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if not self.gone.is_set():
            self.go_away()


def test_llm_server_going_away_mid_build_falls_back(small_scan_dir: Path, tmp_path: Path) -> None:
    from topofield.field.train import get_preset
    from topofield.pipeline import BuildConfig, build_scene
    from topofield.scan.formats import read_native
    from topofield.targets.config import TargetConfig
    from topofield.topomap.validators import ValidatorConfig

    with ChatServer(answers=1) as llm:
        config = BuildConfig(
            targets=TargetConfig(frame_step=2, holdout_every=2, pixel_probability=0.3),
            validator=ValidatorConfig("llm", llm.url, "tiny-llm"),
            train=dataclasses.replace(get_preset("cpu")[1], batch_size=2048, max_seconds=5),
            evaluate=False,
        )
        result = build_scene(read_native(small_scan_dir), "llm", SceneStore(tmp_path), config)
    assert llm.answered == 1 and llm.requests >= 2  # it answered, then went away mid-request
    assert llm.gone.is_set()
    with pytest.raises(httpx.ConnectError, match="Connection refused"):
        httpx.post(f"{llm.url}/chat/completions", json={}, timeout=5)  # refused, not hanging
    edges = SceneStore(tmp_path).open("llm", verify=True).read_json("topomap.json")["edges"]
    sources = [e["validation"]["source"] for e in edges if e.get("validation")]
    by_llm = [s for s in sources if s == "llm:tiny-llm"]
    fell_back = [e for e in edges if (e.get("validation") or {}).get("fallback")]
    assert by_llm, sources
    assert fell_back, sources
    for e in fell_back:
        assert e["validation"]["source"].startswith("prior (llm fallback: ")
    assert result.metrics["topomap"]["vertices"] > 0
    STATS["LLM server gone mid-build: edges that fell back"] += len(fell_back)


# --- zenoh peers going away -----------------------------------------------------------------
PEER = textwrap.dedent(
    """
    import json, sys, time, zenoh
    from topofield_client.zenoh import make_config
    s = zenoh.open(make_config("peer", [sys.argv[1]], [], multicast=False))
    s.declare_subscriber("topofield/small/robot/doomed/region", lambda sample: None)
    time.sleep(0.3)
    n = 0
    while True:
        s.put("topofield/small/robot/doomed/pose", json.dumps({"position": [1.0, 1.0, 1.0]}))
        for reply in s.get("topofield/small/regions",
                           payload=json.dumps({"points": [[1.0, 1.0, 1.0]] * 200}), timeout=5):
            pass
        n += 1
        if n == 3:
            print("ready", flush=True)
    """
)


def test_a_killed_zenoh_peer_and_a_new_one(robust: Served, rhttp: httpx.Client) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    for _ in range(2):
        proc = subprocess.Popen(
            [sys.executable, "-c", PEER, robust.zenoh_endpoint], stdout=subprocess.PIPE, env=env
        )
        assert proc.stdout is not None
        try:
            assert proc.stdout.readline().strip() == b"ready"
        finally:
            proc.send_signal(signal.SIGKILL)  # mid-stream: queries and poses in flight
            proc.wait(10)
            proc.stdout.close()
        with ZenohTopoFieldClient(
            connect=[robust.zenoh_endpoint], multicast=False, timeout=15
        ) as z:
            wait_for_scenes(z.session, [SCENE])  # the new peer has learned the queryables
            assert z.regions(SCENE, [[1.0, 1.0, 1.0]]).region
        STATS["zenoh peers killed"] += 1
    assert rhttp.get("/readyz").json()["checks"]["zenoh"] == "ok"


def _router(endpoint: str) -> zenoh.Session:
    doc = {
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    return zenoh.open(zenoh.Config.from_json5(json.dumps(doc)))


@pytest.fixture
def router_client_service(
    scene_store: Path, tmp_path: Path
) -> Iterator[tuple[Served, str, list[zenoh.Session]]]:
    """A zenoh router on loopback and a service whose zenoh session is a client of it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    routers = [_router(endpoint)]
    served = start_service(
        scene_store, tmp_path, zenoh_mode="client", zenoh_connect=[endpoint], zenoh_listen=[]
    )
    try:
        yield served, endpoint, routers
    finally:
        served.stop()
        for r in routers:
            if not r.is_closed():
                r.close()


def test_client_session_reconnects_when_the_router_comes_back(
    router_client_service: tuple[Served, str, list[zenoh.Session]],
) -> None:
    served, endpoint, routers = router_client_service

    def ask(timeout: float = 5.0) -> Any:
        with ZenohTopoFieldClient(connect=[endpoint], mode="client", timeout=timeout) as z:
            return z.regions(SCENE, [[1.0, 1.0, 1.0]])

    assert wait_until(lambda: _try(ask), 20).region
    routers[0].close()  # the router goes away
    time.sleep(1.0)
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        ask()  # nothing to reach now
    assert served.state.bridge.is_open  # the service keeps its session meanwhile
    routers.append(_router(endpoint))  # ... and the router comes back on the same endpoint
    answer = wait_until(lambda: _try(ask), 30, interval=0.5)
    assert answer.region and answer.revision >= 1
    with httpx.Client(base_url=served.base_url, timeout=10) as http:
        assert http.get("/readyz").json()["checks"]["zenoh"] == "ok"
    STATS["zenoh router restarts survived"] += 1


def _try(fn: Any) -> Any:
    try:
        return fn()
    except (TopoFieldTimeoutError, zenoh.ZError):
        return None


def test_make_config_client_mode_refuses_an_absent_router() -> None:
    """zenoh 1.x client mode fails to open when no router answers (connect/exit_on_failure is
    true for clients): a service in client mode refuses to start rather than run deaf."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(make_config("client", [endpoint]))
