"""The session's scans and built scene, made one way for tests/conftest.py and for
tests/robustness/contract_server.py: the synthetic scans' configs and the short build of scene
"small" that most service, client and query tests read; and :func:`made_once`, which makes such
a folder once per run when pytest-xdist runs the tests in several processes."""

from __future__ import annotations

import dataclasses
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

__all__ = [
    "BUILDING",
    "SMALL",
    "TINY",
    "building_store",
    "build_small_store",
    "made_once",
    "small_build_config",
    "write_scan",
]

TINY: dict[str, Any] = {"seed": 11, "rooms": 4, "frames": 16, "width": 96, "height": 72}
"""A small synthetic apartment (4 rooms, 16 frames at 96x72): readers, writers, CLI checks."""
SMALL: dict[str, Any] = {"seed": 5, "rooms": 4, "frames": 40, "width": 128, "height": 96}
"""A synthetic apartment big enough for a usable map (4 rooms, 40 frames at 128x96)."""
BUILDING: dict[str, Any] = {
    "seed": 21,
    "floors": 2,
    "rooms": 5,
    "frames": 80,
    "width": 160,
    "height": 120,
}
"""A two-storey synthetic building (5 rooms a storey, a straight flight between them, 80 frames
at 160x120): the map, the planner and the service across floors."""


def write_scan(out: Path, spec: dict[str, Any]) -> Path:
    """The synthetic scan ``spec`` (:data:`TINY`, :data:`SMALL`) written to ``out``."""
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    return Path(write_synthetic_scan(out, SyntheticConfig(**spec)))


def small_build_config() -> Any:
    """The build of scene "small": the cpu preset with a short training budget of 80 steps of
    2048 points (one epoch, ~12 s on two idle cores), every second frame, no evaluation.

    A step budget, not a time budget: under load (two test workers, a busy CI machine) a 12 s
    budget trained as few as ~20 steps and the field's figures fell below what tests assert."""
    from topofield.field.train import get_preset
    from topofield.pipeline import BuildConfig
    from topofield.targets.config import TargetConfig

    return BuildConfig(
        targets=TargetConfig(frame_step=2, holdout_every=2, pixel_probability=0.3),
        train=dataclasses.replace(
            get_preset("cpu")[1],
            batch_size=2048,
            epochs=1,
            samples_per_epoch=80 * 2048,
            lr_decay=0.8,  # the preset's 0.6 per 196-step epoch over the 80 steps it ran before
            max_seconds=None,
        ),
        evaluate=False,
    )


def build_small_store(scan_dir: Path, root: Path) -> Path:
    """A scene store at ``root`` holding scene "small" built from the scan at ``scan_dir``
    (the real pipeline: targets, field, index, map); ``root``."""
    from topofield.pipeline import build_scene
    from topofield.scan.formats import read_native
    from topofield.store import SceneStore

    build_scene(read_native(scan_dir), "small", SceneStore(root), small_build_config())
    return root


def made_once(
    tmp_path_factory: pytest.TempPathFactory, name: str, make: Callable[[Path], Path]
) -> Path:
    """``make(folder)`` (it fills the empty ``folder`` and returns the path it made in it) run
    once per test run: in the run's one process, or, under pytest-xdist, by the first worker
    that asks, under a file lock, in the folder the workers share (the parent of their base
    temporary folders), while the others wait and take the same path. What it makes is read
    by every worker: tests that change it copy it first.

    pytest-xdist's documented way to run a session fixture once:
    https://pytest-xdist.readthedocs.io/en/stable/how-to.html#making-session-scoped-fixtures-execute-only-once
    """
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        return make(tmp_path_factory.mktemp(name))
    from filelock import FileLock

    shared = tmp_path_factory.getbasetemp().parent / "made-once"
    shared.mkdir(exist_ok=True)
    done = shared / f"{name}.path"
    with FileLock(str(shared / f"{name}.lock")):
        if not done.is_file():
            folder = shared / name
            shutil.rmtree(folder, ignore_errors=True)  # a worker that failed half-way
            folder.mkdir()
            # written last: a worker that fails in make() leaves no path for the others
            done.write_text(str(make(folder)))
        return Path(done.read_text())


def building_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A scene store holding scene "building" (:data:`BUILDING`, the build of
    :func:`small_build_config`), made once per run (:func:`made_once`); the store's root (its
    scan beside it in ``scan/``). Read only: tests that change it copy it first."""

    def make(folder: Path) -> Path:
        from topofield.pipeline import build_scene
        from topofield.scan.formats import read_native
        from topofield.store import SceneStore

        scan = write_scan(folder / "scan", BUILDING)
        root = folder / "store"
        build_scene(read_native(scan), "building", SceneStore(root), small_build_config())
        return folder

    return made_once(tmp_path_factory, "building-store", make)
