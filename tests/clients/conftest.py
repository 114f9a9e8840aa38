"""Fixtures of the client tests: the same live service as tests/service (started once)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.service.live import Live, get_live, stop_live


@pytest.fixture(scope="session")
def live(scene_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    """The real service (uvicorn + zenoh on loopback), shared with tests/service."""
    service, started = get_live(scene_store, tmp_path_factory.mktemp("live"))
    yield service
    if started:
        stop_live()
