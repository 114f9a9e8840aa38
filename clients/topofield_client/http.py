"""HTTP clients of the TopoField service over httpx: :class:`TopoFieldClient` (sync) and
:class:`AsyncTopoFieldClient` (asyncio).

Results are the wire models of :mod:`topofield_client.models`; error answers raise the
:class:`~topofield_client.errors.TopoFieldAPIError` subclass of their status, carrying the
service's problem detail. Connection failures (refused, connect timeout) are retried with a
short backoff; nothing else is (a request that reached the service is never sent twice).

```python
from topofield_client import TopoFieldClient

with TopoFieldClient("http://127.0.0.1:8000") as tf:
    print(tf.regions("apartment", [[1.0, 2.0, 1.0]]).region)
    route = tf.plan("apartment", start=[1.0, 2.0, 1.0], goal="sink in the kitchen")
```

A transport can be passed (``httpx.ASGITransport(app=app)`` runs the async client against an
app in the same process, without a server).
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import os
import socket
import tarfile
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, TypeVar
from urllib.parse import quote

import httpx
from pydantic import BaseModel

from topofield_client.errors import (
    TopoFieldConnectionError,
    TopoFieldTimeoutError,
    error_for,
)
from topofield_client.models import (
    BuildOptions,
    EdgePage,
    EdgePublic,
    EdgeQuery,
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

__all__ = ["AsyncTopoFieldClient", "TopoFieldClient"]

T = TypeVar("T")
M = TypeVar("M", bound=BaseModel)

DEFAULT_TIMEOUT = httpx.Timeout(30.0, connect=5.0)
_RETRYABLE = (httpx.ConnectError, httpx.ConnectTimeout)
_USER_AGENT = "topofield-client/0.1"
_NODELAY = [(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)]
"""Requests go out at once (httpx writes a POST's headers and body separately; Nagle would
hold the body back until the headers are acknowledged)."""


@dataclass
class _Call(Generic[T]):
    """One request and how to read its answer (a ``T``)."""

    method: str
    path: str
    parse: Callable[[httpx.Response], T]
    json: Any = None
    params: dict[str, Any] | None = None
    files: dict[str, Any] | None = None
    data: dict[str, Any] | None = None
    content: bytes | None = None
    """A JSON body already serialised (instead of ``json``)."""
    ok_statuses: tuple[int, ...] = field(default=())
    """Statuses >= 400 that are answers, not errors (readiness: 503)."""


_JSON_HEADERS = {"content-type": "application/json"}


def _model(cls: type[M]) -> Callable[[httpx.Response], M]:
    return lambda r: cls.model_validate_json(r.content)


def _none(_: httpx.Response) -> None:
    return None


def _raise_for(resp: httpx.Response, ok: tuple[int, ...]) -> None:
    if resp.status_code < 400 or resp.status_code in ok:
        return
    body: Any
    try:
        body = resp.json()
    except ValueError:
        body = resp.text
    raise error_for(resp.status_code, body, resp.reason_phrase)


def _seg(value: str | int) -> str:
    return quote(str(value), safe="")


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def _dump(model: BaseModel) -> Any:
    return model.model_dump(mode="json", exclude_unset=False)


class _Requests:
    """The service's API as requests (shared by the sync and async clients)."""

    def health(self) -> _Call[Health]:
        return _Call("GET", "/healthz", _model(Health))

    def ready(self) -> _Call[Readiness]:
        return _Call("GET", "/readyz", _model(Readiness), ok_statuses=(503,))

    def list_scenes(self) -> _Call[list[ScenePublic]]:
        return _Call(
            "GET", "/v1/scenes", lambda r: ScenesPublic.model_validate_json(r.content).scenes
        )

    def get_scene(self, scene_id: str) -> _Call[ScenePublic]:
        return _Call("GET", f"/v1/scenes/{_seg(scene_id)}", _model(ScenePublic))

    def delete_scene(self, scene_id: str) -> _Call[None]:
        return _Call("DELETE", f"/v1/scenes/{_seg(scene_id)}", _none)

    def create_scene(
        self,
        scene_id: str | SceneCreate,
        scan_path: str | None,
        synthetic: SyntheticSpec | Mapping[str, Any] | None,
        build: BuildOptions | Mapping[str, Any] | None,
        replace: bool,
    ) -> _Call[JobPublic]:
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
        return _Call("POST", "/v1/scenes", _model(JobPublic), json=_dump(body))

    def list_jobs(self, scene_id: str | None, state: str | None) -> _Call[list[JobPublic]]:
        params = {k: v for k, v in (("scene_id", scene_id), ("state", state)) if v is not None}
        return _Call(
            "GET",
            "/v1/jobs",
            lambda r: JobsPublic.model_validate_json(r.content).jobs,
            params=params or None,
        )

    def get_job(self, job_id: str) -> _Call[JobPublic]:
        return _Call("GET", f"/v1/jobs/{_seg(job_id)}", _model(JobPublic))

    def cancel_job(self, job_id: str) -> _Call[JobPublic]:
        return _Call("DELETE", f"/v1/jobs/{_seg(job_id)}", _model(JobPublic))

    def regions(
        self, scene_id: str, points: Any, probabilities: bool | None, compact: bool
    ) -> _Call[RegionResult]:
        body: dict[str, Any] = {"points": points_payload(points)}
        if probabilities is not None:
            body["probabilities"] = probabilities
        if compact:
            body["compact"] = True
        return _Call(
            "POST",
            f"/v1/scenes/{_seg(scene_id)}/regions",
            _model(RegionResult),
            content=dumps_json(body),
        )

    def objects(self, scene_id: str, points: Any, scores: bool) -> _Call[ObjectResult]:
        return _Call(
            "POST",
            f"/v1/scenes/{_seg(scene_id)}/objects",
            _model(ObjectResult),
            json={"points": point_lists(points), "scores": scores},
        )

    def localize_text(
        self, scene_id: str, text: str, top_k: int | None, heatmap: bool
    ) -> _Call[LocalizeResult]:
        body = {"text": text, "heatmap": heatmap}
        if top_k is not None:
            body["top_k"] = top_k
        return _Call(
            "POST", f"/v1/scenes/{_seg(scene_id)}/localize", _model(LocalizeResult), json=body
        )

    def localize_image(
        self, scene_id: str, image: bytes, top_k: int | None, heatmap: bool, multipart: bool
    ) -> _Call[LocalizeResult]:
        path = f"/v1/scenes/{_seg(scene_id)}/localize"
        if multipart:
            data = {"heatmap": "true" if heatmap else "false"}
            if top_k is not None:
                data["top_k"] = str(top_k)
            return _Call(
                "POST",
                path,
                _model(LocalizeResult),
                files={"image": ("image", image, "application/octet-stream")},
                data=data,
            )
        body: dict[str, Any] = {"image_base64": _b64(image), "heatmap": heatmap}
        if top_k is not None:
            body["top_k"] = top_k
        return _Call("POST", path, _model(LocalizeResult), json=body)

    def topomap(self, scene_id: str) -> _Call[TopoMapPublic]:
        return _Call("GET", f"/v1/scenes/{_seg(scene_id)}/topomap", _model(TopoMapPublic))

    def topomap_node_link(self, scene_id: str) -> _Call[dict[str, Any]]:
        return _Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap",
            lambda r: r.json(),
            params={"format": "node-link"},
        )

    def vertex(self, scene_id: str, vertex_id: int) -> _Call[VertexPublic]:
        return _Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap/vertices/{_seg(vertex_id)}",
            _model(VertexPublic),
        )

    def edge(self, scene_id: str, edge_id: int) -> _Call[EdgePublic]:
        return _Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap/edges/{_seg(edge_id)}",
            _model(EdgePublic),
        )

    def topomap_png(self, scene_id: str) -> _Call[bytes]:
        return _Call("GET", f"/v1/scenes/{_seg(scene_id)}/topomap.png", lambda r: r.content)

    def plan(self, scene_id: str, start: Any, goal: int | str) -> _Call[PlanResult]:
        if hasattr(start, "tolist"):
            start = start.tolist()
        if hasattr(goal, "item"):
            goal = goal.item()
        return _Call(
            "POST",
            f"/v1/scenes/{_seg(scene_id)}/plan",
            _model(PlanResult),
            json={"start": start, "goal": goal},
        )

    def add_frames(
        self,
        scene_id: str,
        frames: Sequence[FrameIn | Mapping[str, Any]],
        instance_labels: Mapping[int | str, str] | None,
    ) -> _Call[JobPublic]:
        body = FramesUpdate(
            frames=[FrameIn.model_validate(f) for f in frames],
            instance_labels={str(k): v for k, v in (instance_labels or {}).items()},
        )
        return _Call(
            "POST", f"/v1/scenes/{_seg(scene_id)}/frames", _model(JobPublic), json=_dump(body)
        )

    # --- graph retrieval -----------------------------------------------------------------
    def vertices(self, scene_id: str, query: VertexQuery) -> _Call[VertexPage]:
        return _Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap/vertices",
            _model(VertexPage),
            params=_query_params(query),
        )

    def edges(self, scene_id: str, query: EdgeQuery) -> _Call[EdgePage]:
        return _Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap/edges",
            _model(EdgePage),
            params=_query_params(query),
        )

    def neighbors(
        self, scene_id: str, vertex_id: int, depth: int, edge_type: Sequence[str] | None
    ) -> _Call[NeighborsResult]:
        params: dict[str, Any] = {"depth": depth}
        if edge_type:
            params["edge_type"] = list(edge_type)
        return _Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap/vertices/{_seg(vertex_id)}/neighbors",
            _model(NeighborsResult),
            params=params,
        )

    def region_contents(self, scene_id: str, region_id: int) -> _Call[RegionContentsPublic]:
        return _Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/regions/{_seg(region_id)}/contents",
            _model(RegionContentsPublic),
        )

    def search(self, scene_id: str, body: GraphSearch) -> _Call[GraphSearchResult]:
        return _Call(
            "POST",
            f"/v1/scenes/{_seg(scene_id)}/topomap/search",
            _model(GraphSearchResult),
            json=body.model_dump(mode="json", exclude_none=True),
        )

    def changes(self, scene_id: str, since: int) -> _Call[TopoMapChanges]:
        return _Call(
            "GET",
            f"/v1/scenes/{_seg(scene_id)}/topomap/changes",
            _model(TopoMapChanges),
            params={"since": since},
        )

    def region_layout(self, scene_id: str) -> _Call[RegionLayoutPublic]:
        return _Call("GET", f"/v1/scenes/{_seg(scene_id)}/regions.json", _model(RegionLayoutPublic))

    def save_region_layout(
        self,
        scene_id: str,
        layout: RegionLayoutUpdate | RegionLayoutPublic | Mapping[str, Any],
        rebuild: bool,
        max_seconds: float | None,
    ) -> _Call[RegionsSaved]:
        if isinstance(layout, RegionLayoutPublic):
            body = layout.to_update()
        elif isinstance(layout, RegionLayoutUpdate):
            body = layout
        else:
            body = RegionLayoutUpdate.model_validate(layout)
        params: dict[str, Any] = {"rebuild": "true" if rebuild else "false"}
        if max_seconds is not None:
            params["max_seconds"] = max_seconds
        return _Call(
            "PUT",
            f"/v1/scenes/{_seg(scene_id)}/regions.json",
            _model(RegionsSaved),
            json=body.model_dump(mode="json", exclude_none=True),
            params=params,
        )


def _query_params(model: BaseModel) -> dict[str, Any]:
    """A query model as query-string parameters (``near`` as ``x,y,z``)."""
    out = model.model_dump(mode="json", by_alias=True, exclude_none=True, exclude_defaults=True)
    if "near" in out:
        out["near"] = ",".join(repr(float(x)) for x in out["near"])
    return out


def _headers(token: str | None, extra: Mapping[str, str] | None) -> dict[str, str]:
    h = {"User-Agent": _USER_AGENT, "Accept": "application/json"}
    if token:
        h["Authorization"] = f"Bearer {token}"
    h.update(extra or {})
    return h


def _tar_directory(src: Path, tmp: Path) -> Path:
    """A directory (a native scan or a ROS 2 bag) as an uncompressed tar in ``tmp``."""
    archive = tmp / f"{src.name}.tar"
    with tarfile.open(archive, "w") as tf:
        tf.add(src, arcname=src.name)
    return archive


def _upload_headers(total: int) -> dict[str, str]:
    return {"Content-Type": "application/octet-stream", "Content-Length": str(total)}


class TopoFieldClient:
    """Synchronous client of the TopoField service.

    Args:
        base_url: where the service listens, e.g. ``http://127.0.0.1:8000``.
        token: the service's API token (sent as ``Authorization: Bearer``), when it has one.
        timeout: seconds (or an ``httpx.Timeout``) per request.
        retries: extra attempts after a connection failure (refused / connect timeout).
        transport: an ``httpx.BaseTransport`` to use instead of the network.
        headers: more headers for every request.
        event_hooks: httpx event hooks (``{"response": [fn]}``; responses carry the service's
            ``Server-Timing: compute;dur=<ms>``).
    """

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        *,
        token: str | None = None,
        timeout: float | httpx.Timeout = DEFAULT_TIMEOUT,
        retries: int = 2,
        transport: httpx.BaseTransport | None = None,
        headers: Mapping[str, str] | None = None,
        event_hooks: Mapping[str, list[Callable[..., Any]]] | None = None,
    ) -> None:
        self._http = httpx.Client(
            base_url=base_url,
            timeout=timeout,
            transport=transport or httpx.HTTPTransport(socket_options=_NODELAY),
            headers=_headers(token, headers),
            event_hooks=event_hooks,
        )
        self._req = _Requests()
        self.retries = max(0, int(retries))

    # --- plumbing ----------------------------------------------------------------------------
    def _send(self, call: _Call[T]) -> T:
        for attempt in range(self.retries + 1):
            try:
                resp = self._http.request(
                    call.method,
                    call.path,
                    json=call.json,
                    content=call.content,
                    headers=_JSON_HEADERS if call.content is not None else None,
                    params=call.params,
                    files=call.files,
                    data=call.data,
                )
                break
            except _RETRYABLE as exc:
                if attempt == self.retries:
                    raise TopoFieldConnectionError(
                        f"cannot reach {self._http.base_url}: {exc}"
                    ) from exc
                time.sleep(0.1 * 2**attempt)
            except httpx.TimeoutException as exc:
                raise TopoFieldTimeoutError(f"{call.method} {call.path}: {exc}") from exc
            except httpx.TransportError as exc:
                raise TopoFieldConnectionError(f"{call.method} {call.path}: {exc}") from exc
        _raise_for(resp, call.ok_statuses)
        return call.parse(resp)

    def close(self) -> None:
        """Close the connection pool."""
        self._http.close()

    def __enter__(self) -> TopoFieldClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- service -----------------------------------------------------------------------------
    def health(self) -> Health:
        """Liveness (``GET /healthz``)."""
        return self._send(self._req.health())

    def ready(self) -> Readiness:
        """Readiness (``GET /readyz``); ``ready`` is False while the service starts."""
        return self._send(self._req.ready())

    # --- scenes ------------------------------------------------------------------------------
    def list_scenes(self) -> list[ScenePublic]:
        """Every scene in the store."""
        return self._send(self._req.list_scenes())

    def get_scene(self, scene_id: str) -> ScenePublic:
        """One scene's manifest summary."""
        return self._send(self._req.get_scene(scene_id))

    def delete_scene(self, scene_id: str) -> None:
        """Delete a scene (409 while a job builds or updates it)."""
        self._send(self._req.delete_scene(scene_id))

    def create_scene(
        self,
        scene_id: str | SceneCreate,
        *,
        scan_path: str | None = None,
        synthetic: SyntheticSpec | Mapping[str, Any] | None = None,
        build: BuildOptions | Mapping[str, Any] | None = None,
        replace: bool = False,
    ) -> JobPublic:
        """Start building a scene from a server-side scan or a synthetic spec; returns the job."""
        return self._send(self._req.create_scene(scene_id, scan_path, synthetic, build, replace))

    # --- jobs --------------------------------------------------------------------------------
    def list_jobs(self, scene_id: str | None = None, state: str | None = None) -> list[JobPublic]:
        """Jobs, newest first (optionally of one scene / in one state)."""
        return self._send(self._req.list_jobs(scene_id, state))

    def get_job(self, job_id: str) -> JobPublic:
        """A job's state, stage and progress."""
        return self._send(self._req.get_job(job_id))

    def cancel_job(self, job_id: str) -> JobPublic:
        """Ask a job to stop (a queued one is cancelled at once)."""
        return self._send(self._req.cancel_job(job_id))

    def wait_for_job(self, job_id: str, timeout: float = 600.0, poll: float = 0.25) -> JobPublic:
        """Poll a job until it finishes; raises TopoFieldTimeoutError after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            job = self.get_job(job_id)
            if job.done:
                return job
            if time.monotonic() > deadline:
                raise TopoFieldTimeoutError(f"job {job_id} still {job.state} after {timeout} s")
            time.sleep(poll)

    # --- queries -----------------------------------------------------------------------------
    def regions(
        self,
        scene_id: str,
        points: Any,
        probabilities: bool | None = None,
        compact: bool = False,
    ) -> RegionResult:
        """Region of each (x, y, z) point, metres. ``compact``: no label string per point
        (:meth:`RegionResult.region_labels` gives them) and probabilities only when asked for
        (``probabilities``: default yes, or no when compact)."""
        return self._send(self._req.regions(scene_id, points, probabilities, compact))

    def objects(self, scene_id: str, points: Any, scores: bool = False) -> ObjectResult:
        """Object at each (x, y, z) point (None = background)."""
        return self._send(self._req.objects(scene_id, points, scores))

    def localize_text(
        self, scene_id: str, text: str, top_k: int | None = None, heatmap: bool = False
    ) -> LocalizeResult:
        """Where is ``text`` ("sink in the kitchen")?"""
        return self._send(self._req.localize_text(scene_id, text, top_k, heatmap))

    def localize_image(
        self,
        scene_id: str,
        image: bytes,
        top_k: int | None = None,
        heatmap: bool = False,
        multipart: bool = False,
    ) -> LocalizeResult:
        """Where was this view (PNG/JPEG bytes) taken? ``multipart`` uploads it as a file."""
        return self._send(self._req.localize_image(scene_id, image, top_k, heatmap, multipart))

    # --- map ---------------------------------------------------------------------------------
    def topomap(self, scene_id: str) -> TopoMapPublic:
        """The topometric map."""
        return self._send(self._req.topomap(scene_id))

    def topomap_node_link(self, scene_id: str) -> dict[str, Any]:
        """The map as networkx node-link data."""
        return self._send(self._req.topomap_node_link(scene_id))

    def vertex(self, scene_id: str, vertex_id: int) -> VertexPublic:
        """One vertex of the map."""
        return self._send(self._req.vertex(scene_id, vertex_id))

    def edge(self, scene_id: str, edge_id: int) -> EdgePublic:
        """One edge of the map."""
        return self._send(self._req.edge(scene_id, edge_id))

    def topomap_png(self, scene_id: str) -> bytes:
        """A top-down picture of the map (PNG bytes)."""
        return self._send(self._req.topomap_png(scene_id))

    def plan(self, scene_id: str, start: Any, goal: int | str) -> PlanResult:
        """Route from a position / vertex id / text to a vertex id / text."""
        return self._send(self._req.plan(scene_id, start, goal))

    def add_frames(
        self,
        scene_id: str,
        frames: Sequence[FrameIn | Mapping[str, Any]],
        instance_labels: Mapping[int | str, str] | None = None,
    ) -> JobPublic:
        """Queue posed RGB-D frames for a map update; returns the job."""
        return self._send(self._req.add_frames(scene_id, frames, instance_labels))

    # --- uploaded scans ------------------------------------------------------------------------
    def upload_scan(
        self,
        path: str | os.PathLike[str],
        progress: Callable[[int, int], Any] | None = None,
        chunk_size: int = 1 << 20,
    ) -> ScanPublic:
        """Upload a scan (``POST /v1/scans``): a ROS 1 ``.bag``, a ROS 2 ``.mcap`` file, a
        Record3D ``.r3d``, a ``.tar`` / ``.tar.gz`` of a scan, or a directory (a native scan or
        a ROS 2 bag; sent as a tar written to a temporary file first). The file is streamed in ``chunk_size``
        pieces, never read whole; ``progress(sent_bytes, total_bytes)`` is called after each.
        Returns the accepted scan with its check report (build it with
        ``create_scene(scene_id, scan_id=...)``)."""
        src = Path(path)
        with contextlib.ExitStack() as stack:
            if src.is_dir():
                tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="topofield-up-"))
                src_file = _tar_directory(src, Path(tmp))
            else:
                src_file = src
            total = src_file.stat().st_size

            def body() -> Any:
                sent = 0
                with open(src_file, "rb") as f:
                    while chunk := f.read(chunk_size):
                        sent += len(chunk)
                        yield chunk
                        if progress is not None:
                            progress(sent, total)

            try:
                resp = self._http.post(
                    "/v1/scans",
                    params={"filename": src.name[:255]},
                    content=body(),
                    headers=_upload_headers(total),
                )
            except httpx.TimeoutException as exc:
                raise TopoFieldTimeoutError(f"POST /v1/scans: {exc}") from exc
            except httpx.TransportError as exc:
                raise TopoFieldConnectionError(f"POST /v1/scans: {exc}") from exc
        _raise_for(resp, ())
        return ScanPublic.model_validate_json(resp.content)

    def list_scans(self) -> list[ScanPublic]:
        """The uploaded scans (``GET /v1/scans``)."""
        return self._send(
            _Call("GET", "/v1/scans", lambda r: ScansPublic.model_validate_json(r.content).scans)
        )

    def get_scan(self, scan_id: str) -> ScanPublic:
        """One uploaded scan with its check report."""
        return self._send(_Call("GET", f"/v1/scans/{_seg(scan_id)}", _model(ScanPublic)))

    def delete_scan(self, scan_id: str) -> None:
        """Delete an uploaded scan."""
        return self._send(_Call("DELETE", f"/v1/scans/{_seg(scan_id)}", _none))

    # --- graph retrieval ---------------------------------------------------------------------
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
    ) -> VertexPage:
        """One page of the vertices passing the filters (``next_cursor`` for the next)."""
        q = VertexQuery.model_validate(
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
        return self._send(self._req.vertices(scene_id, q))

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
    ) -> EdgePage:
        """One page of the edges passing the filters."""
        q = EdgeQuery.model_validate(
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
        return self._send(self._req.edges(scene_id, q))

    def neighbors(
        self,
        scene_id: str,
        vertex_id: int,
        depth: int = 1,
        edge_type: Sequence[str] | None = None,
    ) -> NeighborsResult:
        """The subgraph within ``depth`` hops of a vertex."""
        return self._send(self._req.neighbors(scene_id, vertex_id, depth, edge_type))

    def region_contents(self, scene_id: str, region_id: int) -> RegionContentsPublic:
        """A region with its objects, entrances and adjacent regions."""
        return self._send(self._req.region_contents(scene_id, region_id))

    def search(
        self,
        scene_id: str,
        text: str,
        node_type: str | None = None,
        near: Sequence[float] | None = None,
        limit: int = 10,
    ) -> GraphSearchResult:
        """Vertices ranked for a text (those it names first)."""
        body = GraphSearch.model_validate(
            {
                "text": text,
                "node_type": node_type,
                "near": list(near) if near is not None else None,
                "limit": limit,
            }
        )
        return self._send(self._req.search(scene_id, body))

    def changes(self, scene_id: str, since: int) -> TopoMapChanges:
        """The map's change records since revision ``since`` (or ``too_old``)."""
        return self._send(self._req.changes(scene_id, since))

    def region_layout(self, scene_id: str) -> RegionLayoutPublic:
        """The scene's region layout (``regions.json``): the one it was built with, or one
        saved since for its next rebuild."""
        return self._send(self._req.region_layout(scene_id))

    def save_region_layout(
        self,
        scene_id: str,
        layout: RegionLayoutUpdate | RegionLayoutPublic | Mapping[str, Any],
        rebuild: bool = True,
        max_seconds: float | None = None,
    ) -> RegionsSaved:
        """Save an edited region layout (a :class:`RegionLayoutUpdate`, a layout read with
        :meth:`region_layout`, or its dict form) and, with ``rebuild``, rebuild the scene with
        it as a job (``result.job``; wait with :meth:`wait_for_job`). ``max_seconds``: the
        rebuild's training budget. Bad polygons raise the 422 error."""
        return self._send(self._req.save_region_layout(scene_id, layout, rebuild, max_seconds))


class AsyncTopoFieldClient:
    """asyncio client of the TopoField service; the same methods as :class:`TopoFieldClient`,
    awaited. ``transport`` may be ``httpx.ASGITransport(app=app)``."""

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        *,
        token: str | None = None,
        timeout: float | httpx.Timeout = DEFAULT_TIMEOUT,
        retries: int = 2,
        transport: httpx.AsyncBaseTransport | None = None,
        headers: Mapping[str, str] | None = None,
        event_hooks: Mapping[str, list[Callable[..., Any]]] | None = None,
    ) -> None:
        self._http = httpx.AsyncClient(
            base_url=base_url,
            timeout=timeout,
            transport=transport or httpx.AsyncHTTPTransport(socket_options=_NODELAY),
            headers=_headers(token, headers),
            event_hooks=event_hooks,
        )
        self._req = _Requests()
        self.retries = max(0, int(retries))

    async def _send(self, call: _Call[T]) -> T:
        for attempt in range(self.retries + 1):
            try:
                resp = await self._http.request(
                    call.method,
                    call.path,
                    json=call.json,
                    content=call.content,
                    headers=_JSON_HEADERS if call.content is not None else None,
                    params=call.params,
                    files=call.files,
                    data=call.data,
                )
                break
            except _RETRYABLE as exc:
                if attempt == self.retries:
                    raise TopoFieldConnectionError(
                        f"cannot reach {self._http.base_url}: {exc}"
                    ) from exc
                await asyncio.sleep(0.1 * 2**attempt)
            except httpx.TimeoutException as exc:
                raise TopoFieldTimeoutError(f"{call.method} {call.path}: {exc}") from exc
            except httpx.TransportError as exc:
                raise TopoFieldConnectionError(f"{call.method} {call.path}: {exc}") from exc
        _raise_for(resp, call.ok_statuses)
        return call.parse(resp)

    async def aclose(self) -> None:
        """Close the connection pool."""
        await self._http.aclose()

    async def __aenter__(self) -> AsyncTopoFieldClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def health(self) -> Health:
        """Liveness (``GET /healthz``)."""
        return await self._send(self._req.health())

    async def ready(self) -> Readiness:
        """Readiness (``GET /readyz``)."""
        return await self._send(self._req.ready())

    async def list_scenes(self) -> list[ScenePublic]:
        """Every scene in the store."""
        return await self._send(self._req.list_scenes())

    async def get_scene(self, scene_id: str) -> ScenePublic:
        """One scene's manifest summary."""
        return await self._send(self._req.get_scene(scene_id))

    async def delete_scene(self, scene_id: str) -> None:
        """Delete a scene (409 while a job builds or updates it)."""
        await self._send(self._req.delete_scene(scene_id))

    async def create_scene(
        self,
        scene_id: str | SceneCreate,
        *,
        scan_path: str | None = None,
        synthetic: SyntheticSpec | Mapping[str, Any] | None = None,
        build: BuildOptions | Mapping[str, Any] | None = None,
        replace: bool = False,
    ) -> JobPublic:
        """Start building a scene; returns the job."""
        return await self._send(
            self._req.create_scene(scene_id, scan_path, synthetic, build, replace)
        )

    async def list_jobs(
        self, scene_id: str | None = None, state: str | None = None
    ) -> list[JobPublic]:
        """Jobs, newest first."""
        return await self._send(self._req.list_jobs(scene_id, state))

    async def get_job(self, job_id: str) -> JobPublic:
        """A job's state, stage and progress."""
        return await self._send(self._req.get_job(job_id))

    async def cancel_job(self, job_id: str) -> JobPublic:
        """Ask a job to stop."""
        return await self._send(self._req.cancel_job(job_id))

    async def wait_for_job(
        self, job_id: str, timeout: float = 600.0, poll: float = 0.25
    ) -> JobPublic:
        """Poll a job until it finishes; raises TopoFieldTimeoutError after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            job = await self.get_job(job_id)
            if job.done:
                return job
            if time.monotonic() > deadline:
                raise TopoFieldTimeoutError(f"job {job_id} still {job.state} after {timeout} s")
            await asyncio.sleep(poll)

    async def regions(
        self,
        scene_id: str,
        points: Any,
        probabilities: bool | None = None,
        compact: bool = False,
    ) -> RegionResult:
        """Region of each (x, y, z) point, metres (``compact``: as the sync client's)."""
        return await self._send(self._req.regions(scene_id, points, probabilities, compact))

    async def objects(self, scene_id: str, points: Any, scores: bool = False) -> ObjectResult:
        """Object at each point."""
        return await self._send(self._req.objects(scene_id, points, scores))

    async def localize_text(
        self, scene_id: str, text: str, top_k: int | None = None, heatmap: bool = False
    ) -> LocalizeResult:
        """Where is ``text``?"""
        return await self._send(self._req.localize_text(scene_id, text, top_k, heatmap))

    async def localize_image(
        self,
        scene_id: str,
        image: bytes,
        top_k: int | None = None,
        heatmap: bool = False,
        multipart: bool = False,
    ) -> LocalizeResult:
        """Where was this view taken?"""
        return await self._send(
            self._req.localize_image(scene_id, image, top_k, heatmap, multipart)
        )

    async def topomap(self, scene_id: str) -> TopoMapPublic:
        """The topometric map."""
        return await self._send(self._req.topomap(scene_id))

    async def topomap_node_link(self, scene_id: str) -> dict[str, Any]:
        """The map as networkx node-link data."""
        return await self._send(self._req.topomap_node_link(scene_id))

    async def vertex(self, scene_id: str, vertex_id: int) -> VertexPublic:
        """One vertex of the map."""
        return await self._send(self._req.vertex(scene_id, vertex_id))

    async def edge(self, scene_id: str, edge_id: int) -> EdgePublic:
        """One edge of the map."""
        return await self._send(self._req.edge(scene_id, edge_id))

    async def topomap_png(self, scene_id: str) -> bytes:
        """A top-down picture of the map (PNG bytes)."""
        return await self._send(self._req.topomap_png(scene_id))

    async def plan(self, scene_id: str, start: Any, goal: int | str) -> PlanResult:
        """Route from a position / vertex id / text to a vertex id / text."""
        return await self._send(self._req.plan(scene_id, start, goal))

    async def add_frames(
        self,
        scene_id: str,
        frames: Sequence[FrameIn | Mapping[str, Any]],
        instance_labels: Mapping[int | str, str] | None = None,
    ) -> JobPublic:
        """Queue posed RGB-D frames for a map update; returns the job."""
        return await self._send(self._req.add_frames(scene_id, frames, instance_labels))

    # --- graph retrieval ---------------------------------------------------------------------
    async def vertices(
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
    ) -> VertexPage:
        """One page of the vertices passing the filters (``next_cursor`` for the next)."""
        q = VertexQuery.model_validate(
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
        return await self._send(self._req.vertices(scene_id, q))

    async def edges(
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
    ) -> EdgePage:
        """One page of the edges passing the filters."""
        q = EdgeQuery.model_validate(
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
        return await self._send(self._req.edges(scene_id, q))

    async def neighbors(
        self,
        scene_id: str,
        vertex_id: int,
        depth: int = 1,
        edge_type: Sequence[str] | None = None,
    ) -> NeighborsResult:
        """The subgraph within ``depth`` hops of a vertex."""
        return await self._send(self._req.neighbors(scene_id, vertex_id, depth, edge_type))

    async def region_contents(self, scene_id: str, region_id: int) -> RegionContentsPublic:
        """A region with its objects, entrances and adjacent regions."""
        return await self._send(self._req.region_contents(scene_id, region_id))

    async def search(
        self,
        scene_id: str,
        text: str,
        node_type: str | None = None,
        near: Sequence[float] | None = None,
        limit: int = 10,
    ) -> GraphSearchResult:
        """Vertices ranked for a text (those it names first)."""
        body = GraphSearch.model_validate(
            {
                "text": text,
                "node_type": node_type,
                "near": list(near) if near is not None else None,
                "limit": limit,
            }
        )
        return await self._send(self._req.search(scene_id, body))

    async def changes(self, scene_id: str, since: int) -> TopoMapChanges:
        """The map's change records since revision ``since`` (or ``too_old``)."""
        return await self._send(self._req.changes(scene_id, since))

    async def region_layout(self, scene_id: str) -> RegionLayoutPublic:
        """The scene's region layout (``regions.json``): the one it was built with, or one
        saved since for its next rebuild."""
        return await self._send(self._req.region_layout(scene_id))

    async def save_region_layout(
        self,
        scene_id: str,
        layout: RegionLayoutUpdate | RegionLayoutPublic | Mapping[str, Any],
        rebuild: bool = True,
        max_seconds: float | None = None,
    ) -> RegionsSaved:
        """Save an edited region layout (a :class:`RegionLayoutUpdate`, a layout read with
        :meth:`region_layout`, or its dict form) and, with ``rebuild``, rebuild the scene with
        it as a job (``result.job``; wait with :meth:`wait_for_job`). ``max_seconds``: the
        rebuild's training budget. Bad polygons raise the 422 error."""
        return await self._send(
            self._req.save_region_layout(scene_id, layout, rebuild, max_seconds)
        )

    # --- uploaded scans ------------------------------------------------------------------------
    async def upload_scan(
        self,
        path: str | os.PathLike[str],
        progress: Callable[[int, int], Any] | None = None,
        chunk_size: int = 1 << 20,
    ) -> ScanPublic:
        """Upload a scan (``POST /v1/scans``), as the sync client's :meth:`~TopoFieldClient.
        upload_scan`: a file (``.bag``, ``.mcap``, ``.r3d``, ``.tar`` / ``.tar.gz``) or a
        directory (tarred to a temporary file first), streamed in ``chunk_size`` pieces read
        on a worker thread (the event loop never waits on the disk, the file is never read
        whole); ``progress(sent_bytes, total_bytes)`` after each piece."""
        src = Path(path)
        with contextlib.ExitStack() as stack:
            if await asyncio.to_thread(src.is_dir):
                tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="topofield-up-"))
                src_file = await asyncio.to_thread(_tar_directory, src, Path(tmp))
            else:
                src_file = src
            total = (await asyncio.to_thread(src_file.stat)).st_size
            f = stack.enter_context(open(src_file, "rb"))  # read on worker threads below

            async def body() -> Any:
                sent = 0
                while chunk := await asyncio.to_thread(f.read, chunk_size):
                    sent += len(chunk)
                    yield chunk
                    if progress is not None:
                        progress(sent, total)

            try:
                resp = await self._http.post(
                    "/v1/scans",
                    params={"filename": src.name[:255]},
                    content=body(),
                    headers=_upload_headers(total),
                )
            except httpx.TimeoutException as exc:
                raise TopoFieldTimeoutError(f"POST /v1/scans: {exc}") from exc
            except httpx.TransportError as exc:
                raise TopoFieldConnectionError(f"POST /v1/scans: {exc}") from exc
        _raise_for(resp, ())
        return ScanPublic.model_validate_json(resp.content)

    async def list_scans(self) -> list[ScanPublic]:
        """The uploaded scans (``GET /v1/scans``)."""
        return await self._send(
            _Call("GET", "/v1/scans", lambda r: ScansPublic.model_validate_json(r.content).scans)
        )

    async def get_scan(self, scan_id: str) -> ScanPublic:
        """One uploaded scan with its check report."""
        return await self._send(_Call("GET", f"/v1/scans/{_seg(scan_id)}", _model(ScanPublic)))

    async def delete_scan(self, scan_id: str) -> None:
        """Delete an uploaded scan."""
        return await self._send(_Call("DELETE", f"/v1/scans/{_seg(scan_id)}", _none))
