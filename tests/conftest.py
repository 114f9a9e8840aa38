"""Shared test setup: nothing may reach a model hub; warnings are errors (pyproject)."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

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
