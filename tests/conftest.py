"""Shared test setup: nothing may reach a model hub; warnings are errors (pyproject)."""

from __future__ import annotations

import dataclasses
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", "4")  # as the entry points set it

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_scan_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small synthetic apartment scan (4 rooms, 16 frames at 96x72), written once per run."""
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    out = tmp_path_factory.mktemp("scans") / "tiny"
    return write_synthetic_scan(
        out, SyntheticConfig(seed=11, rooms=4, frames=16, width=96, height=72)
    )


@pytest.fixture(scope="session")
def small_scan_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A synthetic apartment big enough for a usable map (4 rooms, 40 frames at 128x96)."""
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    out = tmp_path_factory.mktemp("scans") / "small"
    return write_synthetic_scan(
        out, SyntheticConfig(seed=5, rooms=4, frames=40, width=128, height=96)
    )


@pytest.fixture(scope="session")
def scene_store(small_scan_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A scene store holding scene "small": the small scan built with a short training budget
    (the real pipeline: targets, field, index, map). Tests that change the store copy it first
    (``shutil.copytree``)."""
    from topofield.field.train import get_preset
    from topofield.pipeline import BuildConfig, build_scene
    from topofield.scan.formats import read_native
    from topofield.store import SceneStore
    from topofield.targets.config import TargetConfig

    root = tmp_path_factory.mktemp("store")
    config = BuildConfig(
        targets=TargetConfig(frame_step=2, holdout_every=2, pixel_probability=0.3),
        train=dataclasses.replace(get_preset("cpu")[1], batch_size=2048, max_seconds=12.0),
        evaluate=False,
    )
    build_scene(read_native(small_scan_dir), "small", SceneStore(root), config)
    return root
