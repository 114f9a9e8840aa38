"""Upload bombs (issue 24, items 1-4) against a real uvicorn server: tar long-name and pax
headers declaring huge sizes, too many members, a Record3D ``.r3d`` whose metadata or depth
inflates far past its size, a valid scan carrying junk; each refused before it is unpacked
(or kept without the junk), with a short problem document that names no server path. The
payloads are small: a header that declares a size needs a few bytes, zeros compress well."""

from __future__ import annotations

import gzip
import io
import json
import tarfile
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.scan.fixtures import write_record3d
from tests.service.live import serving_store
from topofield.errors import ScanFormatError
from topofield.scan.formats import read_native
from topofield.scan.formats.record3d import MAX_METADATA_BYTES, read_record3d
from topofield_service.problems import MAX_DETAIL, problem, problem_for
from topofield_service.uploads import (
    MAX_TAR_HEADER_BYTES,
    SCANS_FOLDER,
    UNPACK_FLOOR,
    QuotaError,
    UploadError,
    UploadLimits,
    UploadStore,
    unpack_tar,
)

TOKEN = "bombs-token-8d2f6a91c3"
MAX_MEMBERS = 300
MAX_REPLY = 64 * 1024


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    """Generous byte limits (1 GiB unpacked): what refuses the bombs is the new checks."""
    root = tmp_path_factory.mktemp("bombs")
    limits = {"max_unpacked_bytes": 1024**3, "max_archive_members": MAX_MEMBERS}
    with serving_store(root, TOKEN, max_upload_bytes=200 * 1024 * 1024, **limits) as url:
        yield url, root / "store"


def _post(url: str, body: bytes) -> httpx.Response:
    headers = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/octet-stream"}
    return httpx.post(f"{url}/v1/scans", content=body, headers=headers, timeout=120)


def _refused(r: httpx.Response, store: Path, slug: str) -> dict[str, str]:
    """A short 422 problem of type ``slug`` that names no server path; nothing left."""
    assert len(r.content) < MAX_REPLY, f"a {len(r.content)}-byte reply"
    assert r.status_code == 422, (r.status_code, r.text[:300])
    doc = r.json()
    assert doc["type"].endswith(":" + slug), doc
    assert len(doc["detail"]) <= MAX_DETAIL
    assert str(store) not in r.text and SCANS_FOLDER not in r.text, doc
    assert sorted(p.name for p in (store / SCANS_FOLDER).iterdir()) == []
    return dict(doc)


def _gz_tar(header: bytes, zeros: int, tail: bytes = b"") -> bytes:
    """gzip of ``header`` + ``zeros`` zero bytes + ``tail``, compressed as it goes."""
    gz = zlib.compressobj(6, zlib.DEFLATED, 31)
    parts = [gz.compress(header)]
    chunk = b"\0" * (1 << 20)
    for start in range(0, zeros, len(chunk)):
        parts.append(gz.compress(chunk[: min(len(chunk), zeros - start)]))
    parts.append(gz.compress(tail))
    return b"".join([*parts, gz.flush()])


def _meta_header(kind: bytes, size: int) -> bytes:
    info = tarfile.TarInfo("././@LongLink" if kind == tarfile.GNUTYPE_LONGNAME else "pax")
    info.type, info.size = kind, size
    return info.tobuf(format=tarfile.GNU_FORMAT)


@pytest.mark.parametrize("kind", [tarfile.GNUTYPE_LONGNAME, tarfile.XHDTYPE])
def test_a_header_declaring_a_huge_size_is_refused_from_its_header(
    server: tuple[str, Path], kind: bytes
) -> None:
    """A long-name / pax header declaring 1 GiB (4 MiB of it sent): tarfile would read the
    whole declared size into memory first; it is refused from the 512-byte header."""
    url, store = server
    body = _gz_tar(_meta_header(kind, 1024**3), 4 * 1024 * 1024)
    assert len(body) < 64 * 1024
    doc = _refused(_post(url, body), store, "archive-header-too-large")
    assert str(MAX_TAR_HEADER_BYTES) in doc["detail"]


@pytest.mark.parametrize("fmt", [tarfile.GNU_FORMAT, tarfile.PAX_FORMAT])
def test_a_long_name_never_comes_back_in_the_reply(server: tuple[str, Path], fmt: int) -> None:
    """An 8 MiB member name (GNU long name or pax path, 8 KB gzipped) was read whole and
    came back in the 422 (the OSError's text, with the server's path in it)."""
    url, store = server
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz", format=fmt) as tf:
        info = tarfile.TarInfo("tiny/" + "A" * (8 * 1024 * 1024))
        tf.addfile(info, io.BytesIO(b""))
    _refused(_post(url, buf.getvalue()), store, "archive-header-too-large")


def test_too_many_members_are_counted_before_anything_is_written(
    server: tuple[str, Path], tmp_path: Path
) -> None:
    url, store = server
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tf:
        for i in range(MAX_MEMBERS * 4):
            tf.addfile(tarfile.TarInfo(f"tiny/f{i}"), io.BytesIO(b""))
    _refused(_post(url, buf.getvalue()), store, "too-many-members")
    # the same archive unpacked directly: the walk over the headers refuses it, not file 301
    (tmp_path / "many.tar").write_bytes(buf.getvalue())
    dest = tmp_path / "dest"
    dest.mkdir()
    limits = UploadLimits(1 << 30, 1 << 30, MAX_MEMBERS)
    with pytest.raises(UploadError) as err:
        unpack_tar(tmp_path / "many.tar", dest, limits)
    assert err.value.slug == "too-many-members"
    assert list(dest.rglob("*")) == []


def _scan_tar_gz(scan_dir: Path, extra: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tf:
        tf.add(scan_dir, arcname="tiny")
        for name, data in extra.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
    return gzip.compress(buf.getvalue(), 6)


def test_a_scan_with_a_junk_member_past_the_ratio_is_refused(
    server: tuple[str, Path], tiny_scan_dir: Path
) -> None:
    """A valid scan + 100 MiB of zeros (about 0.5 MB uploaded): past ``max_unpack_ratio``
    (and its 64 MiB floor) though far under ``max_unpacked_bytes`` (1 GiB here): refused
    from the headers; it used to be accepted with the junk kept in the store."""
    url, store = server
    tar = io.BytesIO()
    with tarfile.open(fileobj=tar, mode="w") as tf:
        tf.add(tiny_scan_dir, arcname="tiny")
        end = tf.offset  # the members, without the end-of-archive blocks
    head = tar.getvalue()[:end]
    junk = tarfile.TarInfo("tiny/junk.bin")
    junk.size = 100 * 1024 * 1024
    body = _gz_tar(head + junk.tobuf(), junk.size, b"\0" * 1024)
    assert len(body) * 20 < UNPACK_FLOOR < junk.size
    doc = _refused(_post(url, body), store, "unpacked-too-large")
    assert str(UNPACK_FLOOR) in doc["detail"]


def test_only_the_files_of_the_scan_are_kept(server: tuple[str, Path], tiny_scan_dir: Path) -> None:
    url, store = server
    body = _scan_tar_gz(
        tiny_scan_dir,
        {"tiny/notes.bin": b"x" * 5000, "tiny/rgb/extra.png": b"y" * 100, "tiny/a/b/c": b"z"},
    )
    r = _post(url, body)
    assert r.status_code == 201, r.text[:300]
    kept = store / SCANS_FOLDER / r.json()["scan_id"]
    names = {p.relative_to(kept).as_posix() for p in kept.rglob("*")}
    assert not names & {"notes.bin", "rgb/extra.png", "a", "a/b", "a/b/c"}, names
    assert {"scan.json", "poses.txt", "upload.json"} <= names
    assert len(read_native(kept)) == len(read_native(tiny_scan_dir))
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}) as http:
        assert http.delete(f"/v1/scans/{r.json()['scan_id']}").status_code == 204


def _r3d_with(path: Path, src: Path, replace: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            zout.writestr(info.filename, replace.get(info.filename, zin.read(info)))
    return path


@pytest.fixture(scope="module")
def r3d(tiny_scan_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("r3d") / "phone.r3d"
    return write_record3d(read_native(tiny_scan_dir), out)


def test_r3d_metadata_inflating_past_its_cap_is_refused(
    server: tuple[str, Path], r3d: Path, tmp_path: Path
) -> None:
    """``metadata`` of 40 MiB (valid JSON, 40 KB deflated): capped by its declared size, on
    the HTTP path and in the reader the CLI uses."""
    url, store = server
    meta = json.loads(zipfile.ZipFile(r3d).read("metadata"))
    padded = json.dumps({**meta, "pad": " " * (40 * 1024 * 1024)}).encode()
    assert len(padded) > MAX_METADATA_BYTES
    bomb = _r3d_with(tmp_path / "bomb.r3d", r3d, {"metadata": padded})
    assert bomb.stat().st_size < 2 * 1024 * 1024
    doc = _refused(_post(url, bomb.read_bytes()), store, "invalid-scan")
    assert "metadata" in doc["detail"] and "more than" in doc["detail"]
    with pytest.raises(ScanFormatError, match=r"metadata declares .* more than"):
        read_record3d(bomb)


def test_r3d_depth_inflating_past_its_frame_is_refused(
    server: tuple[str, Path], r3d: Path, tmp_path: Path
) -> None:
    """A depth member whose LZFSE stream decodes to 64 MiB (40 KB of it): decoded into a
    buffer of the frame's size, so it stops there (the decoder does not hold a block to the
    raw size it declares)."""
    import lzfse

    url, store = server
    bomb = _r3d_with(
        tmp_path / "depth.r3d", r3d, {"rgbd/0.depth": lzfse.compress(b"\0" * (64 << 20))}
    )
    doc = _refused(_post(url, bomb.read_bytes()), store, "invalid-scan")
    assert "decompresses to more than" in doc["detail"], doc
    scan = read_record3d(bomb)
    with pytest.raises(ScanFormatError, match="decompresses to more than"):
        scan[0]


def test_the_store_quota_refuses_an_upload_with_507(tiny_scan_dir: Path, tmp_path: Path) -> None:
    first = UploadStore(tmp_path / "probe", UploadLimits(1 << 30, 1 << 30, 1000))
    body = _scan_tar_gz(tiny_scan_dir, {})
    work = first.incoming()
    (work / "upload").write_bytes(body)
    size = first.accept(work, work / "upload", len(body), None)["size_bytes"]
    # room for one scan, not two
    store = UploadStore(tmp_path / "store", UploadLimits(1 << 30, 1 << 30, 1000, 20.0, size + 1))
    for attempt in range(2):
        work = store.incoming()
        (work / "upload").write_bytes(body)
        if attempt == 0:
            store.accept(work, work / "upload", len(body), None)
            continue
        with pytest.raises(QuotaError) as err:
            store.accept(work, work / "upload", len(body), None)
        assert err.value.status == 507
    assert len(store.list()) == 1


def test_problem_details_are_short() -> None:
    """Whatever an exception says, a problem's detail is at most MAX_DETAIL characters."""
    huge = "x" * 1_000_000
    assert len(problem(422, huge).detail or "") == MAX_DETAIL
    assert len(problem_for(UploadError(huge)).detail or "") == MAX_DETAIL
    assert problem(422, "short").detail == "short"


def test_problem_details_name_no_store_path(tmp_path: Path) -> None:
    from topofield_service.problems import hide_paths

    hide_paths(store=tmp_path / "store")
    doc = problem(422, f"{tmp_path / 'store'}/.scans/.incoming-1/upload: bad")
    assert doc.detail == "<store>/.scans/.incoming-1/upload: bad"


def _pax_record(key: str, value: str) -> bytes:
    """``"<length> <key>=<value>\\n"``, the length counting itself (POSIX pax)."""
    tail = f" {key}={value}\n"
    n = len(tail) + 1
    while len(str(n)) + len(tail) != n:
        n = len(str(n)) + len(tail)
    return f"{n}{tail}".encode()


def _walk(data: bytes, max_members: int = 100, max_unpacked: int = 1 << 20) -> None:
    from topofield_service.uploads import walk_tar

    walk_tar(io.BytesIO(data), max_members, max_unpacked)


def test_the_header_walk_follows_pax_sizes_and_refuses_what_tarfile_would_misread() -> None:
    """A pax ``size`` record is the next member's real size (POSIX pax): a member whose ustar
    header says 0 bytes but whose pax record says 1 GiB counts as 1 GiB; a global header may
    not set a size; a directory with data and a sparse file are refused."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.PAX_FORMAT) as tf:
        info = tarfile.TarInfo("tiny/a")
        info.size, info.pax_headers = 3, {"comment": "x" * 200}
        tf.addfile(info, io.BytesIO(b"abc"))
    _walk(buf.getvalue())  # a pax header that sets no size: the walk follows it

    def pax(records: dict[str, str], kind: bytes = tarfile.XHDTYPE) -> bytes:
        body = b"".join(_pax_record(k, v) for k, v in records.items())
        head = _meta_header(kind, len(body))
        return head + body + b"\0" * (-len(body) % 512)

    member = tarfile.TarInfo("tiny/b").tobuf(format=tarfile.USTAR_FORMAT)  # says 0 bytes
    with pytest.raises(UploadError) as err:
        _walk(pax({"size": str(1 << 30)}) + member + b"\0" * 1024)
    assert err.value.slug == "unpacked-too-large"
    with pytest.raises(UploadError) as err:
        _walk(pax({"size": "7"}, tarfile.XGLTYPE) + member + b"\0" * 1024)
    assert err.value.slug == "corrupt-archive"
    with pytest.raises(UploadError) as err:
        _walk(pax({"GNU.sparse.size": "9"}) + member + b"\0" * 1024)
    assert err.value.slug == "unsafe-archive"
    folder = tarfile.TarInfo("tiny/dir")
    folder.type, folder.size = tarfile.DIRTYPE, 512
    with pytest.raises(UploadError) as err:
        _walk(folder.tobuf(format=tarfile.GNU_FORMAT) + b"\0" * 1536)
    assert err.value.slug == "corrupt-archive"
    bad = bytearray(member)
    bad[0:1] = b"X"  # the checksum no longer matches
    with pytest.raises(UploadError) as err:
        _walk(bytes(bad) + b"\0" * 1024)
    assert err.value.slug == "corrupt-archive"
