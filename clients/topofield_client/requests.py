"""The service's API as data, sans-IO: what every client sends and how it reads the answer.

Two layers, neither of which touches a socket:

- transport-neutral bodies (:func:`regions_body`, :func:`plan_body`, :func:`vertex_query`, ...):
  the JSON the HTTP routes and the zenoh queryables take alike, built from a client method's
  arguments once, for the sync and async HTTP clients and the zenoh client;
- :class:`Requests`: each operation as a :class:`Call` (method, path, body, query string, how
  to parse the answer's bytes, and where zenoh serves it the same query as a
  :class:`ZenohQuery`), which :mod:`topofield_client.sync` and :mod:`topofield_client.aio` send
  with httpx and :mod:`topofield_client.zenoh` as a zenoh get. Each method's signature and
  docstring are written here once: the clients bind them (:func:`client_method`).
"""

from __future__ import annotations

import base64
import functools
import inspect
import json
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar
from urllib.parse import quote

from pydantic import BaseModel

from topofield_client.arrays import NPY, RegionArrays, npy_points, parse_region_npy
from topofield_client.models import (
    BuildOptions,
    EdgePage,
    EdgePublic,
    EdgeQuery,
    FloorsPublic,
    FrameIn,
    FramesUpdate,
    GraphSearch,
    GraphSearchResult,
    Health,
    JobPublic,
    JobsPublic,
    LocalizeResult,
    NeighborsResult,
    ObjectResult,
    OccupancyPublic,
    PlanResult,
    Readiness,
    RegionContentsPublic,
    RegionLayoutPublic,
    RegionLayoutUpdate,
    RegionResult,
    RegionsSaved,
    ScanPublic,
    ScansPublic,
    SceneCreate,
    ScenePublic,
    ScenesPublic,
    SyntheticSpec,
    TopoMapChanges,
    TopoMapPublic,
    VertexPage,
    VertexPublic,
    VertexQuery,
    dumps_json,
    point_lists,
    points_payload,
)
from topofield_client.wire import Points, Position

__all__ = [
    "Call",
    "Requests",
    "ZenohQuery",
    "client_method",
    "edge_query",
    "graph_body",
    "graph_search",
    "localize_image_body",
    "localize_text_body",
    "neighbors_options",
    "objects_body",
    "plan_body",
    "query_params",
    "regions_body",
    "vertex_query",
]

T = TypeVar("T")
M = TypeVar("M", bound=BaseModel)
F = TypeVar("F", bound=Callable[..., Any])


# --- bodies (HTTP and zenoh alike) -------------------------------------------------------------
def regions_body(points: Points, probabilities: bool | None, compact: bool) -> dict[str, Any]:
    """``RegionQuery``: points (a numpy array stays one, for :func:`dumps_json`), metres."""
    body: dict[str, Any] = {"points": points_payload(points)}
    if probabilities is not None:
        body["probabilities"] = probabilities
    if compact:
        body["compact"] = True
    return body


def objects_body(points: Points, scores: bool) -> dict[str, Any]:
    """``ObjectQuery``: (x, y, z) points, metres."""
    return {"points": point_lists(points), "scores": scores}


def localize_text_body(text: str, top_k: int | None, heatmap: bool) -> dict[str, Any]:
    """``LocalizeRequest`` of a text."""
    body: dict[str, Any] = {"text": text, "heatmap": heatmap}
    if top_k is not None:
        body["top_k"] = top_k
    return body


def localize_image_body(image: bytes, top_k: int | None, heatmap: bool) -> dict[str, Any]:
    """``LocalizeRequest`` of an image (PNG / JPEG bytes, sent as base64)."""
    body: dict[str, Any] = {
        "image_base64": base64.b64encode(image).decode("ascii"),
        "heatmap": heatmap,
    }
    if top_k is not None:
        body["top_k"] = top_k
    return body


def plan_body(start: Position | int | str, goal: int | str) -> dict[str, Any]:
    """``PlanRequest``: a start position (a numpy array as a list) / vertex id / text, and a
    goal vertex id (a numpy integer as an int) / text."""
    if hasattr(start, "tolist"):
        start = start.tolist()
    if hasattr(goal, "item"):
        goal = goal.item()
    return {"start": start, "goal": goal}


def vertex_query(
    node_type: str | None,
    class_name: str | None,
    class_match: str,
    region: int | str | None,
    near: Sequence[float] | None,
    radius: float | None,
    k: int | None,
    min_confidence: float | None,
    limit: int,
    cursor: str | None,
) -> VertexQuery:
    """The filters of a vertex page, validated (``near``: x, y, z metres)."""
    return VertexQuery.model_validate(
        {
            "node_type": node_type,
            "class": class_name,
            "class_match": class_match,
            "region": region,
            "near": list(near) if near is not None else None,
            "radius": radius,
            "k": k,
            "min_confidence": min_confidence,
            "limit": limit,
            "cursor": cursor,
        }
    )


def edge_query(
    edge_type: str | None,
    start: int | None,
    end: int | None,
    vertex: int | None,
    relationship: str | None,
    limit: int,
    cursor: str | None,
) -> EdgeQuery:
    """The filters of an edge page, validated."""
    return EdgeQuery.model_validate(
        {
            "edge_type": edge_type,
            "start": start,
            "end": end,
            "vertex": vertex,
            "relationship": relationship,
            "limit": limit,
            "cursor": cursor,
        }
    )


def graph_search(
    text: str, node_type: str | None, near: Sequence[float] | None, limit: int
) -> GraphSearch:
    """A text search of the map's vertices, validated (``near``: x, y, z metres)."""
    return GraphSearch.model_validate(
        {
            "text": text,
            "node_type": node_type,
            "near": list(near) if near is not None else None,
            "limit": limit,
        }
    )


def neighbors_options(depth: int, edge_type: Sequence[str] | None) -> dict[str, Any]:
    """``NeighborsQuery``: hops and edge types (none: all)."""
    options: dict[str, Any] = {"depth": depth}
    if edge_type:
        options["edge_type"] = list(edge_type)
    return options


def query_params(model: BaseModel) -> dict[str, Any]:
    """A query model as query-string parameters (``near`` as ``x,y,z``)."""
    out = model.model_dump(mode="json", by_alias=True, exclude_none=True, exclude_defaults=True)
    if "near" in out:
        out["near"] = ",".join(repr(float(x)) for x in out["near"])
    return out


def graph_body(model: BaseModel) -> dict[str, Any]:
    """A query model as a JSON body (wire names, no nulls)."""
    return model.model_dump(mode="json", by_alias=True, exclude_none=True)


# --- HTTP calls ----------------------------------------------------------------------------------
@dataclass
class Call(Generic[T]):
    """One HTTP request and how to read its answer (a ``T``, from the response's bytes)."""

    method: str
    path: str
    parse: Callable[[bytes], T]
    json: Any = None
    params: dict[str, Any] | None = None
    files: dict[str, Any] | None = None
    data: dict[str, Any] | None = None
    content: bytes | None = None
    """A JSON body already serialised (instead of ``json``)."""
    ok_statuses: tuple[int, ...] = field(default=())
    """Statuses >= 400 that are answers, not errors (readiness: 503)."""
    headers: Mapping[str, str] | None = None
    """Request headers beyond the client's own (a body that is not JSON says its type)."""
    parse_with_headers: Callable[[bytes, Mapping[str, str]], T] | None = None
    """Reads the answer from its bytes and the response headers (instead of ``parse``)."""
    zenoh: ZenohQuery | None = None
    """The same query on zenoh, where the service has it (its reply's bytes read by ``parse``)."""


@dataclass(frozen=True)
class ZenohQuery:
    """A call's zenoh form: a get on ``<prefix>/<scene_id>/<resource>`` with a JSON ``body``
    (the queryables of :mod:`topofield_client.zenoh`)."""

    scene_id: str
    resource: str
    body: Any = None
    """A JSON value, or its bytes already serialised (the region query's points, once)."""

    def payload(self) -> bytes | None:
        """The body as the get's payload (none: no payload)."""
        if self.body is None or isinstance(self.body, bytes):
            return self.body
        return dumps_json(self.body)


def client_method(build: Callable[..., Call[Any]], method: F, owner: str) -> F:
    """``method``, a client's adapter that sends what ``build`` (a :class:`Requests` method)
    returns, dressed as ``build``: its name, docstring and parameters (``inspect.signature``,
    ``help()``), answering the ``T`` of ``Call[T]``; ``owner`` is the client class's name."""
    module = method.__module__
    functools.update_wrapper(method, build)
    method.__module__ = module
    method.__qualname__ = f"{owner}.{build.__name__}"
    signature = inspect.signature(build)
    answer = _answer_type(signature.return_annotation)
    method.__signature__ = signature.replace(return_annotation=answer)  # type: ignore[attr-defined]
    method.__annotations__ = {**build.__annotations__, "return": answer}
    return method


def _answer_type(annotation: Any) -> Any:
    """``T`` of ``Call[T]`` (a string under postponed annotations, PEP 563)."""
    if isinstance(annotation, str):
        inner = annotation.removeprefix("Call[").removesuffix("]")
        return inner if inner != annotation else annotation
    args = typing.get_args(annotation)
    return args[0] if args else Any


def _model(cls: type[M]) -> Callable[[bytes], M]:
    return cls.model_validate_json


def _none(_: bytes) -> None:
    return None


def _none_parse(_: bytes) -> Any:
    """``parse`` of a call read by its ``parse_with_headers`` (never called)."""
    raise AssertionError("this answer is read with its headers")


def _json(content: bytes) -> Any:
    return json.loads(content)


def _bytes(content: bytes) -> bytes:
    return content


def _seg(value: str | int) -> str:
    """A path segment, percent-encoded."""
    return quote(str(value), safe="")


def _dump(model: BaseModel) -> Any:
    return model.model_dump(mode="json", exclude_unset=False)


class Requests:
    """The service's API as :class:`Call` s, one method per operation.

    Each method's parameters and docstring are those of the clients' method of the same name:
    :class:`~topofield_client.TopoFieldClient`, its asyncio twin and (for the queries zenoh
    serves) :class:`~topofield_client.zenoh.ZenohTopoFieldClient` bind them with
    :func:`client_method` instead of writing them again.
    """

    # --- service -----------------------------------------------------------------------------
    def health(self) -> Call[Health]:
        """Liveness (``GET /healthz``)."""
        return Call("GET", "/healthz", _model(Health))

    def ready(self) -> Call[Readiness]:
        """Readiness (``GET /readyz``); ``ready`` is False while the service starts."""
        return Call("GET", "/readyz", _model(Readiness), ok_statuses=(503,))

    # --- scenes and jobs -------------------------------------------------------------------
    def list_scenes(self) -> Call[list[ScenePublic]]:
        """Every scene in the store."""
        return Call("GET", "/v1/scenes", lambda c: ScenesPublic.model_validate_json(c).scenes)

    def get_scene(self, scene_id: str) -> Call[ScenePublic]:
        """One scene's manifest summary."""
        return Call("GET", f"/v1/scenes/{_seg(scene_id)}", _model(ScenePublic))

    def delete_scene(self, scene_id: str) -> Call[None]:
        """Delete a scene (409 while a job builds or updates it)."""
        return Call("DELETE", f"/v1/scenes/{_seg(scene_id)}", _none)

    def create_scene(
        self,
        scene_id: str | SceneCreate,
        *,
        scan_path: str | None = None,
        synthetic: SyntheticSpec | Mapping[str, Any] | None = None,
        build: BuildOptions | Mapping[str, Any] | None = None,
        replace: bool = False,
    ) -> Call[JobPublic]:
        """Start building a scene from a server-side scan or a synthetic spec; returns the job."""
        if isinstance(scene_id, SceneCreate):
            body = scene_id
        else:
            body = SceneCreate(
                scene_id=scene_id,
                scan_path=scan_path,
                synthetic=SyntheticSpec.model_validate(synthetic)
                if synthetic is not None
                else None,
                build=BuildOptions.model_validate(build or {}),
                replace=replace,
            )
        return Call("POST", "/v1/scenes", _model(JobPublic), json=_dump(body))

    def list_jobs(
        self, scene_id: str | None = None, state: str | None = None
    ) -> Call[list[JobPublic]]:
        """Jobs, newest first (optionally of one scene / in one state)."""
        params = {k: v for k, v in (("scene_id", scene_id), ("state", state)) if v is not None}
        return Call(
            "GET",
            "/v1/jobs",
            lambda c: JobsPublic.model_validate_json(c).jobs,
            params=params or None,
        )

    def get_job(self, job_id: str) -> Call[JobPublic]:
        """A job's state, stage and progress."""
        return Call("GET", f"/v1/jobs/{_seg(job_id)}", _model(JobPublic))

    def cancel_job(self, job_id: str) -> Call[JobPublic]:
        """Ask a job to stop (a queued one is cancelled at once)."""
        return Call("DELETE", f"/v1/jobs/{_seg(job_id)}", _model(JobPublic))

    # --- queries ---------------------------------------------------------------------------
    def regions(
        self,
        scene_id: str,
        points: Points,
        probabilities: bool | None = None,
        compact: bool = False,
    ) -> Call[RegionResult]:
        """Region of each (x, y, z) point, metres. ``compact``: no label string per point
        (:meth:`RegionResult.region_labels` gives them) and probabilities only when asked for
        (``probabilities``: default yes, or no when compact)."""
        content = dumps_json(regions_body(points, probabilities, compact))
        return Call(
            "POST",
            f"/v1/scenes/{_seg(scene_id)}/regions",
            _model(RegionResult),
            content=content,
            zenoh=ZenohQuery(scene_id, "regions", content),
        )

    def regions_npy(self, scene_id: str, points: Points) -> Call[RegionArrays]:
        """Region of each (x, y, z) point, metres, with the points sent as one ``.npy`` array
        and the answer read back as arrays (``index``, ``confidence``, ``vertex``, ``labels``):
        the bulk path, for thousands of points. Needs numpy (points: an (N, 3) array)."""
        return Call(
            "POST",
            f"/v1/scenes/{_seg(scene_id)}/regions/npy",
            _none_parse,
            content=npy_points(points),
            headers={"Content-Type": NPY, "Accept": NPY},
            parse_with_headers=parse_region_npy,
        )

    def objects(self, scene_id: str, points: Points, scores: bool = False) -> Call[ObjectResult]:
        """Object at each (x, y, z) point (None = background)."""
        body = objects_body(points, scores)
        return Call(
            "POST",
            f"/v1/scenes/{_seg(scene_id)}/objects",
            _model(ObjectResult),
            json=body,
            zenoh=ZenohQuery(scene_id, "objects", body),
        )

    def localize_text(
        self, scene_id: str, text: str, top_k: int | None = None, heatmap: bool = False
    ) -> Call[LocalizeResult]:
        """Where is ``text`` ("sink in the kitchen")?"""
        body = localize_text_body(text, top_k, heatmap)
        return Call(
            "POST",
            f"/v1/scenes/{_seg(scene_id)}/localize",
            _model(LocalizeResult),
            json=body,
            zenoh=ZenohQuery(scene_id, "localize", body),
        )

    def localize_image(
        self,
        scene_id: str,
        image: bytes,
        top_k: int | None = None,
        heatmap: bool = False,
        multipart: bool = False,
    ) -> Call[LocalizeResult]:
        """Where was this view (PNG/JPEG bytes) taken? ``multipart`` uploads it as a file."""
        path = f"/v1/scenes/{_seg(scene_id)}/localize"
        if multipart:
            data = {"heatmap": "true" if heatmap else "false"}
            if top_k is not None:
                data["top_k"] = str(top_k)
            return Call(
                "POST",
                f"{path}/image",
                _model(LocalizeResult),
                files={"image": ("image", image, "application/octet-stream")},
                data=data,
            )
        body = localize_image_body(image, top_k, heatmap)
        return Call(
            "POST",
            path,
            _model(LocalizeResult),
            json=body,
            zenoh=ZenohQuery(scene_id, "localize", body),
        )

    def plan(self, scene_id: str, start: Position | int | str, goal: int | str) -> Call[PlanResult]:
        """Route from a position / vertex id / text to a vertex id / text."""
        body = plan_body(start, goal)
        return Call(
            "POST",
            f"/v1/scenes/{_seg(scene_id)}/plan",
            _model(PlanResult),
            json=body,
            zenoh=ZenohQuery(scene_id, "plan", body),
        )

    def add_frames(
        self,
        scene_id: str,
        frames: Sequence[FrameIn | Mapping[str, Any]],
        instance_labels: Mapping[int | str, str] | None = None,
    ) -> Call[JobPublic]:
        """Queue posed RGB-D frames for a map update; returns the job."""
        body = FramesUpdate(
            frames=[FrameIn.model_validate(f) for f in frames],
            instance_labels={str(k): v for k, v in (instance_labels or {}).items()},
        )
        return Call(
            "POST", f"/v1/scenes/{_seg(scene_id)}/frames", _model(JobPublic), json=_dump(body)
        )

    # --- the map ---------------------------------------------------------------------------
    def topomap(self, scene_id: str) -> Call[TopoMapPublic]:
        """The topometric map."""
        return Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap",
            _model(TopoMapPublic),
            zenoh=ZenohQuery(scene_id, "topomap"),
        )

    def topomap_node_link(self, scene_id: str) -> Call[dict[str, Any]]:
        """The map as networkx node-link data."""
        return Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap",
            _json,
            params={"format": "node-link"},
            zenoh=ZenohQuery(scene_id, "topomap", {"format": "node-link"}),
        )

    def vertex(self, scene_id: str, vertex_id: int) -> Call[VertexPublic]:
        """One vertex of the map."""
        return Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap/vertices/{_seg(vertex_id)}",
            _model(VertexPublic),
        )

    def edge(self, scene_id: str, edge_id: int) -> Call[EdgePublic]:
        """One edge of the map."""
        return Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap/edges/{_seg(edge_id)}",
            _model(EdgePublic),
        )

    def topomap_png(self, scene_id: str, floor: int | None = None) -> Call[bytes]:
        """A top-down picture of the map (PNG bytes); ``floor``: one storey of a building."""
        params = {} if floor is None else {"floor": floor}
        return Call("GET", f"/v1/scenes/{_seg(scene_id)}/topomap.png", _bytes, params=params)

    def floors(self, scene_id: str) -> Call[FloorsPublic]:
        """The scene's storeys ("floor 1" the lowest) and the stairs between them."""
        return Call("GET", f"/v1/scenes/{_seg(scene_id)}/floors", _model(FloorsPublic))

    def occupancy(self, scene_id: str, floor: int | None = None) -> Call[OccupancyPublic]:
        """Where the occupancy image of the scene (``floor``: of that storey) lies in the world."""
        params = {} if floor is None else {"floor": floor}
        return Call(
            "GET", f"/v1/scenes/{_seg(scene_id)}/occupancy", _model(OccupancyPublic), params=params
        )

    # --- graph retrieval -------------------------------------------------------------------
    def vertices(
        self,
        scene_id: str,
        *,
        node_type: str | None = None,
        class_name: str | None = None,
        class_match: str = "exact",
        region: int | str | None = None,
        near: Sequence[float] | None = None,
        radius: float | None = None,
        k: int | None = None,
        min_confidence: float | None = None,
        limit: int = 100,
        cursor: str | None = None,
    ) -> Call[VertexPage]:
        """One page of the vertices passing the filters (``next_cursor`` for the next)."""
        q = vertex_query(
            node_type,
            class_name,
            class_match,
            region,
            near,
            radius,
            k,
            min_confidence,
            limit,
            cursor,
        )
        return Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap/vertices",
            _model(VertexPage),
            params=query_params(q),
            zenoh=ZenohQuery(scene_id, "graph/vertices", graph_body(q)),
        )

    def edges(
        self,
        scene_id: str,
        *,
        edge_type: str | None = None,
        start: int | None = None,
        end: int | None = None,
        vertex: int | None = None,
        relationship: str | None = None,
        limit: int = 100,
        cursor: str | None = None,
    ) -> Call[EdgePage]:
        """One page of the edges passing the filters."""
        q = edge_query(edge_type, start, end, vertex, relationship, limit, cursor)
        return Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap/edges",
            _model(EdgePage),
            params=query_params(q),
            zenoh=ZenohQuery(scene_id, "graph/edges", graph_body(q)),
        )

    def neighbors(
        self,
        scene_id: str,
        vertex_id: int,
        depth: int = 1,
        edge_type: Sequence[str] | None = None,
    ) -> Call[NeighborsResult]:
        """The subgraph within ``depth`` hops of a vertex."""
        options = neighbors_options(depth, edge_type)
        return Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap/vertices/{_seg(vertex_id)}/neighbors",
            _model(NeighborsResult),
            params=options,
            zenoh=ZenohQuery(scene_id, "graph/neighbors", {"vertex": vertex_id, **options}),
        )

    def region_contents(self, scene_id: str, region_id: int) -> Call[RegionContentsPublic]:
        """A region with its objects, entrances and adjacent regions."""
        return Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/regions/{_seg(region_id)}/contents",
            _model(RegionContentsPublic),
            zenoh=ZenohQuery(scene_id, "graph/contents", {"region": region_id}),
        )

    def search(
        self,
        scene_id: str,
        text: str,
        node_type: str | None = None,
        near: Sequence[float] | None = None,
        limit: int = 10,
    ) -> Call[GraphSearchResult]:
        """Vertices ranked for a text (those it names first)."""
        q = graph_search(text, node_type, near, limit)
        return Call(
            "POST",
            f"/v1/scenes/{_seg(scene_id)}/topomap/search",
            _model(GraphSearchResult),
            json=q.model_dump(mode="json", exclude_none=True),
            zenoh=ZenohQuery(scene_id, "graph/search", graph_body(q)),
        )

    def changes(self, scene_id: str, since: int) -> Call[TopoMapChanges]:
        """The map's change records since revision ``since`` (or ``too_old``)."""
        return Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap/changes",
            _model(TopoMapChanges),
            params={"since": since},
            zenoh=ZenohQuery(scene_id, "graph/changes", {"since": since}),
        )

    # --- region layouts --------------------------------------------------------------------
    def region_layout(self, scene_id: str) -> Call[RegionLayoutPublic]:
        """The scene's region layout (``regions.json``): the one it was built with, or one
        saved since for its next rebuild."""
        return Call("GET", f"/v1/scenes/{_seg(scene_id)}/regions.json", _model(RegionLayoutPublic))

    def save_region_layout(
        self,
        scene_id: str,
        layout: RegionLayoutUpdate | RegionLayoutPublic | Mapping[str, Any],
        rebuild: bool = True,
        max_seconds: float | None = None,
    ) -> Call[RegionsSaved]:
        """Save an edited region layout (a :class:`RegionLayoutUpdate`, a layout read with
        :meth:`region_layout`, or its dict form) and, with ``rebuild``, rebuild the scene with
        it as a job (``result.job``; wait with :meth:`wait_for_job`). ``max_seconds``: the
        rebuild's training budget. Bad polygons raise the 422 error."""
        if isinstance(layout, RegionLayoutPublic):
            body = layout.to_update()
        elif isinstance(layout, RegionLayoutUpdate):
            body = layout
        else:
            body = RegionLayoutUpdate.model_validate(layout)
        params: dict[str, Any] = {"rebuild": "true" if rebuild else "false"}
        if max_seconds is not None:
            params["max_seconds"] = max_seconds
        return Call(
            "PUT",
            f"/v1/scenes/{_seg(scene_id)}/regions.json",
            _model(RegionsSaved),
            json=body.model_dump(mode="json", exclude_none=True),
            params=params,
        )

    # --- uploaded scans --------------------------------------------------------------------
    def list_scans(self) -> Call[list[ScanPublic]]:
        """The uploaded scans (``GET /v1/scans``)."""
        return Call("GET", "/v1/scans", lambda c: ScansPublic.model_validate_json(c).scans)

    def get_scan(self, scan_id: str) -> Call[ScanPublic]:
        """One uploaded scan with its check report."""
        return Call("GET", f"/v1/scans/{_seg(scan_id)}", _model(ScanPublic))

    def delete_scan(self, scan_id: str) -> Call[None]:
        """Delete an uploaded scan."""
        return Call("DELETE", f"/v1/scans/{_seg(scan_id)}", _none)
