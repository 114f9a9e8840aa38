"""The clients' methods are the request builder's, bound (issue 31): each call's parameters and
docstring are written once, in :class:`~topofield_client.requests.Requests`, and the sync, async
and zenoh clients show them as their own (``inspect.signature``, ``help()``), answering the
``T`` of ``Call[T]``."""

from __future__ import annotations

import inspect
import typing

import pytest

from topofield_client import AsyncTopoFieldClient, TopoFieldClient
from topofield_client.requests import Requests

BUILDS = sorted(n for n, v in vars(Requests).items() if inspect.isfunction(v) and n[0] != "_")


@pytest.mark.parametrize("client", [TopoFieldClient, AsyncTopoFieldClient])
@pytest.mark.parametrize("name", BUILDS)
def test_every_call_is_a_method_of_both_http_clients(client: type, name: str) -> None:
    build, method = getattr(Requests, name), getattr(client, name)
    got, want = inspect.signature(method), inspect.signature(build)
    assert list(got.parameters.values()) == list(want.parameters.values())
    assert method.__doc__ == build.__doc__ and method.__doc__
    assert method.__qualname__ == f"{client.__name__}.{name}"
    assert inspect.iscoroutinefunction(method) == (client is AsyncTopoFieldClient)
    # the answer, not the Call: ``Call[list[ScenePublic]]`` reads ``list[ScenePublic]``
    call_type = str(want.return_annotation)
    assert call_type.startswith("Call[")
    assert got.return_annotation == call_type[len("Call[") : -1]


def test_bound_methods_resolve_their_types() -> None:
    """``typing.get_type_hints`` (pydantic, IDEs, docs tools) resolves the parameters and the
    answer type of a bound method as of a written-out one."""
    from topofield_client.models import RegionResult, ScenePublic

    hints = typing.get_type_hints(TopoFieldClient.regions)
    assert hints["return"] is RegionResult and hints["compact"] is bool
    assert typing.get_type_hints(AsyncTopoFieldClient.list_scenes)["return"] == list[ScenePublic]
    assert typing.get_type_hints(TopoFieldClient.delete_scene)["return"] is type(None)


def test_zenoh_queries_share_the_builder_and_its_bodies() -> None:
    """The zenoh client binds the queries it serves from the same builder; each such call
    carries its zenoh form, the region query's points serialised once for both transports."""
    pytest.importorskip("zenoh")
    from topofield_client.zenoh import ZenohTopoFieldClient

    for name in ("regions", "objects", "localize_text", "plan", "topomap", "search", "changes"):
        method = getattr(ZenohTopoFieldClient, name)
        assert (
            inspect.signature(method).parameters
            == inspect.signature(getattr(Requests, name)).parameters
        )
        assert method.__doc__ == getattr(Requests, name).__doc__
    call = Requests().regions("s", [[1.0, 2.0, 3.0]], compact=True)
    assert call.zenoh is not None and call.zenoh.resource == "regions"
    assert call.zenoh.payload() is call.content  # one serialisation
    neighbors = Requests().neighbors("s", 4, depth=2).zenoh
    assert neighbors is not None and neighbors.body == {"vertex": 4, "depth": 2}
    assert Requests().topomap("s").zenoh is not None
    assert Requests().localize_image("s", b"x", multipart=True).zenoh is None  # HTTP only
