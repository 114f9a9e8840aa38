"""TopoField clients: HTTP (sync and asyncio, over httpx) and zenoh, with typed wire models.

Installs and imports without torch or the ``topofield`` core (``pip install ./clients``; add
``[zenoh]`` for the zenoh client)::

    from topofield_client import TopoFieldClient

    with TopoFieldClient("http://127.0.0.1:8000") as tf:
        tf.regions("apartment", [[1.0, 2.0, 1.0]]).region

``ZenohTopoFieldClient`` is imported on first use, so the HTTP clients work where
``eclipse-zenoh`` is not installed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from topofield_client import models
from topofield_client.aio import AsyncTopoFieldClient
from topofield_client.errors import (
    BadRequestError,
    ConflictError,
    ForbiddenError,
    InvalidInputError,
    NotFoundError,
    PayloadTooLargeError,
    PlanningFailedError,
    ServerError,
    TopoFieldAPIError,
    TopoFieldClientError,
    TopoFieldConnectionError,
    TopoFieldTimeoutError,
    UnauthorizedError,
)
from topofield_client.sync import TopoFieldClient

if TYPE_CHECKING:
    from topofield_client.zenoh import ZenohTopoFieldClient

__version__ = "0.1.0"

__all__ = [
    "AsyncTopoFieldClient",
    "BadRequestError",
    "ConflictError",
    "ForbiddenError",
    "InvalidInputError",
    "NotFoundError",
    "PayloadTooLargeError",
    "PlanningFailedError",
    "ServerError",
    "TopoFieldAPIError",
    "TopoFieldClient",
    "TopoFieldClientError",
    "TopoFieldConnectionError",
    "TopoFieldTimeoutError",
    "UnauthorizedError",
    "ZenohTopoFieldClient",
    "__version__",
    "models",
]


def __getattr__(name: str) -> Any:
    if name == "ZenohTopoFieldClient":
        from topofield_client.zenoh import ZenohTopoFieldClient

        return ZenohTopoFieldClient
    raise AttributeError(f"module 'topofield_client' has no attribute {name!r}")
