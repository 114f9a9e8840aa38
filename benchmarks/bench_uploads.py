"""Upload bombs against a real ``topofield serve`` (subprocess, default limits): for each, the
status, the reply's size and the server's peak RSS growth while it handled it; and the
Record3D bombs through the CLI (``topofield scan import``), with its peak RSS.

``python -m benchmarks uploads [--gib N]``: ``N`` GiB of zeros behind each header / member
(default 1, the size of issue 24's bombs; each is about 1 MB compressed). The table is what
the issue asks to show: every bomb refused with a reply under 64 KB and an RSS growth under
200 MB.
"""

from __future__ import annotations

import argparse
import gzip
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

from benchmarks.common import process_rss_mib, start_service, stop_process, table

TOKEN = "bench-uploads-token-5e8c1a"
_MIB = 1024 * 1024


# --- payloads ------------------------------------------------------------------------------------
def _zeros_gz(out: Path, head: bytes, zeros: int, tail: bytes = b"") -> Path:
    """gzip of ``head`` + ``zeros`` zero bytes + ``tail``, compressed as it goes."""
    gz = zlib.compressobj(6, zlib.DEFLATED, 31)
    chunk = b"\0" * _MIB
    with open(out, "wb") as f:
        f.write(gz.compress(head))
        for start in range(0, zeros, _MIB):
            f.write(gz.compress(chunk[: min(_MIB, zeros - start)]))
        f.write(gz.compress(tail))
        f.write(gz.flush())
    return out


def _header(name: str, kind: bytes, size: int) -> bytes:
    info = tarfile.TarInfo(name)
    info.type, info.size = kind, size
    return info.tobuf(format=tarfile.GNU_FORMAT)


def _scan_tar(scan: Path) -> bytes:
    """A tar of the native scan ``scan`` without its end-of-archive blocks."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tf:
        tf.add(scan, arcname="scan")
        end = tf.offset
    return buf.getvalue()[:end]


def _many_members(out: Path, n: int) -> Path:
    with tarfile.open(out, "w:gz", compresslevel=6) as tf:
        for i in range(n):
            tf.addfile(tarfile.TarInfo(f"scan/f{i}"))
    return out


def _r3d(out: Path, metadata: bytes | Callable[[zipfile.ZipFile], None], depth: bytes) -> Path:
    """A one-frame ``.r3d``: ``metadata`` (bytes, or a function writing the member) and the
    LZFSE ``depth`` of frame 0, with a 64x48 colour JPEG."""
    from PIL import Image

    jpg = io.BytesIO()
    Image.new("RGB", (64, 48), (120, 90, 60)).save(jpg, format="JPEG")
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
        if callable(metadata):
            metadata(zf)
        else:
            zf.writestr("metadata", metadata)
        zf.writestr("rgbd/0.jpg", jpg.getvalue())
        zf.writestr("rgbd/0.depth", depth)
    return out


def _meta(pad: int = 0) -> bytes:
    meta = {"w": 64, "h": 48, "dw": 64, "dh": 48, "K": [50, 0, 0, 0, 50, 0, 32, 24, 1]}
    meta["poses"] = [[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]
    text = json.dumps(meta)
    return text.encode() if not pad else text[:-1].encode()


def _huge_metadata(zeros: int) -> Callable[[zipfile.ZipFile], None]:
    def write(zf: zipfile.ZipFile) -> None:
        with zf.open("metadata", "w", force_zip64=True) as f:
            f.write(_meta(pad=1) + b', "pad": "')
            spaces = b" " * _MIB
            for start in range(0, zeros, _MIB):
                f.write(spaces[: min(_MIB, zeros - start)])
            f.write(b'"}')

    return write


def _lzfse_zeros(n: int) -> bytes:
    """An LZFSE stream that decodes to about ``n`` zero bytes: the blocks of 64 MiB of zeros
    repeated (a stream is blocks up to its ``bvx$`` end marker; compressing 1 GiB at once
    takes minutes)."""
    import lzfse

    unit = 64 * _MIB
    blocks = lzfse.compress(bytes(unit))
    assert blocks.endswith(b"bvx$")
    return blocks[:-4] * max(1, n // unit) + b"bvx$"


def make_bombs(work: Path, gib: float) -> dict[str, Path]:
    """name -> payload file."""
    import lzfse
    import numpy as np

    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    n = int(gib * 1024**3)
    scan = write_synthetic_scan(
        work / "tiny", SyntheticConfig(seed=1, rooms=4, frames=12, width=64, height=48)
    )
    plain = _scan_tar(scan)
    valid = work / "valid.tar.gz"
    valid.write_bytes(gzip.compress(plain + b"\0" * 1024, 6))
    depth = lzfse.compress(np.full(64 * 48, 2.0, "<f4").tobytes())
    bombs = {
        "valid scan (tar.gz)": valid,
        "valid .r3d": _r3d(work / "valid.r3d", _meta(), depth),
        "tar: GNU long-name header declaring the size": _zeros_gz(
            work / "longname.tar.gz", _header("././@LongLink", tarfile.GNUTYPE_LONGNAME, n), n
        ),
        "tar: pax header declaring the size": _zeros_gz(
            work / "pax.tar.gz", _header("pax", tarfile.XHDTYPE, n), n
        ),
        "tar: valid scan + junk member of zeros": _zeros_gz(
            work / "junk.tar.gz",
            plain + _header("scan/junk.bin", tarfile.REGTYPE, n),
            n,
            b"\0" * 1024,
        ),
        "tar: 200,001 empty members": _many_members(work / "members.tar.gz", 200_001),
        ".r3d: metadata inflating to the size": _r3d(
            work / "metadata.r3d", _huge_metadata(n), depth
        ),
        ".r3d: LZFSE depth decoding to the size": _r3d(
            work / "depth.r3d", _meta(), _lzfse_zeros(n)
        ),
    }
    return bombs


# --- measuring -----------------------------------------------------------------------------------
class PeakRss:
    """The peak RSS of process ``pid`` from now on, MiB: the kernel's high-water mark reset
    through ``/proc/<pid>/clear_refs`` (Linux), and sampled every 5 ms as well."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        try:
            Path(f"/proc/{pid}/clear_refs").write_text("5")
            self.reset = True
        except OSError:
            self.reset = False
        self.before = process_rss_mib(pid)[0]
        self.sampled = self.before
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        while not self._stop.wait(0.005):
            self.sampled = max(self.sampled, process_rss_mib(self.pid)[0])

    def growth(self) -> float:
        self._stop.set()
        self._thread.join()
        current, hwm = process_rss_mib(self.pid)
        peak = max(self.sampled, current, hwm if self.reset else 0.0)
        return peak - self.before


def _cli_import(path: Path, out: Path) -> tuple[int, float, str]:
    """``topofield scan import`` of ``path``: exit status, peak RSS (MiB) and its last line."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    cmd = [sys.executable, "-m", "topofield.cli", "scan", "import", str(path), str(out)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    assert proc.stdout is not None
    text = proc.stdout.read().decode(errors="replace")
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    last = (text.strip().splitlines() or [""])[-1]
    return proc.returncode, usage.ru_maxrss / 1024, last


def run(argv: list[str]) -> None:
    import httpx

    p = argparse.ArgumentParser(prog="python -m benchmarks uploads")
    p.add_argument("--gib", type=float, default=1.0, help="GiB behind each bomb (default 1)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-uploads-") as tmp:
        work = Path(tmp)
        t0 = time.perf_counter()
        bombs = make_bombs(work, args.gib)
        print(f"(payloads made in {time.perf_counter() - t0:.0f} s)", flush=True)
        store = work / "store"
        proc, base = start_service(store, {"TOPOFIELD_API_TOKEN": TOKEN})
        rows = []
        try:
            headers = {"Authorization": f"Bearer {TOKEN}"}
            with httpx.Client(base_url=base, headers=headers, timeout=600) as http:
                for name, path in bombs.items():
                    peak = PeakRss(proc.pid)
                    t1 = time.perf_counter()
                    with open(path, "rb") as body:
                        r = http.post("/v1/scans", content=body)
                    seconds = time.perf_counter() - t1
                    grown = peak.growth()
                    slug = (
                        r.json().get("type", "").rsplit(":", 1)[-1] if r.status_code >= 400 else ""
                    )
                    left = sum(
                        f.stat().st_size for f in (store / ".scans").rglob("*") if f.is_file()
                    )
                    rows.append(
                        [name, f"{path.stat().st_size / 1e6:.2f}", r.status_code, slug,
                         len(r.content), f"{grown:.0f}", f"{seconds:.1f}", left]
                    )  # fmt: skip
                    if r.status_code == 201:
                        http.delete(f"/v1/scans/{r.json()['scan_id']}")
        finally:
            stop_process(proc)
        print(f"Server: topofield serve, default upload limits, {args.gib:g} GiB per bomb\n")
        print(
            table(
                ["upload", "MB sent", "status", "problem", "reply bytes", "peak RSS growth MB",
                 "s", "bytes left in .scans"],
                rows,
            )
        )  # fmt: skip
        cli_rows = []
        for name in ("valid .r3d", ".r3d: metadata inflating to the size",
                     ".r3d: LZFSE depth decoding to the size"):  # fmt: skip
            code, rss, last = _cli_import(bombs[name], work / f"cli-{len(cli_rows)}")
            cli_rows.append([name, code, f"{rss:.0f}", last[:90]])
        print(
            "\nCLI: topofield scan import FILE OUT (its peak RSS; the valid one is the baseline)\n"
        )
        print(table(["file", "exit", "peak RSS MB", "last line"], cli_rows))
