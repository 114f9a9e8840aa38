"""Scene builds as jobs on the live service: progress, 409s, cancelling, rebuild while serving,
delete; job records surviving a restart as failed."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.service.live import Live, frames_payload, wait_until
from tests.service.test_http import assert_problem
from topofield_service.app import JOBS_DIR, create_app
from topofield_service.jobs import INTERRUPTED
from topofield_service.settings import Settings

TINY = {"seed": 1, "rooms": 4, "frames": 12, "width": 64, "height": 48}
QUICK = {"max_seconds": 3, "evaluate": False}


def create(http: httpx.Client, scene_id: str, **extra: Any) -> httpx.Response:
    body = {"scene_id": scene_id, "synthetic": TINY, "build": QUICK, **extra}
    return http.post("/v1/scenes", json=body)


def follow(http: httpx.Client, job_id: str, timeout: float = 120) -> list[dict[str, Any]]:
    """Poll a job until it ends; every state seen."""
    seen = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = http.get(f"/v1/jobs/{job_id}").json()
        seen.append(job)
        if job["state"] in ("succeeded", "failed", "cancelled"):
            return seen
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} did not finish: {seen[-1]}")


def test_build_job_lifecycle(http: httpx.Client, live: Live, small_scan_dir: Path) -> None:
    r = create(http, "tiny1")
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["kind"] == "build" and job["scene_id"] == "tiny1"
    assert (
        job["state"] in ("queued", "running") and r.headers["location"] == f"/v1/jobs/{job['id']}"
    )
    # a second build of the same scene is refused while the first runs
    busy = assert_problem(create(http, "tiny1"), 409)
    assert busy["job"] == job["id"]
    # another scene queues behind it (one worker) and can be cancelled while queued
    queued = create(http, "tiny2").json()
    assert queued["state"] == "queued"
    cancelled = http.delete(f"/v1/jobs/{queued['id']}")
    assert cancelled.status_code == 202 and cancelled.json()["state"] == "cancelled"
    assert http.get(f"/v1/jobs/{queued['id']}").json()["state"] == "cancelled"

    seen = follow(http, job["id"])
    final = seen[-1]
    assert final["state"] == "succeeded", final
    progress = [s["progress"] for s in seen]
    assert progress == sorted(progress) and final["progress"] == 1.0
    stages = {s["stage"] for s in seen}
    assert {"train"} & stages or len(seen) < 5  # polled during training unless it was quick
    assert final["result"]["revision"] == 1 and final["result"]["size_bytes"] > 0
    assert final["started"] and final["finished"] >= final["started"]

    scene = http.get("/v1/scenes/tiny1").json()
    assert scene["revision"] == 1 and scene["loaded"]  # swapped in by the job
    assert (live.store / "scans" / "tiny1" / "scan.json").is_file()
    ok = http.post("/v1/scenes/tiny1/regions", json={"points": [[1.0, 1.0, 1.0]]})
    assert ok.status_code == 200 and ok.json()["revision"] == 1
    # an existing id needs replace
    assert assert_problem(create(http, "tiny1"), 409)["type"].endswith(":exists")

    # rebuild: the old revision keeps answering until the new bundle is written
    rebuild = create(http, "tiny1", replace=True).json()
    frames, labels = frames_payload(small_scan_dir, [1])
    during = []
    while http.get(f"/v1/jobs/{rebuild['id']}").json()["state"] in ("queued", "running"):
        q = http.post("/v1/scenes/tiny1/regions", json={"points": [[1.0, 1.0, 1.0]]})
        assert q.status_code == 200
        during.append(q.json()["revision"])
        if len(during) == 1:  # map updates wait for the build
            up = http.post(
                "/v1/scenes/tiny1/frames", json={"frames": frames, "instance_labels": labels}
            )
            assert_problem(up, 409)
        time.sleep(0.05)
    assert during and set(during) <= {1, 2} and during[0] == 1
    assert http.get(f"/v1/jobs/{rebuild['id']}").json()["state"] == "succeeded"
    assert (
        http.post("/v1/scenes/tiny1/regions", json={"points": [[1.0, 1.0, 1.0]]}).json()["revision"]
        == 2
    )

    jobs = http.get("/v1/jobs", params={"scene_id": "tiny1"}).json()
    assert [j["id"] for j in jobs["jobs"]] == [rebuild["id"], job["id"]]  # newest first
    assert http.get("/v1/jobs", params={"state": "cancelled"}).json()["count"] >= 1
    assert_problem(http.delete(f"/v1/jobs/{job['id']}"), 409)  # finished
    assert_problem(http.get("/v1/jobs/0123abcd"), 404)

    # delete
    assert http.delete("/v1/scenes/tiny1").status_code == 204
    assert_problem(http.get("/v1/scenes/tiny1"), 404)
    assert_problem(http.post("/v1/scenes/tiny1/regions", json={"points": [[1, 1, 1]]}), 404)
    assert_problem(http.delete("/v1/scenes/tiny1"), 404)


def test_cancel_a_running_build_and_delete_while_building(http: httpx.Client) -> None:
    job = create(http, "tiny3", build={"max_seconds": 120, "evaluate": False}).json()
    wait_until(lambda: http.get(f"/v1/jobs/{job['id']}").json()["stage"] == "train", 60)
    assert_problem(http.delete("/v1/scenes/tiny3"), 409)  # busy, even before it exists
    r = http.delete(f"/v1/jobs/{job['id']}")
    assert r.status_code == 202 and r.json()["cancel_requested"]
    t0 = time.monotonic()
    final = follow(http, job["id"], timeout=30)[-1]
    assert final["state"] == "cancelled" and time.monotonic() - t0 < 20
    assert_problem(http.get("/v1/scenes/tiny3"), 404)  # nothing was written


def test_create_from_a_scan_path(http: httpx.Client, live: Live, tmp_path: Path) -> None:
    outside = assert_problem(
        http.post(
            "/v1/scenes", json={"scene_id": "x1", "scan_path": str(tmp_path), "build": QUICK}
        ),
        403,
    )
    assert "outside the allowed scan root" in outside["detail"]
    sneaky = str(live.root / ".." / tmp_path.name)
    assert_problem(http.post("/v1/scenes", json={"scene_id": "x1", "scan_path": sneaky}), 403)
    missing = http.post("/v1/scenes", json={"scene_id": "x1", "scan_path": "no/such/scan"})
    assert_problem(missing, 404)  # no such scan (issue 24 item 13: not a 422)
    for body in (
        {"scene_id": "x1"},
        {"scene_id": "x1", "scan_path": "a", "synthetic": TINY},
        {"scene_id": "../up", "synthetic": TINY},
        {"scene_id": "x1", "synthetic": {**TINY, "rooms": 99}},
        {"scene_id": "x1", "synthetic": TINY, "build": {"preset": "huge"}},
        {"scene_id": "scans", "synthetic": TINY},
        {"scene_id": "x1", "synthetic": TINY, "build": {"scan_format": "nosuchformat"}},
    ):
        assert_problem(http.post("/v1/scenes", json=body), 422)


def test_a_running_job_reads_failed_after_a_restart(tmp_path: Path) -> None:
    store = tmp_path / "store"
    jobs = store / JOBS_DIR
    jobs.mkdir(parents=True)
    record = {
        "id": "deadbeef00000001",
        "kind": "build",
        "scene_id": "gone",
        "state": "running",
        "stage": "train",
        "progress": 0.4,
        "created": "2026-01-01T00:00:00.000+00:00",
        "started": "2026-01-01T00:00:01.000+00:00",
    }
    (jobs / "deadbeef00000001.json").write_text(json.dumps(record))
    done = {**record, "id": "deadbeef00000002", "state": "succeeded", "progress": 1.0}
    (jobs / "deadbeef00000002.json").write_text(json.dumps(done))

    async def restart() -> tuple[dict[str, Any], dict[str, Any]]:
        app = create_app(Settings(store_path=store))
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
                a = (await c.get("/v1/jobs/deadbeef00000001")).json()
                b = (await c.get("/v1/jobs/deadbeef00000002")).json()
        return a, b

    interrupted, finished = asyncio.run(restart())
    assert interrupted["state"] == "failed" and interrupted["error"] == INTERRUPTED
    assert interrupted["finished"] is not None
    assert finished["state"] == "succeeded"
    on_disk = json.loads((jobs / "deadbeef00000001.json").read_text())
    assert on_disk["state"] == "failed"  # persisted, not only reported


@pytest.mark.parametrize("state", ["queued", "running"])
def test_job_manager_marks_active_records_failed(tmp_path: Path, state: str) -> None:
    from topofield_service.jobs import JobManager

    (tmp_path / "a1.json").write_text(
        json.dumps({"id": "a1", "kind": "update", "scene_id": "s", "state": state, "created": "x"})
    )
    manager = JobManager(tmp_path)
    try:
        job = manager.get("a1")
        assert job is not None and job.state == "failed" and job.error == INTERRUPTED
    finally:
        manager.shutdown()
