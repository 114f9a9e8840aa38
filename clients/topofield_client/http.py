"""HTTP clients of the TopoField service over httpx: :class:`TopoFieldClient` (sync,
:mod:`topofield_client.sync`) and :class:`AsyncTopoFieldClient` (asyncio,
:mod:`topofield_client.aio`); both send the requests of :mod:`topofield_client.requests`.

This module is the import path the clients had before they were split by job: it re-exports
them (``from topofield_client.http import TopoFieldClient`` keeps working).
"""

from __future__ import annotations

from topofield_client._httpx import DEFAULT_TIMEOUT
from topofield_client.aio import AsyncTopoFieldClient
from topofield_client.sync import TopoFieldClient

__all__ = ["DEFAULT_TIMEOUT", "AsyncTopoFieldClient", "TopoFieldClient"]
