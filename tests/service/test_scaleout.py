"""Scale-out over zenoh: a second service process holds another scene on the same zenoh
network; a client connected to the first process only reaches both scenes, each answered by
the process that holds it."""

from __future__ import annotations

import json
import shutil
import subprocess
from collections.abc import Iterator

import httpx
import pytest

from tests.robustness.service import serve_process
from tests.service.live import Live, free_port
from tests.zenoh_wait import REGION_PROBE, wait_for_queryable


@pytest.fixture(scope="module")
def second_service(
    live: Live, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[dict[str, str]]:
    root = tmp_path_factory.mktemp("second")
    store = root / "store"
    store.mkdir()
    shutil.copytree(live.store / "small", store / "annex", ignore=shutil.ignore_patterns(".*"))
    manifest = json.loads((store / "annex" / "manifest.json").read_text())
    manifest["scene_id"] = "annex"
    (store / "annex" / "manifest.json").write_text(json.dumps(manifest))
    port, zport = free_port(), free_port()
    zenoh = ["--zenoh-listen", f"tcp/127.0.0.1:{zport}", "--zenoh-connect", live.zenoh_endpoint]
    # through the CLI plugin hook, ready when it returns
    proc = serve_process(
        store, port, *zenoh, env={"TOPOFIELD_PRELOAD_SCENES": "annex"}, log_level="warning"
    )
    try:
        yield {"base_url": f"http://127.0.0.1:{port}", "zenoh": f"tcp/127.0.0.1:{zport}"}
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def test_each_scene_is_answered_by_its_process(live: Live, second_service: dict[str, str]) -> None:
    from topofield_client.zenoh import ZenohTopoFieldClient

    # the first process knows nothing of "annex" over HTTP; the second only of "annex"
    assert httpx.get(f"{live.base_url}/v1/scenes/annex").status_code == 404
    listed = httpx.get(f"{second_service['base_url']}/v1/scenes").json()
    assert [s["scene_id"] for s in listed["scenes"]] == ["annex"]

    main_zid = str(live.state.bridge.session.zid())
    with ZenohTopoFieldClient(connect=[live.zenoh_endpoint], multicast=False, timeout=20) as z:
        # the second process is discovered through the first (gossip): its queryable answers
        wait_for_queryable(z.session, "topofield/annex/regions", REGION_PROBE, timeout=60)
        wait_for_queryable(z.session, "topofield/small/regions", REGION_PROBE)
        body = json.dumps({"points": [[1.0, 1.0, 1.0]], "probabilities": False})
        repliers = {}
        for scene in ("small", "annex"):
            replies = list(z.session.get(f"topofield/{scene}/regions", payload=body, timeout=20))
            # one answer, from the process holding the scene; the other process's catch-all
            # says 404 (the typed client takes the answer, whatever the order)
            oks = [r for r in replies if r.ok is not None]
            assert len(oks) == 1, scene
            others = [json.loads(r.err.payload.to_bytes()) for r in replies if r.err is not None]
            assert [p["status"] for p in others] == [404] * len(others) and len(replies) <= 2
            repliers[scene] = str(oks[0].replier_id.zid)
        assert repliers["small"] == main_zid
        assert repliers["annex"] != main_zid
        # the typed client reaches both; the same field gives the same answer
        a, s = z.regions("annex", [[1.0, 1.0, 1.0]]), z.regions("small", [[1.0, 1.0, 1.0]])
        assert a.region == s.region and a.labels == s.labels
