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
from collections.abc import AsyncIterator, Callable, Coroutine, Mapping
from pathlib import Path
from typing import Any, Concatenate, ParamSpec, TypeVar

import httpx

from topofield_client import _httpx
from topofield_client._httpx import DEFAULT_TIMEOUT
from topofield_client.errors import TopoFieldTimeoutError
from topofield_client.models import JobPublic, ScanPublic
from topofield_client.requests import Call, Requests, client_method

__all__ = ["AsyncTopoFieldClient"]

T = TypeVar("T")
P = ParamSpec("P")


def _async(
    build: Callable[Concatenate[Requests, P], Call[T]],
) -> Callable[Concatenate[AsyncTopoFieldClient, P], Coroutine[Any, Any, T]]:
    """The coroutine method that sends ``build``'s call and returns its answer (its signature
    and docstring are ``build``'s)."""

    async def method(self: AsyncTopoFieldClient, /, *args: P.args, **kwargs: P.kwargs) -> T:
        return await self._send(build(self._req, *args, **kwargs))

    return client_method(build, method, "AsyncTopoFieldClient")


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

    health = _async(Requests.health)
    ready = _async(Requests.ready)

    list_scenes = _async(Requests.list_scenes)
    get_scene = _async(Requests.get_scene)
    delete_scene = _async(Requests.delete_scene)
    create_scene = _async(Requests.create_scene)

    list_jobs = _async(Requests.list_jobs)
    get_job = _async(Requests.get_job)
    cancel_job = _async(Requests.cancel_job)

    regions = _async(Requests.regions)
    regions_npy = _async(Requests.regions_npy)
    objects = _async(Requests.objects)
    localize_text = _async(Requests.localize_text)
    localize_image = _async(Requests.localize_image)
    plan = _async(Requests.plan)
    add_frames = _async(Requests.add_frames)

    topomap = _async(Requests.topomap)
    topomap_node_link = _async(Requests.topomap_node_link)
    vertex = _async(Requests.vertex)
    edge = _async(Requests.edge)
    topomap_png = _async(Requests.topomap_png)
    floors = _async(Requests.floors)
    occupancy = _async(Requests.occupancy)

    # --- graph retrieval ---------------------------------------------------------------------
    vertices = _async(Requests.vertices)
    edges = _async(Requests.edges)
    neighbors = _async(Requests.neighbors)
    region_contents = _async(Requests.region_contents)
    search = _async(Requests.search)
    changes = _async(Requests.changes)
    region_layout = _async(Requests.region_layout)
    save_region_layout = _async(Requests.save_region_layout)

    # --- uploaded scans ------------------------------------------------------------------------
    list_scans = _async(Requests.list_scans)
    get_scan = _async(Requests.get_scan)
    delete_scan = _async(Requests.delete_scan)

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

    # --- jobs, waited for ---------------------------------------------------------------------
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
