"""The synchronous HTTP client of the TopoField service over httpx: :class:`TopoFieldClient`.

Results are the wire models of :mod:`topofield_client.models`; error answers raise the
:class:`~topofield_client.errors.TopoFieldAPIError` subclass of their status, carrying the
service's problem detail. Connection failures (refused, connect timeout) are retried with a
short backoff; nothing else is (a request that reached the service is never sent twice).
What each method sends is :mod:`topofield_client.requests`' (shared with the async client).

```python
from topofield_client import TopoFieldClient

with TopoFieldClient("http://127.0.0.1:8000") as tf:
    print(tf.regions("apartment", [[1.0, 2.0, 1.0]]).region)
    route = tf.plan("apartment", start=[1.0, 2.0, 1.0], goal="sink in the kitchen")
```
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import httpx

from topofield_client import _httpx
from topofield_client._httpx import DEFAULT_TIMEOUT
from topofield_client.arrays import RegionArrays
from topofield_client.errors import TopoFieldTimeoutError
from topofield_client.models import (
    BuildOptions,
    EdgePage,
    EdgePublic,
    FrameIn,
    GraphSearchResult,
    Health,
    JobPublic,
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
    SceneCreate,
    ScenePublic,
    SyntheticSpec,
    TopoMapChanges,
    TopoMapPublic,
    VertexPage,
    VertexPublic,
)
from topofield_client.requests import Call, Requests, edge_query, graph_search, vertex_query

__all__ = ["TopoFieldClient"]

T = TypeVar("T")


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
            transport=transport or httpx.HTTPTransport(socket_options=_httpx.NODELAY),
            headers=_httpx.headers(token, headers),
            event_hooks=event_hooks,
        )
        self._req = Requests()
        self.retries = max(0, int(retries))

    # --- plumbing ----------------------------------------------------------------------------
    def _send(self, call: Call[T]) -> T:
        for attempt in range(self.retries + 1):
            try:
                resp = self._http.request(**_httpx.request_args(call))
                break
            except httpx.TransportError as exc:
                time.sleep(
                    _httpx.retry_delay(exc, call, attempt, self.retries, self._http.base_url)
                )
        return _httpx.answer(call, resp)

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

    def regions_npy(self, scene_id: str, points: Any) -> RegionArrays:
        """Region of each (x, y, z) point, metres, with the points sent as one ``.npy`` array
        and the answer read back as arrays (``index``, ``confidence``, ``vertex``, ``labels``):
        the bulk path, for thousands of points. Needs numpy (points: an (N, 3) array)."""
        return self._send(self._req.regions_npy(scene_id, points))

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
                src_file = _httpx.tar_directory(src, Path(tmp))
            else:
                src_file = src
            total = src_file.stat().st_size

            def body() -> Iterator[bytes]:
                sent = 0
                with open(src_file, "rb") as f:
                    while chunk := f.read(chunk_size):
                        sent += len(chunk)
                        yield chunk
                        if progress is not None:
                            progress(sent, total)

            try:
                resp = self._http.post(content=body(), **_httpx.upload_args(src.name, total))
            except httpx.TransportError as exc:
                raise _httpx.upload_error(exc) from exc
        return _httpx.upload_answer(resp)

    def list_scans(self) -> list[ScanPublic]:
        """The uploaded scans (``GET /v1/scans``)."""
        return self._send(self._req.list_scans())

    def get_scan(self, scan_id: str) -> ScanPublic:
        """One uploaded scan with its check report."""
        return self._send(self._req.get_scan(scan_id))

    def delete_scan(self, scan_id: str) -> None:
        """Delete an uploaded scan."""
        return self._send(self._req.delete_scan(scan_id))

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
        q = edge_query(edge_type, start, end, vertex, relationship, limit, cursor)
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
        body = graph_search(text, node_type, near, limit)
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
