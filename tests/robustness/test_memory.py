"""The scene registry of a running service keeps within its memory budget when the store holds
more scenes than fit: with three real scenes and a budget of one and a half, requests that go
round the scenes load and evict them, every answer is right, and the loaded scenes never
exceed the budget."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import httpx
import numpy as np

from tests.robustness.service import STATS, start_service
from topofield.scene import Scene
from topofield.store import SceneStore

IDS = ("room-a", "room-b", "room-c")


def test_registry_honours_the_memory_budget(scene_store: Path, tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    for sid in IDS:
        shutil.copytree(scene_store / "small", src / sid)
        m = json.loads((src / sid / "manifest.json").read_text())
        m["scene_id"] = sid
        (src / sid / "manifest.json").write_text(json.dumps(m))
    scene = Scene.load(SceneStore(src), IDS[0])
    one = scene.memory_bytes
    budget = 1.5 * one
    pts = [[1.0, 1.0, 1.0], [2.0, 2.0, 1.0]]
    # the right answer: the library's own prediction for the scene (all three ids hold it)
    expected = scene.query.regions(np.asarray(pts)).label
    assert len(expected) == len(pts)
    del scene
    served = start_service(
        src, tmp_path / "svc", memory_budget_mb=budget / (1 << 20), zenoh_enabled=False
    )
    try:
        with httpx.Client(base_url=served.base_url, timeout=60) as http:
            for _ in range(2):
                for sid in IDS:
                    r = http.post(f"/v1/scenes/{sid}/regions", json={"points": pts})
                    assert r.status_code == 200, r.text
                    assert r.json()["region"] == expected, sid  # every answer, loaded or reloaded
                    loaded = served.state.registry.loaded()
                    assert sum(loaded.values()) <= budget, loaded
                    assert list(loaded)[-1] == sid  # the scene just used stays
                    listed = http.get("/v1/scenes").json()["scenes"]
                    assert [s["scene_id"] for s in listed if s["loaded"]] == [sid]
                    STATS["memory budget: requests round three scenes"] += 1
            assert served.state.registry.loads == 2 * len(IDS)  # evicted and loaded again
    finally:
        served.stop()
