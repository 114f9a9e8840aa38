"""The scene registry: lazy loads, one load per scene under concurrency, LRU eviction within
the count and memory limits, swap on reload."""

from __future__ import annotations

import json
import shutil
import threading
from pathlib import Path

import pytest

from topofield.errors import SceneNotFoundError
from topofield.scene import DEFAULT_POOL
from topofield_service.registry import SceneRegistry, ServiceStore


@pytest.fixture(scope="module")
def two_scene_store(scene_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("registry") / "store"
    root.mkdir()
    for sid in ("a", "b"):
        shutil.copytree(scene_store / "small", root / sid)
        m = json.loads((root / sid / "manifest.json").read_text())
        m["scene_id"] = sid
        (root / sid / "manifest.json").write_text(json.dumps(m))
    return root


def registry(root: Path, **kw: int) -> SceneRegistry:
    return SceneRegistry(ServiceStore(root), DEFAULT_POOL, **kw)


def test_concurrent_first_requests_load_once(two_scene_store: Path) -> None:
    reg = registry(two_scene_store)
    got = []
    barrier = threading.Barrier(6)

    def worker() -> None:
        barrier.wait()
        got.append(reg.get("a"))

    threads = [threading.Thread(target=worker) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert reg.loads == 1 and len(got) == 6 and all(s is got[0] for s in got)
    with pytest.raises(SceneNotFoundError, match="no scene 'missing'"):
        reg.get("missing")


def test_lru_by_count_and_memory(two_scene_store: Path) -> None:
    reg = registry(two_scene_store, max_loaded=1)
    a = reg.get("a")
    reg.get("b")
    assert list(reg.loaded()) == ["b"]
    assert reg.get("a") is not a and reg.loads == 3  # evicted, loaded again

    reg = registry(two_scene_store, max_loaded=4, memory_budget_bytes=1)
    reg.get("a")
    reg.get("b")
    assert list(reg.loaded()) == ["b"]  # over budget: only the newest stays

    reg = registry(two_scene_store, max_loaded=2)
    reg.get("a")
    reg.get("b")
    reg.peek("a")  # used: now b is the least recent
    assert list(reg.loaded()) == ["b", "a"]
    assert reg.loaded()["a"] == reg.get("a").memory_bytes > 0


def test_reload_swaps_and_notifies(two_scene_store: Path) -> None:
    reg = registry(two_scene_store)
    events = []
    reg.add_listener(lambda e, sid, scene: events.append((e, sid, scene)))
    old = reg.get("a")
    new = reg.reload("a")
    assert new is not old and reg.get("a") is new
    assert events == [("loaded", "a", old), ("changed", "a", new)]  # first load, then the swap
