"""Fixtures of the service tests: HTTP and zenoh clients of the live service (``live``, in
tests/conftest.py: shared with tests/clients)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.service.live import Live
from tests.zenoh_wait import wait_for_scenes


@pytest.fixture(scope="session")
def http(live: Live) -> Iterator[httpx.Client]:
    """A plain httpx client of the live service (exact statuses and headers)."""
    with httpx.Client(base_url=live.base_url, timeout=60) as c:
        yield c


@pytest.fixture(scope="session")
def topomap_doc(http: httpx.Client) -> dict[str, Any]:
    """The "small" scene's map as served at the start."""
    r = http.get("/v1/scenes/small/topomap")
    assert r.status_code == 200
    return r.json()


@pytest.fixture(scope="session")
def zclient(live: Live) -> Iterator[Any]:
    """A zenoh client peer connected to the live service's endpoint (multicast off)."""
    from topofield_client.zenoh import ZenohTopoFieldClient

    with ZenohTopoFieldClient(connect=[live.zenoh_endpoint], multicast=False, timeout=30) as z:
        # the service's declarations have reached this peer
        wait_for_scenes(z.session, live.state.bridge.scenes(), live.settings.zenoh_prefix)
        yield z
