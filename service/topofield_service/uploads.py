"""Scans uploaded over HTTP: kept in ``<store>/.scans/<scan_id>/`` as native scans.

An upload is streamed to a file in ``<store>/.scans/.incoming-*`` (never held in memory),
then recognised by its first bytes: a tar (optionally gzip) of a native scan or of a ROS 2 bag
directory, a ROS 1 ``.bag``, a bare ROS 2 ``.mcap`` file, or a Record3D ``.r3d`` (zip). A tar's headers are walked first
(:func:`walk_tar`: header sizes, member count, declared bytes, member types), before anything
is written or ``tarfile`` reads it; then it is unpacked with path confinement (no absolute
names, no ``..``, only regular files and directories: no symbolic or hard links, no devices or
FIFOs) and the same limits counted again. An upload may unpack to ``max_unpack_ratio`` times
its size (at least :data:`UNPACK_FLOOR`), at most ``max_unpacked_bytes`` and the room left
under the store's quota. Bags and captures are imported to the native format. The result must
pass ``scan check`` (:func:`topofield.scan.check.check_scan`) to be kept, and only the files of
the scan are kept; otherwise, and on any error, nothing of the upload is left in the store.
Error details name the upload, never a server path or an exception's text.
"""

from __future__ import annotations

import gzip
import io
import json
import logging
import os
import secrets
import shutil
import tarfile
import time
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any, BinaryIO, cast

from topofield.scan.folder import NATIVE_FILES, SCAN_FILE, ScanFolder
from topofield_service.problems import ServiceError, TooLargeError

__all__ = [
    "MAX_TAR_HEADER_BYTES",
    "SCANS_FOLDER",
    "QuotaError",
    "TarSummary",
    "UploadError",
    "UploadLimits",
    "UploadStore",
    "unpack_tar",
    "walk_tar",
]

SCANS_FOLDER = ".scans"
"""Folder of the store holding the uploaded scans (a dot name: never a scene)."""

_CHUNK = 1 << 20

log = logging.getLogger(__name__)


class UploadError(ServiceError):
    """422: the upload is not a scan we can accept; ``slug`` names the problem."""

    status = 422
    slug = "invalid-scan-upload"


class QuotaError(ServiceError):
    """507 (RFC 4918, Insufficient Storage): the store's uploaded scans would pass their quota."""

    status = 507
    slug = "scan-quota"


UNPACK_FLOOR = 64 * 1024 * 1024
"""Bytes any upload may unpack to whatever the ratio (a small archive of a small scan)."""


@dataclass(frozen=True)
class UploadLimits:
    """The limits of one store's uploads (the service's settings of the same names)."""

    max_upload_bytes: int
    max_unpacked_bytes: int
    max_members: int
    max_unpack_ratio: float = 20.0
    max_stored_bytes: int = 64 * 1024**3

    def unpack_limit(self, upload_bytes: int, room: int | None = None) -> int:
        """Bytes an upload of ``upload_bytes`` may unpack to: ``max_unpack_ratio`` times its
        size (at least :data:`UNPACK_FLOOR`), at most ``max_unpacked_bytes`` and ``room``."""
        limit = min(
            self.max_unpacked_bytes, max(int(self.max_unpack_ratio * upload_bytes), UNPACK_FLOOR)
        )
        return limit if room is None else max(0, min(limit, room))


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
        raise UploadError(
            f"archive member {name[:100]!r} has an absolute path", slug="unsafe-archive"
        )
    if any(part == ".." for part in p.parts):
        raise UploadError(
            f"archive member {name[:100]!r} leaves the archive (..)", slug="unsafe-archive"
        )
    parts = [x for x in p.parts if x not in ("", ".")]
    return PurePosixPath(*parts) if parts else PurePosixPath(".")


# --- tar: a walk over the headers first, then the extraction ----------------------------------
# The header layout is POSIX.1-1988 ustar / POSIX.1-2001 pax (IEEE Std 1003.1, "pax" utility,
# "ustar Interchange Format" and "pax Header Block"), with GNU's long-name (``L``) and
# long-link (``K``) headers and base-256 numbers. Python's ``tarfile`` reads a long-name or pax
# header's whole declared size into memory before it returns the member, so nothing of an
# archive reaches ``tarfile`` before this walk has bounded every header, the member count and
# the declared unpacked size.

_BLOCK = 512
MAX_TAR_HEADER_BYTES = 64 * 1024
"""Largest GNU long-name or pax extended header accepted, bytes (paths are a few hundred)."""
_REGULAR = (b"0", b"\0", b"7")  # regular file, old-style regular file, contiguous file
_META = (b"L", b"x", b"X", b"g")  # GNU long name, pax (POSIX, Solaris), pax global
_LINKS = {b"1": "hard link", b"2": "symbolic link", b"K": "link (GNU long link name)"}


def _tar_number(field: bytes) -> int:
    """A numeric header field: octal ASCII (NUL / space padded) or GNU base-256."""
    if field[:1] == b"\x80":  # GNU base-256, positive: the remaining bytes big-endian
        return int.from_bytes(field[1:], "big")
    if field[:1] == b"\xff":
        raise ValueError("negative size")
    text = field.split(b"\0", 1)[0].strip(b" ")
    return int(text or b"0", 8)


def _checksum_ok(block: bytes) -> bool:
    """The header checksum: the sum of its bytes with the checksum field read as spaces
    (unsigned, or signed as some old writers did)."""
    try:
        stored = _tar_number(block[148:156])
    except ValueError:
        return False
    masked = block[:148] + b" " * 8 + block[156:]
    unsigned = sum(masked)
    if stored == unsigned:
        return True
    high = sum(1 for b in masked if b > 127)  # the signed sum: each byte over 127 less 256
    return stored == unsigned - 256 * high


def _pax_records(data: bytes) -> dict[str, bytes]:
    """The ``"<length> <keyword>=<value>\\n"`` records of a pax extended header."""
    out: dict[str, bytes] = {}
    pos = 0
    while pos < len(data) and data[pos] != 0:
        space = data.find(b" ", pos)
        length = int(data[pos:space]) if space > pos and data[pos:space].isdigit() else 0
        end = pos + length
        if length <= space - pos or end > len(data) or data[end - 1 : end] != b"\n":
            raise ValueError("malformed pax record")
        key, eq, value = data[space + 1 : end - 1].partition(b"=")
        if not eq:
            raise ValueError("malformed pax record")
        out[key.decode("utf-8", "replace")] = value
        pos = end
    return out


def _read_exact(stream: BinaryIO, n: int) -> bytes:
    parts, left = [], n
    while left > 0:
        chunk = stream.read(min(left, _CHUNK))
        if not chunk:
            break
        parts.append(chunk)
        left -= len(chunk)
    return b"".join(parts)


def _skip(stream: BinaryIO, n: int) -> None:
    if len(_read_exact(stream, n)) != n:  # read in chunks: a plain file or a gzip stream
        raise EOFError("the archive ends inside a member")


def _member_label(block: bytes, long_name: bytes | None) -> str:
    raw = long_name if long_name is not None else block[:100].split(b"\0", 1)[0]
    return repr(raw[:100].decode("utf-8", "replace"))


@dataclass(frozen=True)
class TarSummary:
    """What the header walk found: headers (members, long-name and pax headers counted)
    and the bytes the regular files declare."""

    members: int
    declared_bytes: int


def walk_tar(stream: BinaryIO, max_members: int, max_unpacked: int) -> TarSummary:
    """Read every 512-byte header of a (decompressed) tar stream and skip the data, refusing
    (:class:`UploadError`) before anything is extracted: more than ``max_members`` headers, a
    long-name / pax header over :data:`MAX_TAR_HEADER_BYTES`, regular files declaring more
    than ``max_unpacked`` bytes in all, and any member that is not a regular file or a
    directory (links, devices, FIFOs, sparse and unknown types). Memory: one header at a
    time."""
    members = declared = 0
    pax_size: int | None = None  # a pax "size" record: the next member's real size
    long_name: bytes | None = None
    while True:
        block = _read_exact(stream, _BLOCK)
        if not block:
            break  # no end-of-archive blocks: tarfile accepts that too
        if len(block) < _BLOCK:
            raise EOFError("the archive ends inside a header")
        if block.count(0) == _BLOCK:
            break  # end of archive
        if not _checksum_ok(block):
            raise UploadError("a tar header is corrupt (bad checksum)", slug="corrupt-archive")
        members += 1
        if members > max_members:
            raise UploadError(
                f"the archive has more than {max_members} members", slug="too-many-members"
            )
        kind = block[156:157]
        try:
            size = _tar_number(block[124:136])
        except ValueError:
            raise UploadError("a tar header has an invalid size", slug="corrupt-archive") from None
        if kind in _LINKS:
            label = _member_label(block, long_name)
            raise UploadError(f"archive member {label} is a {_LINKS[kind]}", slug="unsafe-archive")
        if kind in _META:
            if size > MAX_TAR_HEADER_BYTES:
                raise UploadError(
                    f"the archive has a {'long-name' if kind == b'L' else 'pax'} header of "
                    f"{size} bytes (at most {MAX_TAR_HEADER_BYTES})",
                    slug="archive-header-too-large",
                )
            data = _read_exact(stream, -(-size // _BLOCK) * _BLOCK)
            if len(data) < size:
                raise EOFError("the archive ends inside a header")
            if kind == b"L":
                long_name = data[:size].split(b"\0", 1)[0]
                continue
            try:
                records = _pax_records(data[:size])
                if any(k.startswith("GNU.sparse") for k in records):
                    raise UploadError(
                        "the archive holds a sparse file (not supported)", slug="unsafe-archive"
                    )
                if "size" in records:
                    if kind == b"g":  # tarfile applies only a per-member size: refuse the doubt
                        raise ValueError("a global pax header sets a size")
                    pax_size = int(records["size"])
                    if pax_size < 0:
                        raise ValueError("negative size")
            except ValueError:
                raise UploadError(
                    "a pax header of the archive is malformed", slug="corrupt-archive"
                ) from None
            continue
        real = pax_size if pax_size is not None else size
        label = _member_label(block, long_name) if real or kind not in _REGULAR else ""
        pax_size, long_name = None, None
        is_dir = kind == b"5" or (kind == b"\0" and block[:100].split(b"\0", 1)[0].endswith(b"/"))
        if is_dir:
            if real:  # tarfile would not skip a directory's data: refuse the ambiguity
                raise UploadError(
                    f"archive member {label} is a directory with {real} bytes of data",
                    slug="corrupt-archive",
                )
            continue
        if kind not in _REGULAR:
            raise UploadError(
                f"archive member {label} is not a regular file or directory "
                "(device, FIFO, sparse or other special file)",
                slug="unsafe-archive",
            )
        declared += real
        if declared > max_unpacked:
            raise UploadError(
                f"the archive unpacks to more than {max_unpacked} bytes", slug="unpacked-too-large"
            )
        _skip(stream, -(-real // _BLOCK) * _BLOCK)
    return TarSummary(members, declared)


class _CappedReads(io.RawIOBase):
    """A file whose single reads are capped: ``tarfile`` reads a header in one call, so no
    header larger than the cap can ever be read into memory (the walk refuses them first;
    this holds even if ``tarfile`` read the archive differently)."""

    def __init__(self, raw: BinaryIO, cap: int) -> None:
        self._raw = raw
        self._cap = cap

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def read(self, n: int | None = -1) -> bytes:
        if n is None or n < 0 or n > self._cap:
            raise UploadError(
                "the archive has a header larger than the limit", slug="archive-header-too-large"
            )
        return self._raw.read(n)

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._raw.seek(offset, whence)

    def tell(self) -> int:
        return self._raw.tell()


def _open_stream(archive: Path) -> BinaryIO:
    with open(archive, "rb") as f:
        gz = f.read(2) == b"\x1f\x8b"
    # GzipFile and BufferedReader both are binary streams (typeshed names no common class)
    return cast("BinaryIO", gzip.open(archive, "rb") if gz else open(archive, "rb"))


def unpack_tar(
    archive: Path, dest: Path, limits: UploadLimits, max_unpacked: int | None = None
) -> int:
    """Unpack ``archive`` (a tar, optionally gzip) into ``dest``, refusing anything unsafe:
    first :func:`walk_tar` over its headers (nothing written yet), then member by member with
    the same limits counted again. ``max_unpacked``: the bytes this upload may unpack to
    (default ``limits.max_unpacked_bytes``). Returns the bytes written."""
    cap_bytes = limits.max_unpacked_bytes if max_unpacked is None else max_unpacked
    members = 0
    unpacked = 0
    try:
        with _open_stream(archive) as stream:
            summary = walk_tar(stream, limits.max_members, cap_bytes)
        if summary.members == 0:
            raise UploadError("the archive is empty", slug="empty-upload")
        cap = max(_CHUNK, MAX_TAR_HEADER_BYTES + _BLOCK)
        with (
            _open_stream(archive) as stream,
            tarfile.open(fileobj=_CappedReads(stream, cap), mode="r:") as tf,
        ):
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
                        f"archive member {m.name[:100]!r} is a "
                        f"{'symbolic' if m.issym() else 'hard'} link",
                        slug="unsafe-archive",
                    )
                if not (m.isfile() or m.isdir()) or m.issparse():
                    raise UploadError(
                        f"archive member {m.name[:100]!r} is not a regular file or directory "
                        "(device, FIFO or other special file)",
                        slug="unsafe-archive",
                    )
                target = dest / rel
                if m.isdir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                if unpacked + m.size > cap_bytes:
                    raise UploadError(
                        f"the archive unpacks to more than {cap_bytes} bytes",
                        slug="unpacked-too-large",
                    )
                target.parent.mkdir(parents=True, exist_ok=True)
                src = tf.extractfile(m)
                assert src is not None
                with src, open(target, "xb") as out:
                    while chunk := src.read(_CHUNK):
                        unpacked += len(chunk)
                        if unpacked > cap_bytes:
                            raise UploadError(
                                f"the archive unpacks to more than {cap_bytes} bytes",
                                slug="unpacked-too-large",
                            )
                        out.write(chunk)
    except UploadError:
        raise
    except FileExistsError as exc:
        raise UploadError("the archive holds a member twice", slug="corrupt-archive") from exc
    except (tarfile.TarError, EOFError, OSError, UnicodeDecodeError, zlib.error) as exc:
        # the exception's text may name server paths or hold archive bytes: never in a reply
        log.info("upload archive unreadable: %s", type(exc).__name__)
        raise UploadError(
            f"the archive is corrupt or truncated ({type(exc).__name__})", slug="corrupt-archive"
        ) from exc
    return unpacked


def _scan_root(folder: Path) -> Path:
    """The native scan or ROS 2 bag in an unpacked archive: at its top or in its one folder."""
    for cand in (folder, *[p for p in folder.iterdir() if p.is_dir()]):
        if (cand / SCAN_FILE).is_file() or (cand / "metadata.yaml").is_file():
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

    def used_bytes(self) -> int:
        """Bytes the accepted uploads take (their records' ``size_bytes``)."""
        return sum(int(r.get("size_bytes") or 0) for r in self.list())

    def room(self) -> int:
        """Bytes left under the store's quota (``max_stored_scan_bytes``)."""
        return max(0, self.limits.max_stored_bytes - self.used_bytes())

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
        room = self.room()
        if size > room:
            raise quota_exceeded(self.limits.max_stored_bytes)
        unpack_limit = self.limits.unpack_limit(size, room)
        native = work / "scan"
        source_format = kind
        try:
            if kind in ("tar", "tar.gz"):
                unpacked = work / "unpacked"
                unpacked.mkdir()
                unpack_tar(upload, unpacked, self.limits, unpack_limit)
                root = _scan_root(unpacked)
                if (root / SCAN_FILE).is_file():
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
                check_zip(r3d, self.limits.max_members, unpack_limit)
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
        if source_format == "native":
            prune_native(native, scan.frame_names)
        scan_id = f"scan-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-{secrets.token_hex(3)}"
        stored = sum(p.stat().st_size for p in native.rglob("*") if p.is_file())
        if stored > self.room():
            raise quota_exceeded(self.limits.max_stored_bytes)
        record = {
            "scan_id": scan_id,
            "filename": filename,
            "source_format": source_format,
            "frames": len(scan),
            "upload_bytes": size,
            "size_bytes": stored,
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "report": _jsonable(report.to_dict()),
        }
        (native / "upload.json").write_text(json.dumps(record, indent=1))
        os.replace(native, self.root / scan_id)
        return record


def prune_native(root: Path, frames: list[str]) -> int:
    """Delete everything in the native scan ``root`` that is not part of the scan: the files
    of :data:`~topofield.scan.folder.NATIVE_FILES` and each frame's colour, depth and instance
    images (:meth:`~topofield.scan.folder.ScanFolder.frame_files`) stay. Returns the bytes
    removed."""
    folder = ScanFolder(root)
    keep = {folder.path(name) for name in NATIVE_FILES}
    for name in frames:
        keep.update(folder.frame_files(name))
    removed = 0
    for path in sorted(root.rglob("*"), key=lambda p: len(p.parts), reverse=True):
        if path.is_symlink() or (path.is_file() and path not in keep):
            removed += path.lstat().st_size
            path.unlink()
        elif path.is_dir() and not any(path.iterdir()):
            path.rmdir()
    return removed


def check_zip(path: Path, max_members: int, max_unpacked: int) -> None:
    """Bound a zip (a Record3D ``.r3d``) from its central directory before any member is read:
    at most ``max_members`` members declaring at most ``max_unpacked`` bytes in all (each
    member's actual inflated size is capped where it is read:
    :func:`topofield.scan.formats.record3d.read_member`)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise UploadError(
            f"not a usable scan: not a Record3D .r3d file ({type(exc).__name__})",
            slug="invalid-scan",
        ) from exc
    if len(infos) > max_members:
        raise UploadError(
            f"the archive has more than {max_members} members", slug="too-many-members"
        )
    if sum(i.file_size for i in infos) > max_unpacked:
        raise UploadError(
            f"the archive unpacks to more than {max_unpacked} bytes", slug="unpacked-too-large"
        )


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


def quota_exceeded(quota: int) -> QuotaError:
    return QuotaError(
        f"the store's uploaded scans would take more than their quota of {quota} bytes"
    )
