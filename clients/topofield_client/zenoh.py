"""zenoh client of the TopoField service: queries, map and region streams, robot poses.

The service declares, per scene it holds, queryables that mirror the HTTP query endpoints and
speak the same JSON (the wire models of :mod:`topofield_client.models`)::

    topofield/<scene>/regions    get  RegionQuery     -> RegionResult
    topofield/<scene>/objects    get  ObjectQuery     -> ObjectResult
    topofield/<scene>/localize   get  LocalizeRequest -> LocalizeResult
    topofield/<scene>/plan       get  PlanRequest     -> PlanResult
    topofield/<scene>/topomap    get  {"format": "node-link"} (optional) -> the map document
    topofield/<scene>/topomap    sub  the map document, published whenever the map changes
    topofield/<scene>/robot/<robot>/pose    put  RobotPose
    topofield/<scene>/robot/<robot>/region  sub  RobotRegion (the answer to each pose)

Errors come back as an error reply carrying the problem document (RFC 9457, as HTTP's body) and
raise the same
:class:`~topofield_client.errors.TopoFieldAPIError` subclasses as the HTTP client. Several
service processes can share one zenoh network, each holding different scenes: a get for a scene
reaches the process that serves it.

```python
from topofield_client.zenoh import ZenohTopoFieldClient

with ZenohTopoFieldClient(connect=["tcp/127.0.0.1:7447"]) as tf:
    print(tf.regions("apartment", [[1.0, 2.0, 1.0]]).region)
    tf.subscribe_region("apartment", "robot1", lambda r: print(r.region))
    tf.publish_pose("apartment", "robot1", position=[1.0, 2.0, 1.0])
```

A service with zenoh authentication (``TOPOFIELD_ZENOH_USERS_FILE``) refuses a peer without
credentials: pass ``user=`` and ``password=`` (or, for mutual TLS, ``tls_root_ca=``,
``tls_certificate=`` and ``tls_private_key=`` on ``tls/`` endpoints). A service with an API
token drops poses from peers that did not authenticate (queries still answer).
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Concatenate, ParamSpec, TypeVar

import zenoh
from pydantic import BaseModel

from topofield_client.errors import TopoFieldClientError, TopoFieldTimeoutError, error_for
from topofield_client.models import (
    EdgePage,
    EdgeQuery,
    LocalizeResult,
    RobotRegion,
    TopoMapChanges,
    TopoMapPublic,
    VertexPage,
    VertexQuery,
    dumps_json,
)
from topofield_client.requests import Call, Requests, client_method, graph_body

__all__ = [
    "DEFAULT_PREFIX",
    "Subscription",
    "ZenohTopoFieldClient",
    "key",
    "make_config",
]

log = logging.getLogger(__name__)

DEFAULT_PREFIX = "topofield"
M = TypeVar("M", bound=BaseModel)
T = TypeVar("T")
P = ParamSpec("P")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def make_config(
    mode: str = "peer",
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    multicast: bool = False,
    gossip: bool = True,
    extra: Mapping[str, Any] | None = None,
    *,
    user: str | None = None,
    password: str | None = None,
    tls_root_ca: str | None = None,
    tls_certificate: str | None = None,
    tls_private_key: str | None = None,
) -> zenoh.Config:
    """A zenoh config from the flags the service and the clients share.

    Args:
        mode: ``peer`` or ``client``.
        connect: endpoints to connect to (``tcp/127.0.0.1:7447``).
        listen: endpoints to listen on.
        multicast: multicast scouting (off on shared networks and in tests).
        gossip: gossip scouting over the links it has (lets peers find each other through a
            common peer without multicast).
        extra: more config keys as ``{"dotted/key": json_value}``.
        user: zenoh user name (``transport/auth/usrpwd/user``), for a service that has
            ``TOPOFIELD_ZENOH_USERS_FILE``: without it such a service refuses the link.
        password: the user's password (``transport/auth/usrpwd/password``).
        tls_root_ca: PEM file of the CA the service's certificate is checked against
            (``transport/link/tls/root_ca_certificate``; ``tls/`` endpoints).
        tls_certificate: PEM file of this peer's client certificate (mutual TLS:
            ``transport/link/tls/connect_certificate``); its common name is what the
            service's ``TOPOFIELD_ZENOH_TLS_CLIENT_NAMES`` lists.
        tls_private_key: PEM file of the certificate's private key.
    """
    if (user is None) != (password is None):
        raise ValueError("give both user and password, or neither")
    if (tls_certificate is None) != (tls_private_key is None):
        raise ValueError("give both tls_certificate and tls_private_key, or neither")
    if mode not in ("peer", "client"):
        raise ValueError(f"zenoh mode must be 'peer' or 'client', got {mode!r}")
    doc: dict[str, Any] = {
        "mode": mode,
        "scouting": {
            "multicast": {"enabled": bool(multicast)},
            "gossip": {"enabled": bool(gossip)},
        },
    }
    if connect:
        doc["connect"] = {"endpoints": list(connect)}
    if listen:
        doc["listen"] = {"endpoints": list(listen)}
    transport: dict[str, Any] = {}
    if user is not None:
        transport["auth"] = {"usrpwd": {"user": user, "password": password}}
    tls: dict[str, Any] = {}
    if tls_root_ca is not None:
        tls["root_ca_certificate"] = str(tls_root_ca)
    if tls_certificate is not None:  # mutual TLS: zenoh sends it only with enable_mtls
        tls["connect_certificate"] = str(tls_certificate)
        tls["connect_private_key"] = str(tls_private_key)
        tls["enable_mtls"] = True
    if tls:
        transport["link"] = {"tls": tls}
    if transport:
        doc["transport"] = transport
    config: zenoh.Config = zenoh.Config.from_json5(json.dumps(doc))  # Any in the 3.10 stubs
    for k, v in (extra or {}).items():
        config.insert_json5(k, json.dumps(v))
    return config


def problem_of(raw: bytes) -> dict[str, Any]:
    """The problem document of an error reply or a robot's error message: the RFC 9457 document
    itself (as HTTP's body), or ``{"error": {problem}}`` (services before 0.2)."""
    try:
        doc = json.loads(raw)
    except ValueError:
        doc = None
    if isinstance(doc, dict) and isinstance(doc.get("error"), dict) and "status" not in doc:
        doc = doc["error"]
    if not isinstance(doc, dict) or not isinstance(doc.get("status"), int):
        return {"title": "Error", "status": 500, "detail": raw.decode(errors="replace")[:400]}
    return doc


def key(scene_id: str, *parts: str, prefix: str = DEFAULT_PREFIX) -> str:
    """The key expression ``<prefix>/<scene>/<parts...>`` (names are checked: no wildcards)."""
    if not _NAME.fullmatch(scene_id):
        raise ValueError(f"invalid scene id {scene_id!r}")
    return "/".join([prefix, scene_id, *parts])


def _check_robot(robot: str, wildcard: bool = False) -> str:
    if wildcard and robot == "*":
        return robot
    if not _NAME.fullmatch(robot):
        raise ValueError(f"invalid robot name {robot!r}: use 1-64 letters, digits, '_', '-' or '.'")
    return robot


class Subscription:
    """A live subscription; :meth:`close` stops it."""

    def __init__(self, subscriber: Any) -> None:
        self._subscriber = subscriber

    def close(self) -> None:
        """Undeclare the subscriber."""
        if self._subscriber is not None:
            self._subscriber.undeclare()
            self._subscriber = None

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _zenoh(
    build: Callable[Concatenate[Requests, P], Call[T]],
) -> Callable[Concatenate[ZenohTopoFieldClient, P], T]:
    """The client method that sends ``build``'s call as its zenoh get (:class:`ZenohQuery`)
    and returns its answer (its signature and docstring are ``build``'s)."""

    def method(self: ZenohTopoFieldClient, /, *args: P.args, **kwargs: P.kwargs) -> T:
        return self._ask(build(self._req, *args, **kwargs))

    return client_method(build, method, "ZenohTopoFieldClient")


class ZenohTopoFieldClient:
    """Queries and streams of TopoField services on a zenoh network.

    Args:
        connect: endpoints to connect to (a service's listen endpoint, or a router).
        listen: endpoints to listen on (peer mode).
        mode: ``peer`` or ``client``.
        multicast: multicast scouting (default off).
        gossip: gossip scouting (default on: finds the other services through the one it
            connects to).
        timeout: seconds to wait for a query's reply.
        prefix: key prefix (``topofield``).
        session: an open zenoh session to use (not closed by :meth:`close`).
        user: zenoh user name, for a service with zenoh authentication
            (``TOPOFIELD_ZENOH_USERS_FILE``): it refuses peers without one, and with an API
            token only authenticated peers may publish poses.
        password: the user's password.
        tls_root_ca: CA certificate (PEM) for ``tls/`` endpoints.
        tls_certificate: client certificate (PEM) for mutual TLS.
        tls_private_key: its private key (PEM).
    """

    def __init__(
        self,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        *,
        mode: str = "peer",
        multicast: bool = False,
        gossip: bool = True,
        timeout: float = 10.0,
        prefix: str = DEFAULT_PREFIX,
        session: zenoh.Session | None = None,
        user: str | None = None,
        password: str | None = None,
        tls_root_ca: str | None = None,
        tls_certificate: str | None = None,
        tls_private_key: str | None = None,
    ) -> None:
        self.timeout = float(timeout)
        self.prefix = prefix
        self._own = session is None
        self.session = session or zenoh.open(
            make_config(
                mode,
                connect,
                listen,
                multicast=multicast,
                gossip=gossip,
                user=user,
                password=password,
                tls_root_ca=tls_root_ca,
                tls_certificate=tls_certificate,
                tls_private_key=tls_private_key,
            )
        )
        self._subs: list[Subscription] = []
        self._req = Requests()

    # --- plumbing ----------------------------------------------------------------------------
    def key(self, scene_id: str, *parts: str) -> str:
        """The key expression of a scene's resource."""
        return key(scene_id, *parts, prefix=self.prefix)

    def get_json(self, scene_id: str, resource: str, body: Any = None) -> Any:
        """Query ``<prefix>/<scene>/<resource>`` with a JSON body; the first reply's JSON.

        Raises the TopoFieldAPIError subclass of an error reply, or TopoFieldTimeoutError when
        nobody answers (no service holds the scene, or it took longer than ``timeout``).
        """
        payload = dumps_json(body) if body is not None else None
        return json.loads(self._query(scene_id, resource, payload))

    def _query(self, scene_id: str, resource: str, payload: bytes | None) -> bytes:
        """The first ok reply's payload (errors raised as :meth:`get_json` says)."""
        k = self.key(scene_id, resource)
        replies = self.session.get(
            k,
            payload=payload,
            encoding=zenoh.Encoding.APPLICATION_JSON if payload is not None else None,
            timeout=self.timeout,
        )
        # Every reply is read: with several services on one network, the one holding the scene
        # answers and the others say 404 (their catch-all), in any order.
        errors: list[dict[str, Any]] = []
        for reply in replies:
            if reply.ok is not None:
                return bytes(reply.ok.payload.to_bytes())
            if reply.err is not None:  # zenoh's replies are one or the other
                errors.append(problem_of(reply.err.payload.to_bytes()))
        if errors:
            err = next((e for e in errors if e.get("status") != 404), errors[0])
            raise error_for(int(err.get("status", 500)), err, "zenoh error")
        raise TopoFieldTimeoutError(
            f"no reply on {k} within {self.timeout:g} s (is a service holding scene "
            f"{scene_id!r} on this zenoh network?)"
        )

    def _get(self, scene_id: str, resource: str, body: Any, model: type[M]) -> M:
        return model.model_validate_json(self._query(scene_id, resource, dumps_json(body)))

    def _ask(self, call: Call[T]) -> T:
        """The answer of ``call``'s zenoh form (errors raised as :meth:`get_json` says)."""
        q = call.zenoh
        if q is None:  # a builder method zenoh does not serve: a bug, not the caller's
            raise TopoFieldClientError(f"{call.method} {call.path} has no zenoh query")
        return call.parse(self._query(q.scene_id, q.resource, q.payload()))

    def close(self) -> None:
        """Stop the subscriptions and close the session (when this client opened it)."""
        for s in self._subs:
            s.close()
        self._subs.clear()
        if self._own and not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> ZenohTopoFieldClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- queries -----------------------------------------------------------------------------
    regions = _zenoh(Requests.regions)
    objects = _zenoh(Requests.objects)
    localize_text = _zenoh(Requests.localize_text)

    def localize_image(
        self, scene_id: str, image: bytes, top_k: int | None = None, heatmap: bool = False
    ) -> LocalizeResult:
        """Where was this view (PNG/JPEG bytes) taken?"""
        return self._ask(self._req.localize_image(scene_id, image, top_k, heatmap))

    plan = _zenoh(Requests.plan)
    topomap = _zenoh(Requests.topomap)

    def topomap_node_link(self, scene_id: str) -> dict[str, Any]:
        """The map as networkx node-link data."""
        doc = self._ask(self._req.topomap_node_link(scene_id))
        if not isinstance(doc, dict):
            raise TopoFieldClientError(f"the node-link map of {scene_id!r} is not an object")
        return doc

    # --- streams -----------------------------------------------------------------------------
    def _subscribe(
        self, k: str, parse: Callable[[bytes], Any], callback: Callable[[Any], None]
    ) -> Subscription:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                value = parse(sample.payload.to_bytes())
            except (ValueError, TypeError) as exc:
                log.warning("ignoring a malformed message on %s: %s", sample.key_expr, exc)
                return
            try:
                callback(value)
            except Exception:  # a user callback must not kill the subscriber
                log.exception("subscriber callback on %s failed", sample.key_expr)

        sub = Subscription(self.session.declare_subscriber(k, on_sample))
        self._subs.append(sub)
        return sub

    def subscribe_topomap(
        self, scene_id: str, callback: Callable[[TopoMapPublic], None]
    ) -> Subscription:
        """Call ``callback(map)`` (on a zenoh thread) every time the scene's map changes."""
        return self._subscribe(
            self.key(scene_id, "topomap"), TopoMapPublic.model_validate_json, callback
        )

    def subscribe_region(
        self, scene_id: str, robot: str, callback: Callable[[RobotRegion], None]
    ) -> Subscription:
        """Call ``callback(answer)`` for each region answer to ``robot``'s poses (``"*"``: every
        robot's)."""
        k = self.key(scene_id, "robot", _check_robot(robot, wildcard=True), "region")
        return self._subscribe(k, RobotRegion.model_validate_json, callback)

    def publish_pose(
        self,
        scene_id: str,
        robot: str,
        position: Sequence[float] | None = None,
        pose: Any = None,
        stamp: float | None = None,
    ) -> None:
        """Publish a robot's position (x, y, z) or 4x4 pose; the service answers on
        ``.../robot/<robot>/region``."""
        if (position is None) == (pose is None):
            raise TopoFieldClientError("give exactly one of position and pose")
        body: dict[str, Any] = {}
        if position is not None:
            body["position"] = [
                float(v) for v in (position.tolist() if hasattr(position, "tolist") else position)
            ]
        else:
            body["pose"] = pose.tolist() if hasattr(pose, "tolist") else pose
        if stamp is not None:
            body["stamp"] = stamp
        self.session.put(
            self.key(scene_id, "robot", _check_robot(robot), "pose"),
            json.dumps(body),
            encoding=zenoh.Encoding.APPLICATION_JSON,
        )

    # --- graph retrieval (``<prefix>/<scene>/graph/...``) ------------------------------------
    def vertices(self, scene_id: str, **filters: Any) -> VertexPage:
        """One page of vertices; ``filters`` are :class:`VertexQuery`'s fields (``class`` as
        ``class_name``)."""
        q = VertexQuery.model_validate(filters)
        return self._get(scene_id, "graph/vertices", graph_body(q), VertexPage)

    def edges(self, scene_id: str, **filters: Any) -> EdgePage:
        """One page of edges; ``filters`` are :class:`EdgeQuery`'s fields."""
        q = EdgeQuery.model_validate(filters)
        return self._get(scene_id, "graph/edges", graph_body(q), EdgePage)

    neighbors = _zenoh(Requests.neighbors)
    region_contents = _zenoh(Requests.region_contents)
    search = _zenoh(Requests.search)
    changes = _zenoh(Requests.changes)

    def subscribe_changes(
        self, scene_id: str, callback: Callable[[TopoMapChanges], None]
    ) -> Subscription:
        """Call ``callback(changes)`` with the change record of every write of the map (on
        ``<prefix>/<scene>/topomap/changes``; replay it with
        :func:`~topofield_client.models.apply_changes`)."""
        return self._subscribe(
            self.key(scene_id, "topomap", "changes"), TopoMapChanges.model_validate_json, callback
        )
