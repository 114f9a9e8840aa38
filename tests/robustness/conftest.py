"""Fixtures of the robustness tests: a service of their own (token configured, zenoh on
loopback) over a copy of the session's scene store. The cases they run (``STATS``) are counted
in the run's summary by tests/conftest.py."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.robustness.service import TOKEN, Served, start_service
from tests.zenoh_wait import wait_for_scenes


@pytest.fixture(scope="session")
def robust(scene_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """The robustness service (uvicorn in a thread, zenoh peer on a loopback endpoint)."""
    served = start_service(scene_store, tmp_path_factory.mktemp("robust"))
    yield served
    served.stop()


@pytest.fixture(scope="session")
def rhttp(robust: Served) -> Iterator[httpx.Client]:
    """A plain httpx client of the robustness service (no token)."""
    with httpx.Client(base_url=robust.base_url, timeout=60) as c:
        yield c


@pytest.fixture(scope="session")
def auth() -> dict[str, str]:
    """The headers of an authorised request."""
    return {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="session")
def rzenoh(robust: Served) -> Iterator[Any]:
    """A zenoh client peer connected to the robustness service (multicast off)."""
    from topofield_client.zenoh import ZenohTopoFieldClient

    with ZenohTopoFieldClient(connect=[robust.zenoh_endpoint], multicast=False, timeout=30) as z:
        # the service's declarations have reached this peer
        wait_for_scenes(z.session, robust.state.bridge.scenes(), robust.settings.zenoh_prefix)
        yield z
