"""httpx plumbing the sync and async HTTP clients share: headers, socket options, which
failures are retried and how long to wait, error answers as exceptions, the scan upload's
request."""

from __future__ import annotations

import socket
import tarfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import httpx

from topofield_client.errors import TopoFieldConnectionError, TopoFieldTimeoutError, error_for
from topofield_client.models import ScanPublic
from topofield_client.requests import Call

__all__ = [
    "DEFAULT_TIMEOUT",
    "NODELAY",
    "answer",
    "headers",
    "request_args",
    "retry_delay",
    "tar_directory",
    "upload_args",
    "upload_answer",
    "upload_error",
]

T = TypeVar("T")

DEFAULT_TIMEOUT = httpx.Timeout(30.0, connect=5.0)
_RETRYABLE = (httpx.ConnectError, httpx.ConnectTimeout)
_USER_AGENT = "topofield-client/0.1"
NODELAY = [(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)]
"""Requests go out at once (httpx writes a POST's headers and body separately; Nagle would
hold the body back until the headers are acknowledged)."""
_JSON_HEADERS = {"content-type": "application/json"}


def headers(token: str | None, extra: Mapping[str, str] | None) -> dict[str, str]:
    """Every request's headers: user agent, ``Accept``, the token as ``Authorization: Bearer``
    (RFC 6750), then ``extra``."""
    h = {"User-Agent": _USER_AGENT, "Accept": "application/json"}
    if token:
        h["Authorization"] = f"Bearer {token}"
    h.update(extra or {})
    return h


def request_args(call: Call[Any]) -> dict[str, Any]:
    """The keyword arguments of ``httpx.Client.request`` (or the async one's) for ``call``."""
    return {
        "method": call.method,
        "url": call.path,
        "json": call.json,
        "content": call.content,
        "headers": call.headers or (_JSON_HEADERS if call.content is not None else None),
        "params": call.params,
        "files": call.files,
        "data": call.data,
    }


def retry_delay(
    exc: httpx.TransportError, call: Call[Any], attempt: int, retries: int, base_url: object
) -> float:
    """Seconds to wait before the next attempt after ``exc`` (attempt ``attempt`` of
    ``retries + 1``). Only connection failures (refused, connect timeout) are retried: a
    request that reached the service is never sent twice; anything else, or the last
    attempt's failure, raises the client's error."""
    if isinstance(exc, _RETRYABLE):
        if attempt == retries:
            raise TopoFieldConnectionError(f"cannot reach {base_url}: {exc}") from exc
        return float(0.1 * 2**attempt)
    if isinstance(exc, httpx.TimeoutException):
        raise TopoFieldTimeoutError(f"{call.method} {call.path}: {exc}") from exc
    raise TopoFieldConnectionError(f"{call.method} {call.path}: {exc}") from exc


def raise_for(resp: httpx.Response, ok: tuple[int, ...] = ()) -> None:
    """Raise the :class:`~topofield_client.errors.TopoFieldAPIError` of an error answer
    (status >= 400 and not in ``ok``), with the service's problem document."""
    if resp.status_code < 400 or resp.status_code in ok:
        return
    body: Any
    try:
        body = resp.json()
    except ValueError:
        body = resp.text
    raise error_for(resp.status_code, body, resp.reason_phrase)


def answer(call: Call[T], resp: httpx.Response) -> T:
    """The answer of ``call`` (an error answer raises)."""
    raise_for(resp, call.ok_statuses)
    if call.parse_with_headers is not None:
        return call.parse_with_headers(resp.content, resp.headers)
    return call.parse(resp.content)


# --- scan uploads --------------------------------------------------------------------------------
def tar_directory(src: Path, tmp: Path) -> Path:
    """A directory (a native scan or a ROS 2 bag) as an uncompressed tar in ``tmp``."""
    archive = tmp / f"{src.name}.tar"
    with tarfile.open(archive, "w") as tf:
        tf.add(src, arcname=src.name)
    return archive


def upload_args(name: str, total: int) -> dict[str, Any]:
    """``POST /v1/scans`` of a file called ``name`` of ``total`` bytes, except its body."""
    return {
        "url": "/v1/scans",
        "params": {"filename": name[:255]},
        "headers": {"Content-Type": "application/octet-stream", "Content-Length": str(total)},
    }


def upload_error(exc: httpx.TransportError) -> Exception:
    """The client's error for an upload that failed on the way."""
    if isinstance(exc, httpx.TimeoutException):
        return TopoFieldTimeoutError(f"POST /v1/scans: {exc}")
    return TopoFieldConnectionError(f"POST /v1/scans: {exc}")


def upload_answer(resp: httpx.Response) -> ScanPublic:
    """The accepted scan (an error answer raises)."""
    raise_for(resp)
    return ScanPublic.model_validate_json(resp.content)
