"""The service on zenoh: queryables mirroring the query endpoints, map publication, robot poses.

Per scene in the store (and every scene created later) the bridge declares::

    <prefix>/<scene>/regions | objects | localize | plan | topomap     queryables (JSON)
    <prefix>/<scene>/graph/vertices | edges | neighbors | contents | search | changes
                                                                        queryables (JSON)
    <prefix>/<scene>/robot/*/pose                                       subscriber

Queries are validated with the same wire models and limits as HTTP and answered by the same
code (:mod:`topofield_service.operations`); an error is an error reply carrying the RFC 9457
problem document itself, as HTTP's body (``application/problem+json``). A query under the prefix
for a scene this process does not serve gets a 404 problem at once (a catch-all queryable).
zenoh calls the callbacks on its own threads: they only hand the query to a worker pool, which
replies and then drops the query (that finalises it for the querier). No exception leaves a
callback, so a bad query never kills a queryable.

The map is published on ``<prefix>/<scene>/topomap`` whenever it changes (rebuild, update),
and the change record of that write (a ``TopoMapChanges`` document) on
``<prefix>/<scene>/topomap/changes``, so a robot keeps its copy in sync without re-downloading.
Each pose on ``.../robot/<robot>/pose`` is answered with the robot's region on
``.../robot/<robot>/region`` (poses of one robot are coalesced: a slow answer never queues a
backlog, the newest pose wins); a malformed pose gets its problem document on
``.../robot/<robot>/error``.

Access (:mod:`topofield_service.zenoh_auth`): the session listens on loopback unless told
otherwise; with an API token or zenoh authentication, a peer without credentials may query and
subscribe but its poses never reach the service (zenoh's access control drops them).

Lifecycle, scenes following the registry and pose coalescing are
:class:`~topofield_service.endpoints.SceneEndpoints`' (shared with the ROS 2 node).

Scale-out: several service processes on one zenoh network, each with its own store, declare
queryables only for their own scenes, so a get for a scene reaches the process holding it.
"""

from __future__ import annotations

import json
import logging
import threading
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import Any

import zenoh

from topofield.errors import InputError, SceneNotFoundError
from topofield.scene import Scene
from topofield_client.models import (
    EdgeQuery,
    GraphSearch,
    LocalizeRequest,
    NeighborsQuery,
    ObjectQuery,
    PlanRequest,
    RobotPose,
    VertexQuery,
)
from topofield_client.zenoh import key as make_key
from topofield_service import graph
from topofield_service import operations as ops
from topofield_service.endpoints import SceneEndpoints, Undeclarable, undeclare_quietly
from topofield_service.problems import TooLargeError, problem_for
from topofield_service.registry import SceneEvent, SceneRegistry, ServiceStore
from topofield_service.settings import Settings
from topofield_service.zenoh_auth import access_summary

__all__ = ["RESOURCES", "ZenohBridge"]

log = logging.getLogger(__name__)

RESOURCES = ("regions", "objects", "localize", "plan", "topomap")
RAW_BODY = frozenset({"regions"})
"""Resources whose handler reads the raw payload itself (the fast JSON path of many points)."""
GRAPH_RESOURCES = ("vertices", "edges", "neighbors", "contents", "search", "changes")
"""Queryables under ``<prefix>/<scene>/graph/``."""
MAX_POSE_BYTES = 64 * 1024
_JSON = zenoh.Encoding.APPLICATION_JSON
_PROBLEM = zenoh.Encoding("application/problem+json")
"""Error replies and robot errors: RFC 9457 problem documents, as HTTP sends them."""


def _handlers(limits: ops.Limits) -> dict[str, Callable[[Scene, Any], bytes]]:
    def regions(scene: Scene, raw: Any) -> bytes:  # the raw payload (RAW_BODY)
        return ops.regions_json(scene, raw or b"", limits)

    def objects(scene: Scene, body: Any) -> bytes:
        return (
            ops.infer_objects(scene, ObjectQuery.model_validate(body), limits)
            .model_dump_json()
            .encode()
        )

    def localize(scene: Scene, body: Any) -> bytes:
        req = LocalizeRequest.model_validate(body)
        return ops.localize(scene, req, limits).model_dump_json().encode()

    def plan(scene: Scene, body: Any) -> bytes:
        return ops.plan_route(scene, PlanRequest.model_validate(body)).model_dump_json().encode()

    def topomap(scene: Scene, body: Any) -> bytes:
        fmt = (body or {}).get("format", "topofield") if isinstance(body, dict) else "topofield"
        if fmt not in ("topofield", "node-link"):
            raise InputError(f"format must be 'topofield' or 'node-link', got {fmt!r}")
        return ops.topomap_bytes(scene, fmt)

    return {
        "regions": regions,
        "objects": objects,
        "localize": localize,
        "plan": plan,
        "topomap": topomap,
        **_graph_handlers(),
    }


def _take_int(body: Any, name: str) -> tuple[int, dict[str, Any]]:
    """``body[name]`` (a vertex id) and the rest of the body."""
    if not isinstance(body, dict) or name not in body:
        raise InputError(f"the query needs a JSON object with {name!r}")
    rest = dict(body)
    value = rest.pop(name)
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise InputError(f"{name} must be a vertex id (an integer >= 0), got {value!r}")
    return value, rest


def _graph_handlers() -> dict[str, Callable[[Scene, Any], bytes]]:
    """``graph/<resource>`` bodies: the JSON the HTTP routes take as query parameters."""

    def vertices(scene: Scene, body: Any) -> bytes:
        q = VertexQuery.model_validate(body or {})
        return graph.find_vertices(scene, q).model_dump_json(by_alias=True).encode()

    def edges(scene: Scene, body: Any) -> bytes:
        q = EdgeQuery.model_validate(body or {})
        return graph.find_edges(scene, q).model_dump_json(by_alias=True).encode()

    def neighbors(scene: Scene, body: Any) -> bytes:
        vid, rest = _take_int(body, "vertex")
        q = NeighborsQuery.model_validate(rest)
        return graph.neighbors(scene, vid, q).model_dump_json(by_alias=True).encode()

    def contents(scene: Scene, body: Any) -> bytes:
        rid, rest = _take_int(body, "region")
        if rest:
            raise InputError(f"unknown fields {sorted(rest)}: contents takes 'region' only")
        return graph.region_contents(scene, rid).model_dump_json(by_alias=True).encode()

    def search(scene: Scene, body: Any) -> bytes:
        q = GraphSearch.model_validate(body)
        return graph.search(scene, q).model_dump_json(by_alias=True).encode()

    def changes(scene: Scene, body: Any) -> bytes:
        since, rest = _take_int(body, "since")
        if rest:
            raise InputError(f"unknown fields {sorted(rest)}: changes takes 'since' only")
        return graph.topomap_changes(scene, since).model_dump_json(by_alias=True).encode()

    return {
        f"graph/{name}": fn
        for name, fn in (
            ("vertices", vertices),
            ("edges", edges),
            ("neighbors", neighbors),
            ("contents", contents),
            ("search", search),
            ("changes", changes),
        )
    }


class ZenohBridge(SceneEndpoints[list[Undeclarable], bytes]):
    """One zenoh session serving the scenes of one service process."""

    def __init__(
        self,
        settings: Settings,
        store: ServiceStore,
        registry: SceneRegistry,
        limits: ops.Limits,
        executor: ThreadPoolExecutor,
    ) -> None:
        super().__init__(settings, store, registry, executor)
        self.limits = limits
        self.prefix = settings.zenoh_prefix
        self._handlers = _handlers(limits)
        self.published = 0
        """Map publications so far."""
        self.queries: Counter[str] = Counter()
        """Queries received so far by kind (``regions``, ..., ``pose``: the ``/metrics``)."""
        self._count_lock = threading.Lock()
        self.robot_listeners: list[Callable[[str, dict[str, Any]], None]] = []
        """Called with ``(scene_id, RobotRegion as a dict)`` for every pose answered (the
        dashboards' event streams)."""
        self._catch_all: Undeclarable | None = None

    def key(self, scene_id: str, *parts: str) -> str:
        """``<prefix>/<scene>/<parts>``."""
        return make_key(scene_id, *parts, prefix=self.prefix)

    # --- lifecycle and scenes (SceneEndpoints) -----------------------------------------------
    def _opened(self, session: zenoh.Session) -> None:
        # ``<prefix>/**``: a query for a scene this process does not serve gets a 404 at once,
        # not a timeout (queries of its own scenes are left to their queryables: no reply here)
        self._catch_all = session.declare_queryable(f"{self.prefix}/**", self._on_any_query)

    def _closing(self) -> None:
        if self._catch_all is not None:
            undeclare_quietly(self._catch_all)
            self._catch_all = None

    def _on_any_query(self, query: zenoh.Query) -> None:
        """zenoh thread: 404 for a scene not served here (never blocks, never raises)."""
        try:
            k = str(query.key_expr)
            scene_id = k[len(self.prefix) + 1 :].split("/", 1)[0]
            if scene_id in self.scenes():
                query.drop()  # its own queryables answer
                return
            with query:
                self._reply_error(query, k, SceneNotFoundError(f"no scene {scene_id!r}"))
        except Exception:
            log.debug("catch-all reply failed", exc_info=True)

    def _started(self) -> None:
        s = self.settings
        assert self.session is not None
        log.info(
            "zenoh %s session %s: listen %s, connect %s, %d scenes; %s",
            s.zenoh_mode,
            self.session.zid(),
            s.zenoh_listen_endpoints,
            s.zenoh_connect,
            len(self._scenes),
            access_summary(s),
        )

    def _declare_scene(self, scene_id: str) -> list[Undeclarable]:
        """The queryables and the pose subscriber of a scene."""
        assert self.session is not None
        entities: list[Undeclarable] = [
            self.session.declare_queryable(
                self.key(scene_id, r), partial(self._on_query, scene_id, r)
            )
            for r in RESOURCES
        ]
        entities += [
            self.session.declare_queryable(
                self.key(scene_id, "graph", r), partial(self._on_query, scene_id, f"graph/{r}")
            )
            for r in GRAPH_RESOURCES
        ]
        entities.append(
            self.session.declare_subscriber(
                self.key(scene_id, "robot", "*", "pose"), partial(self._on_pose, scene_id)
            )
        )
        return entities

    def _undeclare_scene(self, entities: list[Undeclarable]) -> None:
        for e in entities:
            undeclare_quietly(e)

    def _scene_event(self, event: SceneEvent, scene: Scene | None) -> None:
        if event == "changed" and scene is not None:
            self.publish_topomap(scene)

    def publish_topomap(self, scene: Scene) -> None:
        """Put the scene's current map on ``<prefix>/<scene>/topomap``."""
        if not self.is_open or scene.topomap is None:
            return
        assert self.session is not None
        self.session.put(
            self.key(scene.scene_id, "topomap"), ops.topomap_bytes(scene), encoding=_JSON
        )
        self.published += 1
        self.publish_changes(scene)

    def publish_changes(self, scene: Scene) -> None:
        """Put the change record of the scene's latest map write on
        ``<prefix>/<scene>/topomap/changes`` (nothing after a rebuild: no record)."""
        from topofield.store import read_changes

        records = read_changes(scene.bundle)
        if not self.is_open or not records:
            return
        assert self.session is not None
        doc = graph.topomap_changes(scene, int(records[-1]["from_revision"]))
        self.session.put(
            self.key(scene.scene_id, "topomap", "changes"),
            doc.model_dump_json(by_alias=True),
            encoding=_JSON,
        )

    # --- queries -----------------------------------------------------------------------------
    def _on_query(self, scene_id: str, resource: str, query: zenoh.Query) -> None:
        """zenoh thread: hand the query to the pool (never block here, never raise)."""
        with self._count_lock:
            self.queries[resource] += 1
        try:
            self._pool.submit(self._answer, scene_id, resource, query)
        except RuntimeError:  # shutting down
            self._reply_error(query, self.key(scene_id, resource), RuntimeError("shutting down"))

    def _raw(self, query: zenoh.Query) -> bytes | None:
        if query.payload is None:
            return None
        raw = query.payload.to_bytes()
        if len(raw) > self.settings.max_body_bytes:
            raise TooLargeError(
                f"query payload is {len(raw)} bytes, more than {self.settings.max_body_bytes}"
            )
        return raw

    def _body(self, query: zenoh.Query) -> Any:
        raw = self._raw(query)
        return ops.loads_strict(raw) if raw is not None and raw.strip() else None

    def _answer(self, scene_id: str, resource: str, query: zenoh.Query) -> None:
        k = self.key(scene_id, resource)
        try:
            with query:
                try:
                    body = self._raw(query) if resource in RAW_BODY else self._body(query)
                    if resource == "topomap" and body is None:
                        fmt = query.parameters.get("format")
                        body = {"format": fmt} if fmt else None
                    scene = self.registry.get(scene_id)
                    data = self._handlers[resource](scene, body)
                except Exception as exc:
                    self._reply_error(query, k, exc)
                else:
                    query.reply(k, data, encoding=_JSON)
        except Exception:  # the query itself failed (e.g. the querier is gone)
            log.debug("zenoh reply on %s failed", k, exc_info=True)

    @staticmethod
    def _reply_error(query: zenoh.Query, k: str, exc: BaseException) -> None:
        """The problem document itself (RFC 9457), as HTTP's body would be."""
        p = problem_for(exc, k)
        doc = p.model_dump(mode="json", exclude_none=True)
        try:
            query.reply_err(json.dumps(doc), encoding=_PROBLEM)
        except Exception:
            log.debug("zenoh error reply on %s failed", k, exc_info=True)

    # --- robot poses -------------------------------------------------------------------------
    def _on_pose(self, scene_id: str, sample: zenoh.Sample) -> None:
        """zenoh thread: keep the newest pose per robot, answer from the pool."""
        with self._count_lock:
            self.queries["pose"] += 1
        try:
            robot = str(sample.key_expr).split("/")[-2]
            self._keep_pose(scene_id, robot, sample.payload.to_bytes())
        except Exception:
            log.exception("pose on %s dropped", sample.key_expr)

    def _answer_pose(self, scene_id: str, robot: str, pose: bytes) -> None:
        """The region of a pose on ``.../robot/<robot>/region``, or the problem on ``.../error``."""
        try:
            if len(pose) > MAX_POSE_BYTES:
                raise TooLargeError("a pose message is larger than 64 KiB")
            msg = RobotPose.model_validate(ops.loads_strict(pose))
            answer = ops.robot_region(self.registry.get(scene_id), robot, msg)
            out = self.key(scene_id, "robot", robot, "region")
            data = answer.model_dump_json().encode()
            for fn in self.robot_listeners:
                try:
                    fn(scene_id, answer.model_dump(mode="json"))
                except Exception:
                    log.exception("robot listener failed")
        except Exception as exc:
            p = problem_for(exc, self.key(scene_id, "robot", robot, "pose"))
            log.warning("bad pose from robot %s in %s: %s", robot, scene_id, p.detail)
            out = self.key(scene_id, "robot", robot, "error")
            data = json.dumps(p.model_dump(mode="json", exclude_none=True)).encode()
        try:
            if self.is_open:
                assert self.session is not None
                self.session.put(out, data, encoding=_JSON)
        except Exception:
            log.exception("cannot publish on %s", out)
