"""The robustness tests' own services: a real uvicorn server in a thread over a copy of the
session's scene store, with an API token configured and zenoh on a loopback endpoint
(multicast off); and ``topofield serve`` as a subprocess (for SIGKILL tests and the load
benchmark's way of running it)."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import threading
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tests.service.live import (
    Live,
    free_port,
    start_server,
    wait_process_ready,
    wait_ready,
    wait_until,
)
from topofield_service.app import create_app
from topofield_service.jobs import JobContext
from topofield_service.settings import Settings

__all__ = [
    "MAX_BODY_BYTES",
    "MAX_IMAGE_BYTES",
    "MAX_POINTS",
    "STATS",
    "TOKEN",
    "Served",
    "blocked_jobs",
    "fuzz_examples",
    "fuzz_settings",
    "serve_log",
    "serve_process",
    "start_service",
]

TOKEN = "robustness-token-7f3a9c0e51"
"""The API token of the robustness service (mutating routes need it)."""
MAX_POINTS = 5000
MAX_IMAGE_BYTES = 1_000_000
MAX_BODY_BYTES = 4_000_000

STATS: Counter[str] = Counter()
"""Cases run per kind (printed at the end of the run by conftest.py)."""

REPO = Path(__file__).resolve().parents[2]


def fuzz_examples(default: int = 50) -> int:
    """Examples per fuzzed operation: ``TOPOFIELD_FUZZ_EXAMPLES`` (``make fuzz``: 2000)."""
    return max(1, int(os.environ.get("TOPOFIELD_FUZZ_EXAMPLES", default)))


def fuzz_settings(examples: int) -> Any:
    """The fuzzers' hypothesis settings: ``examples`` cases, derandomised below 200 (the runs
    of ``make test`` repeat; ``make fuzz`` draws fresh ones), no deadline or database."""
    from hypothesis import HealthCheck, Phase, settings

    return settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=examples < 200,
        suppress_health_check=list(HealthCheck),
        phases=[Phase.explicit, Phase.generate, Phase.shrink],
        print_blob=True,
    )


@dataclass
class Served(Live):
    """A service running in this process (the live service's shape, plus a stop)."""

    log: list[str] = field(default_factory=list)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(60)


def start_service(scene_store: Path, root: Path, **overrides: Any) -> Served:
    """A service over a copy of ``scene_store`` in ``root``/store, scans allowed under
    ``root``/scans, with the robustness token and zenoh (unless overridden)."""
    store = root / "store"
    shutil.copytree(scene_store, store)
    (root / "scans").mkdir(exist_ok=True)
    port = free_port()
    kw: dict[str, Any] = {
        "store_path": store,
        "host": "127.0.0.1",
        "port": port,
        "scan_root": root / "scans",
        "api_token": TOKEN,
        "zenoh_enabled": True,
        "zenoh_listen": [f"tcp/127.0.0.1:{free_port()}"],
        "zenoh_multicast": False,
        "max_points_per_request": MAX_POINTS,
        "max_image_bytes": MAX_IMAGE_BYTES,
        "max_body_bytes": MAX_BODY_BYTES,
        "job_workers": 1,
        # event streams end soon: the fuzzers and the access checks read them to the end
        "events_max_seconds": 0.5,
    }
    kw.update(overrides)
    settings = Settings(**kw)
    app = create_app(settings)
    server, thread = start_server(app, port)
    wait_ready(f"http://127.0.0.1:{port}")  # the store's scenes preloaded
    return Served(root, settings, app, server, thread)


@contextlib.contextmanager
def blocked_jobs(served: Served) -> Iterator[list[str]]:
    """Keep the (single) job worker busy with a job that waits, so every job a test submits
    stays queued; on exit cancel the queued ones, then release the worker. Yields the list a
    test appends the ids of its jobs to (they are checked to end cancelled)."""
    state = served.state
    release = threading.Event()

    def wait(ctx: JobContext) -> dict[str, Any]:
        while not release.wait(0.05):
            ctx.check()
        return {}

    blocker = state.jobs.submit("build", "zz-blocker", wait)
    wait_until(lambda: state.jobs.get(blocker.id).state == "running", 10)
    ids: list[str] = []
    try:
        yield ids
    finally:
        for job in state.jobs.list(state="queued"):
            state.jobs.cancel(job.id)
        release.set()
        wait_until(lambda: not state.jobs.get(blocker.id).active, 30)
    for job_id in ids:
        job = state.jobs.get(job_id)
        assert job is not None and job.state == "cancelled", job


def serve_log(store: Path, port: int) -> Path:
    """Where :func:`serve_process` writes the process's output."""
    return store.parent / f"serve-{port}.log"


def serve_process(
    store: Path,
    port: int,
    *extra: str,
    env: dict[str, str] | None = None,
    log_level: str = "info",
) -> subprocess.Popen[bytes]:
    """``topofield serve`` on 127.0.0.1:``port`` over ``store``, ready (its output goes to
    :func:`serve_log`)."""
    log = open(serve_log(store, port), "ab")  # noqa: SIM115 (the process holds it)
    cmd = [sys.executable, "-m", "topofield.cli", "serve", "--store", str(store)]
    cmd += ["--port", str(port), "--log-level", log_level, *extra]
    full_env = {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "HF_HUB_OFFLINE": "1",
        "TRANSFORMERS_OFFLINE": "1",
        "TOPOFIELD_ZENOH_MULTICAST": "false",
        **(env or {}),
    }
    proc = subprocess.Popen(cmd, env=full_env, stdout=log, stderr=subprocess.STDOUT)
    log.close()

    def alive() -> None:
        if proc.poll() is not None:
            text = serve_log(store, port).read_text(errors="replace")
            raise AssertionError(f"topofield serve exited ({proc.returncode}):\n{text[-3000:]}")

    wait_process_ready(f"http://127.0.0.1:{port}", alive)
    return proc
