"""What a killed or cancelled service leaves (issue 24, items 11 and 12): ``topofield serve``
SIGKILLed in the middle of an upload and of a synthetic scan's generation, then started again,
has removed the temporary folders at start (before any request); a cancelled synthetic build
leaves no generated scan behind."""

from __future__ import annotations

import signal
import socket
from pathlib import Path

import httpx
import pytest

from tests.robustness.service import STATS, TOKEN, serve_process
from tests.service.live import free_port, serving_store, wait_until
from topofield_service.uploads import SCANS_FOLDER

AUTH = {"Authorization": f"Bearer {TOKEN}"}
SLOW_SCAN = {"seed": 2, "rooms": 4, "frames": 600, "width": 160, "height": 120}
"""A synthetic scan that takes seconds to render: the kill lands inside its generation."""


def _leftovers(store: Path) -> list[str]:
    found = [p for p in (store / SCANS_FOLDER).glob(".incoming-*")]
    found += [p for p in (store / "scans").glob(".*")] if (store / "scans").is_dir() else []
    return sorted(p.relative_to(store).as_posix() for p in found)


def test_sigkill_mid_upload_and_mid_generation_leaves_nothing_after_a_restart(
    tmp_path: Path,
) -> None:
    store = tmp_path / "store"
    store.mkdir()
    env = {"TOPOFIELD_API_TOKEN": TOKEN}
    port = free_port()
    proc = serve_process(store, port, env=env)
    sock = socket.create_connection(("127.0.0.1", port), timeout=30)
    try:
        # an upload that stops half-way: 1 MiB of the 32 MiB it announces
        sock.sendall(
            f"POST /v1/scans HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n"
            f"Content-Type: application/octet-stream\r\nContent-Length: {32 << 20}\r\n\r\n".encode()
            + b"\0" * (1 << 20)
        )

        def receiving() -> bool:
            parts = list((store / SCANS_FOLDER).glob(".incoming-*/upload"))
            return bool(parts) and parts[0].stat().st_size > 0

        wait_until(receiving, 60)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=AUTH, timeout=30) as http:
            body = {"scene_id": "apartment", "synthetic": SLOW_SCAN, "build": {"max_seconds": 5}}
            r = http.post("/v1/scenes", json=body)
            assert r.status_code == 202, r.text
        wait_until(lambda: list((store / "scans").glob(".apartment.new-*")), 120, interval=0.02)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        sock.close()
    assert proc.returncode == -signal.SIGKILL
    left = _leftovers(store)
    assert any(".incoming-" in p for p in left) and any(".apartment.new-" in p for p in left)

    port = free_port()
    proc = serve_process(store, port, env=env)  # ready: the start-up is over
    try:
        assert _leftovers(store) == [], _leftovers(store)
        assert not (store / "scans" / "apartment").exists()
    finally:
        proc.terminate()
        proc.wait(30)
    STATS["SIGKILL of topofield serve mid-upload and mid-generation"] += 1


def test_a_cancelled_synthetic_build_leaves_no_scan(tmp_path: Path) -> None:
    scan = tmp_path / "store" / "scans" / "apartment"
    with serving_store(tmp_path, TOKEN) as url:
        with httpx.Client(base_url=url, headers=AUTH, timeout=30) as http:
            tiny = {"seed": 1, "rooms": 4, "frames": 12, "width": 64, "height": 48}
            body = {"scene_id": "apartment", "synthetic": tiny, "build": {"max_seconds": 300}}
            job = http.post("/v1/scenes", json=body).json()

            def past_the_scan() -> bool:
                state = http.get(f"/v1/jobs/{job['id']}").json()
                assert state["state"] in ("queued", "running"), state
                return (scan / "scan.json").is_file() and state["stage"] not in (None, "scan")

            wait_until(past_the_scan, 120)
            assert http.delete(f"/v1/jobs/{job['id']}").status_code == 202
            wait_until(
                lambda: http.get(f"/v1/jobs/{job['id']}").json()["state"] == "cancelled", 120
            )
        assert not scan.exists()
        assert list(scan.parent.iterdir()) == []


def test_store_recovery_reaches_every_folder_the_service_writes(tmp_path: Path) -> None:
    """What kills leave, made by hand: an interrupted swap in ``scans/`` (the old scan aside,
    the new one missing), a half-written generated scan, an upload's incoming folder, a job
    record's temporary file. ``recover()`` restores the one and removes the rest; a scene and
    the files beside them stay."""
    from topofield.store import SceneStore

    store = tmp_path / "store"
    made = {
        "scans/.kitchen.old-job1/scan.json": "old",
        "scans/.hall.new-abc/scan.json": "half",
        "scans/office/scan.json": "kept",
        ".scans/.incoming-0123/upload": "x" * 100,
        ".scans/scan-1/upload.json": "{}",
        ".jobs/.0a1b.json.k3j2.tmp": "{",
        ".jobs/0a1b.json": "{}",
        "scene/manifest.json": "{}",
        "scene/.topomap.json.x1.tmp": "kept: inside a scene",
    }
    for rel, text in made.items():
        (store / rel).parent.mkdir(parents=True, exist_ok=True)
        (store / rel).write_text(text)
    done = SceneStore(store).recover()
    assert sorted(done) == sorted(
        ["scans/.kitchen.old-job1", "scans/.hall.new-abc", ".scans/.incoming-0123",
         ".jobs/.0a1b.json.k3j2.tmp"]
    )  # fmt: skip
    assert (store / "scans/kitchen/scan.json").read_text() == "old"
    left = sorted(p.relative_to(store).as_posix() for p in store.rglob("*") if p.is_file())
    assert left == sorted(
        ["scans/kitchen/scan.json", "scans/office/scan.json", ".scans/scan-1/upload.json",
         ".jobs/0a1b.json", "scene/manifest.json", "scene/.topomap.json.x1.tmp"]
    )  # fmt: skip


def test_a_failed_synthetic_build_puts_the_previous_scan_back(tmp_path: Path) -> None:
    from topofield_service.tasks import _kept_on_success

    out = tmp_path / "scans" / "apartment"
    out.mkdir(parents=True)
    (out / "scan.json").write_text("previous")
    with pytest.raises(RuntimeError), _kept_on_success(out, "job1"):
        assert not out.exists()  # moved aside while the new one is made
        out.mkdir()
        (out / "scan.json").write_text("new")
        raise RuntimeError("the build failed")
    assert (out / "scan.json").read_text() == "previous"
    assert sorted(p.name for p in out.parent.iterdir()) == ["apartment"]
    with _kept_on_success(out, "job2"):
        out.mkdir()
        (out / "scan.json").write_text("new")
    assert (out / "scan.json").read_text() == "new"
    assert sorted(p.name for p in out.parent.iterdir()) == ["apartment"]
