"""Corrupt bags are one clear error (issue 24, item 9): a ROS 1 bag whose chunk bytes break a
record (the index intact) and an MCAP bag whose chunk fails its CRC, through the library, the
CLI (one line, exit 2) and ``POST /v1/scans`` (a 422 problem), with nothing left behind.

The bags are real, written by ``write_scan_bag`` and corrupted here. rosbags' MCAP writer
leaves the chunk CRC at 0 ("not computed", MCAP spec: Chunk record), as a ``ros2 bag record``
with the default mcap writer does not; :func:`add_chunk_crcs` fills it in as that writer
would, so the check has something to verify.
"""

from __future__ import annotations

import shutil
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.service.live import serving_store
from topofield.cli import main
from topofield.errors import ScanFormatError
from topofield.scan.formats import read_native
from topofield.scan.formats.rosbag import import_rosbag
from topofield.scan.synthetic.rosbag import write_scan_bag

MCAP_MAGIC = b"\x89MCAP0\r\n"
CHUNK = 0x06
FOOTER = 0x02
ROS1_MAGIC = b"#ROSBAG V2.0\n"
ROS1_CHUNK = b"\x05"
ROS1_MESSAGE = b"\x02"


# --- MCAP (https://mcap.dev/spec: records are opcode u8, length u64, content) ----------------


def mcap_chunks(data: bytes) -> Iterator[tuple[int, int]]:
    """(offset of the content, length) of each Chunk record in the data section."""
    assert data.startswith(MCAP_MAGIC)
    pos = len(MCAP_MAGIC)
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if op == CHUNK:
            yield pos + 9, length
        if op == FOOTER:
            return
        pos += 9 + length


def chunk_records(data: bytes | bytearray, content: int) -> tuple[int, int]:
    """Offset and length of a Chunk's ``records`` (uncompressed chunks only). Chunk content:
    message_start_time u64, message_end_time u64, uncompressed_size u64, uncompressed_crc u32,
    compression string (u32 length + bytes), records (u64 length + bytes)."""
    (clen,) = struct.unpack_from("<I", data, content + 28)
    assert clen == 0, "the test bags are written without compression"
    (rlen,) = struct.unpack_from("<Q", data, content + 32)
    return content + 40, rlen


def add_chunk_crcs(path: Path) -> int:
    """Write each chunk's ``uncompressed_crc`` (CRC-32 of its uncompressed records); returns
    the number of chunks."""
    data = bytearray(path.read_bytes())
    chunks = list(mcap_chunks(bytes(data)))
    for content, _ in chunks:
        start, length = chunk_records(data, content)
        struct.pack_into("<I", data, content + 24, zlib.crc32(data[start : start + length]))
    path.write_bytes(bytes(data))
    return len(chunks)


def corrupt_mcap(bag_dir: Path) -> None:
    """Overwrite 16 bytes in the middle of the first chunk's records (message data: the
    summary and the chunk index stay intact)."""
    path = next(bag_dir.glob("*.mcap"))
    data = bytearray(path.read_bytes())
    content, _ = next(mcap_chunks(bytes(data)))
    start, length = chunk_records(data, content)
    mid = start + length // 2
    data[mid : mid + 16] = b"\xff" * 16
    path.write_bytes(bytes(data))


# --- ROS 1 (http://wiki.ros.org/Bags/Format/2.0: header_len u32, header, data_len u32, data) ---


def ros1_records(
    data: bytes, start: int, end: int
) -> Iterator[tuple[int, int, dict[bytes, bytes]]]:
    """(offset, header length, header fields) of each record in ``data[start:end]``."""
    pos = start
    while pos < end:
        (hlen,) = struct.unpack_from("<I", data, pos)
        header = data[pos + 4 : pos + 4 + hlen]
        fields: dict[bytes, bytes] = {}
        q = 0
        while q < hlen:
            (flen,) = struct.unpack_from("<I", header, q)
            name, _, value = header[q + 4 : q + 4 + flen].partition(b"=")
            fields[name] = value
            q += 4 + flen
        (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
        yield pos, hlen, fields
        pos += 8 + hlen + dlen


def corrupt_ros1(path: Path, out: Path) -> Path:
    """A copy of the bag whose middle message record in the first chunk has a broken header
    length (what flipped bytes in a chunk do; the index records after the chunk stay)."""
    data = bytearray(path.read_bytes())
    top = list(ros1_records(bytes(data), len(ROS1_MAGIC), len(data)))
    pos, hlen, fields = next(r for r in top if r[2].get(b"op") == ROS1_CHUNK)
    assert fields[b"compression"] == b"none"
    (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
    start = pos + 8 + hlen
    messages = [
        r for r in ros1_records(bytes(data), start, start + dlen) if r[2].get(b"op") == ROS1_MESSAGE
    ]
    assert len(messages) > 4
    victim = messages[len(messages) // 2][0]
    data[victim : victim + 4] = struct.pack("<I", 0x7FFFFFFF)
    out.write_bytes(bytes(data))
    return out


@pytest.fixture(scope="module")
def bags(tiny_scan_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Intact and corrupt bags: ROS 1, MCAP with CRCs, MCAP with a failing CRC."""
    native = read_native(tiny_scan_dir)
    root = tmp_path_factory.mktemp("corrupt-bags")
    ros1 = write_scan_bag(native, root / "robot.bag", "ros1", "16UC1", "jpeg")
    mcap = write_scan_bag(native, root / "mcap", "mcap", "32FC1", "rgb8")
    assert add_chunk_crcs(next(mcap.glob("*.mcap"))) >= 1
    bad_mcap = root / "bad-mcap"
    shutil.copytree(mcap, bad_mcap)
    corrupt_mcap(bad_mcap)
    return {
        "ros1": ros1,
        "bad_ros1": corrupt_ros1(ros1, root / "bad.bag"),
        "mcap": mcap,
        "bad_mcap": bad_mcap,
    }


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_corrupt_bag_is_a_scan_format_error(
    bags: dict[str, Path], tmp_path: Path, kind: str
) -> None:
    # the intact bag imports (so the CRCs written above are right, and the reader reads them)
    assert import_rosbag(bags[kind], tmp_path / "good").frames > 0
    with pytest.raises(ScanFormatError, match="corrupt or truncated") as err:
        import_rosbag(bags[f"bad_{kind}"], tmp_path / "bad")
    if kind == "mcap":
        assert "checksum" in str(err.value).lower()
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("kind", ["bad_ros1", "bad_mcap"])
def test_cli_import_of_a_corrupt_bag_is_one_line_and_exit_2(
    bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    out = tmp_path / "scan"
    assert main(["scan", "import", str(bags[kind]), str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("topofield: error: ")
    assert "corrupt or truncated" in err[0] and "Traceback" not in err[0]
    assert not out.exists()


def test_http_upload_of_a_corrupt_bag_is_422(bags: dict[str, Path], tmp_path: Path) -> None:
    token = "corrupt-bag-token-1234"
    with serving_store(tmp_path, token) as url:
        auth = {"Authorization": f"Bearer {token}"}
        for name, body, ctype in (
            ("bad.bag", bags["bad_ros1"].read_bytes(), "application/octet-stream"),
            ("bad.mcap", next(bags["bad_mcap"].glob("*.mcap")).read_bytes(), None),
        ):
            headers = {**auth, "Content-Type": ctype or "application/octet-stream"}
            r = httpx.post(
                f"{url}/v1/scans", params={"filename": name}, content=body, headers=headers,
                timeout=60,
            )  # fmt: skip
            assert r.status_code == 422, (name, r.status_code, r.text[:300])
            assert r.headers["content-type"].startswith("application/problem+json")
            assert "corrupt or truncated" in r.json()["detail"]
        assert httpx.get(f"{url}/v1/scans", headers=auth).json()["scans"] == []
