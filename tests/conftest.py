"""Shared test setup: nothing may reach a model hub; warnings are errors (pyproject)."""

from __future__ import annotations

import os
import sys
from collections import Counter

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", "4")  # as the entry points set it

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from tests.scenes import SMALL, TINY, build_small_store, made_once, write_scan

if TYPE_CHECKING:
    from tests.service.live import Live


@pytest.fixture(scope="session")
def tiny_scan_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small synthetic apartment scan (4 rooms, 16 frames at 96x72), written once per run
    (tests/scenes.py: :func:`made_once`, for all the workers of an xdist run)."""
    return made_once(tmp_path_factory, "scan-tiny", lambda d: write_scan(d / "tiny", TINY))


@pytest.fixture(scope="session")
def small_scan_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A synthetic apartment big enough for a usable map (4 rooms, 40 frames at 128x96)."""
    return made_once(tmp_path_factory, "scan-small", lambda d: write_scan(d / "small", SMALL))


@pytest.fixture(scope="session")
def scene_store(small_scan_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A scene store holding scene "small": the small scan built with a short training budget
    (tests/scenes.py), built once per run. Tests that change the store copy it first
    (``shutil.copytree``)."""
    return made_once(tmp_path_factory, "store", lambda d: build_small_store(small_scan_dir, d))


@pytest.fixture(scope="session")
def live(scene_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    """The real service (uvicorn + zenoh + ROS 2 on loopback) over a copy of ``scene_store``,
    started once per run for tests/service and tests/clients (tests/service/live.py)."""
    from tests.service.live import get_live, stop_live

    service, started = get_live(scene_store, tmp_path_factory.mktemp("live"))
    yield service
    if started:
        stop_live()


@pytest.fixture(scope="session")
def live_client(live: Live) -> Iterator[Any]:
    """The sync ``TopoFieldClient`` of the live service."""
    from topofield_client import TopoFieldClient

    with TopoFieldClient(live.base_url, timeout=60) as c:
        yield c


@pytest.fixture(scope="module")
def small_scan(small_scan_dir: Path) -> Any:
    """The small scan, read (``read_native``, once per module)."""
    from topofield.scan.formats import read_native

    return read_native(small_scan_dir)


@pytest.fixture(scope="module")
def small_scene(scene_store: Path) -> Any:
    """Scene "small" of ``scene_store``, loaded (once per module)."""
    from topofield.scene import Scene
    from topofield.store import SceneStore

    return Scene.load(SceneStore(scene_store), "small")


# --- the robustness tests' counts (tests/robustness/service.py: STATS) in the run's summary,
# from every pytest-xdist worker (each sends its own at its session's end)
_FROM_WORKERS: Counter[str] = Counter()


def _robustness_stats() -> Counter[str]:
    service = sys.modules.get("tests.robustness.service")  # imported only where they ran
    return Counter() if service is None else service.STATS


def pytest_sessionfinish(session: pytest.Session) -> None:
    output = getattr(session.config, "workeroutput", None)
    if output is not None:  # an xdist worker: its counts go to the controller
        output["robustness_stats"] = dict(_robustness_stats())


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node: Any, error: Any) -> None:
    _FROM_WORKERS.update(getattr(node, "workeroutput", {}).get("robustness_stats", {}))


def pytest_terminal_summary(terminalreporter: Any) -> None:
    stats = _FROM_WORKERS + _robustness_stats()
    if not stats:
        return
    terminalreporter.section("robustness: cases run")
    for kind, n in sorted(stats.items()):
        terminalreporter.write_line(f"{kind}: {n}")
