"""Scans uploaded over HTTP: kept in ``<store>/.scans/<scan_id>/`` as native scans.

An upload is streamed to a file in ``<store>/.scans/.incoming-*`` (never held in memory),
then recognised by its first bytes: a tar (optionally gzip) of a native scan or of a ROS 2 bag
directory, a ROS 1 ``.bag``, a bare ROS 2 ``.mcap`` file, or a Record3D ``.r3d`` (zip). Archives are unpacked with path
confinement (no absolute names, no ``..``, only regular files and directories: no symbolic or
hard links, no devices or FIFOs) and a limit on the unpacked bytes and the member count (a tar
bomb stops at the limit). Bags and captures are imported to the native format. The result must
pass ``scan check`` (:func:`topofield.scan.check.check_scan`) to be kept; otherwise, and on any
error, nothing of the upload is left in the store.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import tarfile
import time
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

from topofield_service.problems import ServiceError, TooLargeError

__all__ = ["SCANS_FOLDER", "UploadLimits", "UploadStore", "UploadError"]

SCANS_FOLDER = ".scans"
"""Folder of the store holding the uploaded scans (a dot name: never a scene)."""

_CHUNK = 1 << 20


class UploadError(ServiceError):
    """422: the upload is not a scan we can accept; ``slug`` names the problem."""

    status = 422
    slug = "invalid-scan-upload"


@dataclass(frozen=True)
class UploadLimits:
    max_upload_bytes: int
    max_unpacked_bytes: int
    max_members: int


def _kind(head: bytes) -> str:
    if head[:2] == b"\x1f\x8b":
        return "tar.gz"
    if len(head) >= 262 and head[257:262] == b"ustar":
        return "tar"
    if head.startswith(b"#ROSBAG V2.0"):
        return "bag"
    if head.startswith(b"\x89MCAP0\r\n"):
        return "mcap"
    if head[:4] == b"PK\x03\x04":
        return "r3d"
    raise ServiceError(
        "the upload is neither a tar / tar.gz archive, a ROS 1 bag, a ROS 2 .mcap nor a "
        "Record3D .r3d "
        "(unrecognised first bytes)",
        status=415,
        slug="unsupported-upload",
    )


def _safe_name(name: str) -> PurePosixPath:
    p = PurePosixPath(name)
    if p.is_absolute() or name.startswith(("/", "\\")):
        raise UploadError(f"archive member {name!r} has an absolute path", slug="unsafe-archive")
    if any(part == ".." for part in p.parts):
        raise UploadError(f"archive member {name!r} leaves the archive (..)", slug="unsafe-archive")
    parts = [x for x in p.parts if x not in ("", ".")]
    return PurePosixPath(*parts) if parts else PurePosixPath(".")


def unpack_tar(archive: Path, dest: Path, limits: UploadLimits) -> None:
    """Unpack ``archive`` into ``dest`` member by member, refusing anything unsafe."""
    members = 0
    unpacked = 0
    try:
        with tarfile.open(archive, mode="r:*") as tf:
            for m in tf:
                members += 1
                if members > limits.max_members:
                    raise UploadError(
                        f"the archive has more than {limits.max_members} members",
                        slug="too-many-members",
                    )
                rel = _safe_name(m.name)
                if m.issym() or m.islnk():
                    raise UploadError(
                        f"archive member {m.name!r} is a {'symbolic' if m.issym() else 'hard'} link",
                        slug="unsafe-archive",
                    )
                if not (m.isfile() or m.isdir()):
                    raise UploadError(
                        f"archive member {m.name!r} is not a regular file or directory "
                        "(device, FIFO or other special file)",
                        slug="unsafe-archive",
                    )
                target = dest / rel
                if m.isdir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                if unpacked + m.size > limits.max_unpacked_bytes:
                    raise UploadError(
                        f"the archive unpacks to more than {limits.max_unpacked_bytes} bytes",
                        slug="unpacked-too-large",
                    )
                target.parent.mkdir(parents=True, exist_ok=True)
                src = tf.extractfile(m)
                assert src is not None
                with src, open(target, "xb") as out:
                    while chunk := src.read(_CHUNK):
                        unpacked += len(chunk)
                        if unpacked > limits.max_unpacked_bytes:
                            raise UploadError(
                                f"the archive unpacks to more than {limits.max_unpacked_bytes} bytes",
                                slug="unpacked-too-large",
                            )
                        out.write(chunk)
    except (tarfile.TarError, EOFError, OSError, UnicodeDecodeError) as exc:
        if isinstance(exc, FileExistsError):
            raise UploadError("the archive holds a member twice", slug="corrupt-archive") from exc
        raise UploadError(
            f"the archive is corrupt or truncated ({type(exc).__name__}: {exc})",
            slug="corrupt-archive",
        ) from exc
    if members == 0:
        raise UploadError("the archive is empty", slug="empty-upload")


def _scan_root(folder: Path) -> Path:
    """The native scan or ROS 2 bag in an unpacked archive: at its top or in its one folder."""
    for cand in (folder, *[p for p in folder.iterdir() if p.is_dir()]):
        if (cand / "scan.json").is_file() or (cand / "metadata.yaml").is_file():
            return cand
    raise UploadError(
        "the archive holds no native scan (scan.json) and no ROS 2 bag (metadata.yaml), at "
        "its top or in one folder",
        slug="no-scan-in-archive",
    )


class UploadStore:
    """The uploaded scans of a store."""

    def __init__(self, store_root: Path, limits: UploadLimits) -> None:
        self.root = Path(store_root) / SCANS_FOLDER
        self.root.mkdir(parents=True, exist_ok=True)
        self.limits = limits

    def clear_incoming(self) -> None:
        """Remove what uploads interrupted by a crash left (call before serving)."""
        for stale in self.root.glob(".incoming-*"):
            shutil.rmtree(stale, ignore_errors=True)

    def incoming(self) -> Path:
        d = self.root / f".incoming-{secrets.token_hex(8)}"
        d.mkdir()
        return d

    def path(self, scan_id: str) -> Path:
        from topofield.store import validate_scene_id

        validate_scene_id(scan_id)
        return self.root / scan_id

    def record(self, scan_id: str) -> dict[str, Any]:
        path = self.path(scan_id)
        rec = path / "upload.json"
        if not rec.is_file():
            from topofield_service.problems import NotFoundError

            raise NotFoundError(f"no uploaded scan {scan_id!r}")
        return dict(json.loads(rec.read_text()))

    def list(self) -> list[dict[str, Any]]:
        out = []
        for p in sorted(self.root.iterdir()):
            if not p.name.startswith(".") and (p / "upload.json").is_file():
                out.append(json.loads((p / "upload.json").read_text()))
        return out

    def delete(self, scan_id: str) -> None:
        self.record(scan_id)
        trash = self.root / f".incoming-del-{secrets.token_hex(8)}"
        os.replace(self.path(scan_id), trash)
        shutil.rmtree(trash, ignore_errors=True)

    def accept(self, work: Path, upload: Path, size: int, filename: str | None) -> dict[str, Any]:
        """Recognise, unpack / import and check the uploaded file ``upload`` in ``work`` (an
        incoming folder); move the native scan into place. The caller removes ``work``."""
        from topofield.errors import TopoFieldError
        from topofield.scan.check import check_scan
        from topofield.scan.formats import open_scan, write_native

        if size == 0:
            raise UploadError("the upload is empty", slug="empty-upload")
        with open(upload, "rb") as f:
            head = f.read(512)
        kind = _kind(head)
        native = work / "scan"
        source_format = kind
        try:
            if kind in ("tar", "tar.gz"):
                unpacked = work / "unpacked"
                unpacked.mkdir()
                unpack_tar(upload, unpacked, self.limits)
                root = _scan_root(unpacked)
                if (root / "scan.json").is_file():
                    source_format = "native"
                    native = root
                else:
                    source_format = "rosbag2"
                    from topofield.scan.formats.rosbag import import_rosbag

                    import_rosbag(root, native)
            elif kind in ("bag", "mcap"):
                from topofield.scan.formats.rosbag import import_rosbag

                bag = upload.with_suffix(f".{kind}")
                upload.rename(bag)
                source_format = "rosbag1" if kind == "bag" else "rosbag2"
                import_rosbag(bag, native)
            else:
                r3d = upload.with_suffix(".r3d")
                upload.rename(r3d)
                source_format = "record3d"
                write_native(open_scan(r3d, format="record3d"), native)
            scan = open_scan(native, format="native")
            report = check_scan(scan, max_frames=30)
        except TopoFieldError as exc:
            raise UploadError(
                f"not a usable scan: {exc}".replace(str(work), "<upload>"), slug="invalid-scan"
            ) from exc
        if not report.ok:
            raise UploadError(
                "the scan fails `scan check`: " + "; ".join(report.problems),
                slug="scan-check-failed",
                report=_jsonable(report.to_dict()),
            )
        scan_id = f"scan-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-{secrets.token_hex(3)}"
        record = {
            "scan_id": scan_id,
            "filename": filename,
            "source_format": source_format,
            "frames": len(scan),
            "upload_bytes": size,
            "size_bytes": sum(p.stat().st_size for p in native.rglob("*") if p.is_file()),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "report": _jsonable(report.to_dict()),
        }
        (native / "upload.json").write_text(json.dumps(record, indent=1))
        os.replace(native, self.root / scan_id)
        return record


def _jsonable(value: Any) -> Any:
    """NaN / inf as None, so that the report is valid JSON."""
    if isinstance(value, float):
        return value if value == value and abs(value) != float("inf") else None
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def too_large(limit: int) -> TooLargeError:
    return TooLargeError(f"the upload is more than {limit} bytes", slug="too-large")
