"""Scans uploaded over HTTP (``POST /v1/scans``) to a real uvicorn server: a native scan, a
bag and a Record3D capture are accepted; hostile archives get a 4xx problem naming the problem
and leave nothing in the store; a large upload streams with bounded memory."""

from __future__ import annotations

import gzip
import io
import os
import resource
import tarfile
import threading
import zlib
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.scan.fixtures import write_record3d
from tests.service.live import serving_store
from topofield.scan.formats import read_native
from topofield.scan.synthetic.rosbag import write_scan_bag
from topofield_client import TopoFieldClient
from topofield_client.errors import TopoFieldAPIError
from topofield_client.models import SceneCreate
from topofield_service.uploads import SCANS_FOLDER

TOKEN = "upload-token-1234"
MAX_MEMBERS = 300
MAX_UNPACKED = 150 * 1024 * 1024
MAX_UPLOAD = 200 * 1024 * 1024


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    root = tmp_path_factory.mktemp("uploads")
    limits = {"max_unpacked_bytes": MAX_UNPACKED, "max_archive_members": MAX_MEMBERS}
    with serving_store(root, TOKEN, max_upload_bytes=MAX_UPLOAD, **limits) as url:
        yield url, root / "store"


@pytest.fixture(scope="module")
def client(server: tuple[str, Path]) -> Iterator[TopoFieldClient]:
    with TopoFieldClient(server[0], token=TOKEN, timeout=120) as c:
        yield c


def _tar(members: list[tuple[tarfile.TarInfo, bytes | None]], gz: bool = False) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz" if gz else "w") as tf:
        for info, data in members:
            tf.addfile(info, io.BytesIO(data) if data is not None else None)
    return buf.getvalue()


def _file(name: str, data: bytes) -> tuple[tarfile.TarInfo, bytes]:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    return info, data


def _special(name: str, kind: bytes, link: str = "") -> tuple[tarfile.TarInfo, None]:
    info = tarfile.TarInfo(name)
    info.type = kind
    info.linkname = link
    return info, None


def _scan_tar(scan_dir: Path, gz: bool = True) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz" if gz else "w") as tf:
        tf.add(scan_dir, arcname="tiny")
    return buf.getvalue()


def _left(store: Path) -> list[str]:
    return sorted(p.name for p in (store / SCANS_FOLDER).iterdir())


def test_uploads_of_each_kind_are_accepted(
    client: TopoFieldClient, server: tuple[str, Path], tiny_scan_dir: Path, tmp_path: Path
) -> None:
    url, store = server
    native = read_native(tiny_scan_dir)
    (tmp_path / "native.tar.gz").write_bytes(_scan_tar(tiny_scan_dir))
    bag = write_scan_bag(native, tmp_path / "robot.bag", "ros1", "16UC1", "jpeg")
    ros2 = write_scan_bag(native, tmp_path / "ros2", "sqlite3", "32FC1", "rgb8")
    r3d = write_record3d(native, tmp_path / "phone.r3d")
    seen: list[tuple[int, int]] = []
    got = {}
    for name, path in (
        ("native", tmp_path / "native.tar.gz"),
        ("rosbag1", bag),
        ("rosbag2", ros2),
        ("record3d", r3d),
    ):
        scan = client.upload_scan(path, progress=lambda s, t: seen.append((s, t)), chunk_size=65536)
        assert scan.source_format == name and scan.frames == len(native)
        assert scan.report is not None and scan.report["ok"]
        assert scan.report["reprojection_consistent_share"] > 0.6
        got[name] = scan
    assert seen and seen[-1][0] == seen[-1][1]  # the last callback: everything sent
    listed = {s.scan_id for s in client.list_scans()}
    assert listed == {s.scan_id for s in got.values()}
    assert client.get_scan(got["rosbag1"].scan_id).report is not None
    # POST /v1/scenes takes a scan id (unknown: 404; the build itself is the jobs tests' work)
    with pytest.raises(TopoFieldAPIError, match="no uploaded scan 'scan-nope'") as err:
        client.create_scene(SceneCreate(scene_id="up", scan_id="scan-nope"))
    assert err.value.status == 404
    # mutations need the token
    r = httpx.post(f"{url}/v1/scans", content=b"x")
    assert r.status_code == 401
    for s in got.values():
        client.delete_scan(s.scan_id)
    assert client.list_scans() == [] and _left(store) == []


def _hostile(tiny_scan_dir: Path, tmp_path: Path) -> dict[str, tuple[bytes, int, str]]:
    """name -> (body, status, problem slug or text in the detail)."""
    good = _scan_tar(tiny_scan_dir, gz=False)
    scan_json = (tiny_scan_dir / "scan.json").read_bytes()
    # a bomb: one member that says (and unpacks to) more than the limit, from a few hundred KB
    head, _ = _file("tiny/scan.json", scan_json)
    big = tarfile.TarInfo("tiny/zeros.bin")
    big.size = MAX_UNPACKED + 1024
    pad = b"\0" * (-len(scan_json) % 512)
    gz = zlib.compressobj(9, zlib.DEFLATED, 31)  # gzip container
    parts = [gz.compress(head.tobuf() + scan_json + pad + big.tobuf())]
    chunk = b"\0" * (1 << 20)
    for _ in range(big.size // len(chunk) + 2):
        parts.append(gz.compress(chunk))
    zeros = b"".join([*parts, gz.flush()])
    nobag = tmp_path / "noimage.bag"
    _tf_only_ros1_bag(nobag)
    return {
        "traversal": (_tar([_file("../evil.txt", b"x")]), 422, "unsafe-archive"),
        "absolute": (_tar([_file("/tmp/evil.txt", b"x")]), 422, "unsafe-archive"),
        "symlink": (
            _tar([_special("tiny/link", tarfile.SYMTYPE, "/etc/passwd")]),
            422,
            "unsafe-archive",
        ),
        "hardlink": (
            _tar([_file("a", b"x"), _special("tiny/b", tarfile.LNKTYPE, "/etc/passwd")]),
            422,
            "unsafe-archive",
        ),
        "device": (_tar([_special("tiny/dev", tarfile.CHRTYPE)]), 422, "unsafe-archive"),
        "tar_bomb": (zeros, 422, "unpacked-too-large"),
        "truncated_gzip": (
            gzip.compress(good)[: len(gzip.compress(good)) // 2],
            422,
            "corrupt-archive",
        ),
        "wrong_magic": (b"\x89PNG\r\n\x1a\n" + b"\0" * 600, 415, "unsupported-upload"),
        "empty": (b"", 422, "empty-upload"),
        "many_members": (
            _tar([_file(f"tiny/f{i}", b"") for i in range(MAX_MEMBERS + 5)]),
            422,
            "too-many-members",
        ),
        "bag_without_images": (nobag.read_bytes(), 422, "invalid-scan"),
        "r3d_bad_header": (b"PK\x03\x04" + b"\xff" * 200, 422, "invalid-scan"),
    }


def _tf_only_ros1_bag(path: Path) -> None:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer(path) as w:  # a valid bag whose only topic is odometry: no images
        w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)


def test_hostile_uploads_are_refused_and_leave_nothing(
    server: tuple[str, Path], tiny_scan_dir: Path, tmp_path: Path
) -> None:
    url, store = server
    cases = _hostile(tiny_scan_dir, tmp_path)
    assert len(cases) == 12
    auth = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/octet-stream"}
    with httpx.Client(base_url=url, timeout=120) as http:
        for name, (body, status, slug) in cases.items():
            r = http.post("/v1/scans", content=body, headers=auth)
            assert r.status_code == status, (name, r.status_code, r.text[:300])
            assert r.headers["content-type"].startswith("application/problem+json"), name
            doc = r.json()
            assert doc["type"].endswith(slug) or slug in doc["detail"], (name, doc)
            assert doc["detail"], name
            assert _left(store) == [], (name, _left(store))
    assert not (tmp_path.parent / "evil.txt").exists() and not Path("/tmp/evil.txt").exists()


def _rss_mb() -> float:
    with open(f"/proc/{os.getpid()}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def test_large_upload_streams_with_bounded_memory(
    client: TopoFieldClient, server: tuple[str, Path], tiny_scan_dir: Path, tmp_path: Path
) -> None:
    """A 100 MB upload (the scan plus an incompressible 100 MB extra file) raises the process's
    RSS (server and client are both in it) by less than 50 MB over an upload of the scan alone:
    streamed, never held whole."""
    path = tmp_path / "large.tar"
    with tarfile.open(path, "w") as tf:
        tf.add(tiny_scan_dir, arcname="tiny")
        info = tarfile.TarInfo("tiny/extra.bin")
        info.size = 100 * 1024 * 1024
        src_r, src_w = os.pipe()

        def feed() -> None:
            with os.fdopen(src_w, "wb") as w:
                for _ in range(100):
                    w.write(os.urandom(1024 * 1024))

        t = threading.Thread(target=feed)
        t.start()
        with os.fdopen(src_r, "rb") as r:
            tf.addfile(info, r)
        t.join()
    assert path.stat().st_size > 100 * 1024 * 1024
    # the same scan without the extra file first: what any upload costs once in this process
    # (the check's first imports and buffers: small_gicp, the image decoders) is paid before
    # the measurement, which then sees only what the 100 MB body itself costs
    warm = tmp_path / "warm.tar"
    with tarfile.open(warm, "w") as tf:
        tf.add(tiny_scan_dir, arcname="tiny")
    client.delete_scan(client.upload_scan(warm).scan_id)
    # the process is shared (under xdist a session's service and its job threads run beside
    # this test and may load a scene meanwhile: +51 MB seen once): the smaller growth of two
    # uploads counts; a body held whole would grow both by 100 MB
    growth = []
    for _ in range(2):
        before = _rss_mb()
        peak = [before]

        def sample(_sent: int, _total: int, peak: list[float] = peak) -> None:
            peak.append(_rss_mb())

        scan = client.upload_scan(path, progress=sample)
        peak.append(_rss_mb())
        assert scan.frames == 16 and scan.upload_bytes == path.stat().st_size
        client.delete_scan(scan.scan_id)
        growth.append(max(peak) - before)
        if growth[-1] < 50:
            break
    assert min(growth) < 50, (
        f"RSS grew by {min(growth):.0f} MB during a {scan.upload_bytes / 1e6:.0f} MB upload"
    )
    # over the limit: 413 before the body is read (a raw request that never sends its body)
    import socket

    port = int(server[0].rsplit(":", 1)[1])
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        sock.sendall(
            f"POST /v1/scans HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n"
            f"Content-Length: {MAX_UPLOAD + 1}\r\n\r\n".encode()
        )
        answer = sock.recv(4096).decode("latin-1")
    assert answer.startswith("HTTP/1.1 413"), answer[:200]
    assert _left(server[1]) == []
