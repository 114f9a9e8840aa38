"""``/v1/scans``: scans uploaded over HTTP (a native-scan tar / tar.gz, a ROS 1 bag, a ROS 2 bag
directory as a tar, or a Record3D ``.r3d``), listed and deleted; ``POST /v1/scenes`` builds
one by its ``scan_id``. See :mod:`topofield_service.uploads`."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status
from fastapi import Path as PathParam
from starlette.concurrency import run_in_threadpool

from topofield_client.models import ScanPublic, ScansPublic
from topofield_service.deps import ReadAuth, StateDep, WriteAuth
from topofield_service.problems import PROBLEM_RESPONSES, problem_response_doc
from topofield_service.settings import Settings
from topofield_service.uploads import UploadLimits, UploadStore, quota_exceeded, too_large

__all__ = ["router", "uploads_of"]

router = APIRouter(prefix="/v1/scans", tags=["scans"], responses=PROBLEM_RESPONSES)

_STORES: dict[Path, UploadStore] = {}
_GUARD = threading.Lock()


def uploads_of(store_root: Path, settings: Settings) -> UploadStore:
    """The upload store of a scene store (one per process; stale uploads cleared once)."""
    root = Path(store_root).resolve()
    with _GUARD:
        if root not in _STORES:
            limits = UploadLimits(
                settings.max_upload_bytes,
                settings.max_unpacked_bytes,
                settings.max_archive_members,
                settings.max_unpack_ratio,
                settings.max_stored_scan_bytes,
            )
            _STORES[root] = UploadStore(root, limits)
            _STORES[root].clear_incoming()
        return _STORES[root]


ScanIdPath = Annotated[
    str, PathParam(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$", description="Scan id")
]


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    dependencies=[WriteAuth],
    responses={
        201: {"description": "The scan, accepted, with its check report"},
        415: problem_response_doc("Not a scan archive, bag or .r3d (unrecognised first bytes)"),
        507: problem_response_doc(
            "The store's uploaded scans would pass their quota (max_stored_scan_bytes)"
        ),
    },
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/octet-stream": {
                    "schema": {
                        "type": "string",
                        "format": "binary",
                        "minLength": 1,
                        "description": "A .tar / .tar.gz (native scan or ROS 2 bag), a ROS 1"
                        " .bag or a Record3D .r3d, told by its first bytes (415 otherwise)",
                    }
                }
            },
        }
    },
)
async def upload_scan(
    request: Request,
    state: StateDep,
    filename: Annotated[str | None, Query(max_length=255)] = None,
) -> ScanPublic:
    """Upload a scan as the request body (streamed to disk): a ``.tar`` / ``.tar.gz`` of a
    native scan or of a ROS 2 bag directory, a ROS 1 ``.bag`` or a Record3D ``.r3d``. It is
    unpacked (safely: an archive's headers are checked before anything is written), imported
    to the native format and must pass ``scan check``; only the files of the scan are kept.
    413 past ``max_upload_bytes``, 415 for an unknown file type, 507 past the store's quota
    (``max_stored_scan_bytes``), 422 naming what is wrong otherwise (past
    ``max_archive_members``, ``max_unpacked_bytes`` or ``max_unpack_ratio`` too)."""
    uploads = uploads_of(state.store.root, state.settings)
    limit = uploads.limits.max_upload_bytes
    room = await run_in_threadpool(uploads.room)
    length = request.headers.get("content-length")
    if length is not None and length.isdigit() and int(length) > limit:
        raise too_large(limit)
    if length is not None and length.isdigit() and int(length) > room:
        raise quota_exceeded(uploads.limits.max_stored_bytes)
    work = await run_in_threadpool(uploads.incoming)
    try:
        target = work / "upload"
        size = 0
        with open(target, "wb") as out:  # small chunks; written as they come
            async for chunk in request.stream():
                size += len(chunk)
                if size > limit:
                    raise too_large(limit)
                if size > room:
                    raise quota_exceeded(uploads.limits.max_stored_bytes)
                out.write(chunk)
        record = await run_in_threadpool(uploads.accept, work, target, size, filename)
    finally:
        await run_in_threadpool(shutil.rmtree, work, True)
    return ScanPublic.model_validate(record)


@router.get("", dependencies=[ReadAuth])
async def list_scans(state: StateDep) -> ScansPublic:
    """The uploaded scans (without their check reports)."""
    uploads = uploads_of(state.store.root, state.settings)
    items = await run_in_threadpool(uploads.list)
    scans = [ScanPublic.model_validate({**r, "report": None}) for r in items]
    return ScansPublic(scans=scans, count=len(scans))


@router.get("/{scan_id}", dependencies=[ReadAuth])
async def read_scan(scan_id: ScanIdPath, state: StateDep) -> ScanPublic:
    """One uploaded scan with its check report."""
    uploads = uploads_of(state.store.root, state.settings)
    return ScanPublic.model_validate(await run_in_threadpool(uploads.record, scan_id))


@router.delete(
    "/{scan_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    dependencies=[WriteAuth],
    response_class=Response,
)
async def delete_scan(scan_id: ScanIdPath, state: StateDep) -> Response:
    """Delete an uploaded scan (scenes built from it keep their bundles)."""
    uploads = uploads_of(state.store.root, state.settings)
    await run_in_threadpool(uploads.delete, scan_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
