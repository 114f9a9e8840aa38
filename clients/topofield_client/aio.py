"""The asyncio HTTP client of the TopoField service over httpx: :class:`AsyncTopoFieldClient`,
the sync client's methods awaited (what they send is :mod:`topofield_client.requests`').

A transport can be passed (``httpx.ASGITransport(app=app)`` runs the client against an app in
the same process, without a server).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import tempfile
import time
from collections.abc import AsyncIterator, Callable, Mapping, Sequence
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

__all__ = ["AsyncTopoFieldClient"]

T = TypeVar("T")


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
            transport=transport or httpx.AsyncHTTPTransport(socket_options=_httpx.NODELAY),
            headers=_httpx.headers(token, headers),
            event_hooks=event_hooks,
        )
        self._req = Requests()
        self.retries = max(0, int(retries))

    async def _send(self, call: Call[T]) -> T:
        for attempt in range(self.retries + 1):
            try:
                resp = await self._http.request(**_httpx.request_args(call))
                break
            except httpx.TransportError as exc:
                await asyncio.sleep(
                    _httpx.retry_delay(exc, call, attempt, self.retries, self._http.base_url)
                )
        return _httpx.answer(call, resp)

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

    async def regions_npy(self, scene_id: str, points: Any) -> RegionArrays:
        """Region of each (x, y, z) point, metres, with the points sent as one ``.npy`` array
        and the answer read back as arrays (``index``, ``confidence``, ``vertex``, ``labels``):
        the bulk path, for thousands of points. Needs numpy (points: an (N, 3) array)."""
        return await self._send(self._req.regions_npy(scene_id, points))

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
        q = edge_query(edge_type, start, end, vertex, relationship, limit, cursor)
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
        body = graph_search(text, node_type, near, limit)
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
                src_file = await asyncio.to_thread(_httpx.tar_directory, src, Path(tmp))
            else:
                src_file = src
            total = (await asyncio.to_thread(src_file.stat)).st_size
            f = stack.enter_context(open(src_file, "rb"))  # read on worker threads below

            async def body() -> AsyncIterator[bytes]:
                sent = 0
                while chunk := await asyncio.to_thread(f.read, chunk_size):
                    sent += len(chunk)
                    yield chunk
                    if progress is not None:
                        progress(sent, total)

            try:
                resp = await self._http.post(content=body(), **_httpx.upload_args(src.name, total))
            except httpx.TransportError as exc:
                raise _httpx.upload_error(exc) from exc
        return _httpx.upload_answer(resp)

    async def list_scans(self) -> list[ScanPublic]:
        """The uploaded scans (``GET /v1/scans``)."""
        return await self._send(self._req.list_scans())

    async def get_scan(self, scan_id: str) -> ScanPublic:
        """One uploaded scan with its check report."""
        return await self._send(self._req.get_scan(scan_id))

    async def delete_scan(self, scan_id: str) -> None:
        """Delete an uploaded scan."""
        return await self._send(self._req.delete_scan(scan_id))
