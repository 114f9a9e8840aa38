"""Small shared helpers for benchmarks: timing, markdown tables, and a service process."""

from __future__ import annotations

import resource
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np


def time_calls(fn: Callable[[], object], repeat: int = 20, warmup: int = 2) -> np.ndarray:
    """Wall-clock seconds of ``repeat`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    out = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out


def pct(samples: np.ndarray, q: float) -> float:
    return float(np.percentile(samples, q))


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A markdown table."""

    def fmt(v: object) -> str:
        if isinstance(v, float):
            return f"{v:.4g}" if abs(v) < 1e4 else f"{v:,.0f}"
        return str(v)

    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


# --- a service process for the service and load benchmarks -------------------------------------
def free_port() -> int:
    """A free TCP port on the loopback interface."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def process_rss_mib(pid: int) -> tuple[float, float]:
    """(current, peak) resident set size of a process, MiB (Linux /proc)."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        k, _, v = line.partition(":")
        fields[k] = v.strip()
    return int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024


def demo_or_small_scene(store, scene_id: str, work):
    """(store, scene id, note): ``scene_id`` from ``store`` when it is there (the demo scene),
    else a small synthetic scene built now under ``work`` (4 rooms, 40 frames at 128x96,
    15 s of training) — the note says which."""
    from topofield.store import SceneStore

    store, work = Path(store), Path(work)
    if (store / scene_id / "manifest.json").is_file():  # (SceneStore() would create the folder)
        SceneStore(store).open(scene_id)
        return store, scene_id, f"scene {scene_id!r} from {store}"
    from topofield.pipeline import BuildConfig, build_scene
    from topofield.scan.formats import open_scan
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    cfg = SyntheticConfig(seed=3, rooms=4, frames=40, width=128, height=96)
    print(
        f"(no scene {scene_id!r} in {store}: building a small synthetic one — {cfg.rooms} rooms, "
        f"{cfg.frames} frames at {cfg.width}x{cfg.height}, 15 s of training)",
        flush=True,
    )
    scan = write_synthetic_scan(work / "scans" / "small", cfg)
    config = BuildConfig(evaluate=False).with_max_seconds(15.0)
    build_scene(open_scan(scan), "small", SceneStore(work / "built"), config)
    return work / "built", "small", "a small synthetic scene built for this run (no demo scene)"


def start_service(store, env: dict[str, str], args: Sequence[str] = (), timeout: float = 180):
    """``topofield serve`` on a free loopback port as a subprocess; returns (process, base URL)
    once /readyz answers 200. ``env`` adds TOPOFIELD_* settings; ``args`` extra CLI flags."""
    import os
    import sys

    import httpx

    port = free_port()
    full_env = {**os.environ, "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1", **env}
    cmd = [sys.executable, "-m", "topofield.cli", "serve", "--store", str(store)]
    cmd += ["--host", "127.0.0.1", "--port", str(port), "--log-level", "warning", *args]
    proc = subprocess.Popen(cmd, env=full_env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            err = proc.stderr.read().decode() if proc.stderr else ""
            raise RuntimeError(f"the service exited: {err[-2000:]}")
        try:
            if httpx.get(f"{base}/readyz", timeout=2).status_code == 200:
                return proc, base
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    proc.kill()
    raise RuntimeError(f"the service did not become ready in {timeout:.0f} s")


def stop_process(proc, timeout: float = 20) -> None:  # type: ignore[no-untyped-def]
    """Terminate a started service; kill it when it has not exited after ``timeout`` s."""
    import subprocess

    proc.terminate()
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
