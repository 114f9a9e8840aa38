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
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, Concatenate, ParamSpec, TypeVar

import httpx

from topofield_client import _httpx
from topofield_client._httpx import DEFAULT_TIMEOUT
from topofield_client.errors import TopoFieldTimeoutError
from topofield_client.models import JobPublic, ScanPublic
from topofield_client.requests import Call, Requests, client_method

__all__ = ["TopoFieldClient"]

T = TypeVar("T")
P = ParamSpec("P")


def _sync(
    build: Callable[Concatenate[Requests, P], Call[T]],
) -> Callable[Concatenate[TopoFieldClient, P], T]:
    """The client method that sends ``build``'s call and returns its answer (its signature
    and docstring are ``build``'s)."""

    def method(self: TopoFieldClient, /, *args: P.args, **kwargs: P.kwargs) -> T:
        return self._send(build(self._req, *args, **kwargs))

    return client_method(build, method, "TopoFieldClient")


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
    health = _sync(Requests.health)
    ready = _sync(Requests.ready)

    # --- scenes ------------------------------------------------------------------------------
    list_scenes = _sync(Requests.list_scenes)
    get_scene = _sync(Requests.get_scene)
    delete_scene = _sync(Requests.delete_scene)
    create_scene = _sync(Requests.create_scene)

    # --- jobs --------------------------------------------------------------------------------
    list_jobs = _sync(Requests.list_jobs)
    get_job = _sync(Requests.get_job)
    cancel_job = _sync(Requests.cancel_job)

    # --- queries -----------------------------------------------------------------------------
    regions = _sync(Requests.regions)
    regions_npy = _sync(Requests.regions_npy)
    objects = _sync(Requests.objects)
    localize_text = _sync(Requests.localize_text)
    localize_image = _sync(Requests.localize_image)
    plan = _sync(Requests.plan)
    add_frames = _sync(Requests.add_frames)

    # --- map ---------------------------------------------------------------------------------
    topomap = _sync(Requests.topomap)
    topomap_node_link = _sync(Requests.topomap_node_link)
    vertex = _sync(Requests.vertex)
    edge = _sync(Requests.edge)
    topomap_png = _sync(Requests.topomap_png)
    floors = _sync(Requests.floors)
    occupancy = _sync(Requests.occupancy)

    # --- graph retrieval ---------------------------------------------------------------------
    vertices = _sync(Requests.vertices)
    edges = _sync(Requests.edges)
    neighbors = _sync(Requests.neighbors)
    region_contents = _sync(Requests.region_contents)
    search = _sync(Requests.search)
    changes = _sync(Requests.changes)
    region_layout = _sync(Requests.region_layout)
    save_region_layout = _sync(Requests.save_region_layout)

    # --- uploaded scans ------------------------------------------------------------------------
    list_scans = _sync(Requests.list_scans)
    get_scan = _sync(Requests.get_scan)
    delete_scan = _sync(Requests.delete_scan)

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

    # --- jobs, waited for ---------------------------------------------------------------------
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
