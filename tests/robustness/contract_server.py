"""A service for a schemathesis CLI run against the contract (``st run``), as the fuzz tests
run it: the robustness settings and token, a built scene ``small``, and the single job worker
held busy so that every build or update a case queues stays queued (no training during the
run). Prints the base URL and the token, then serves until interrupted.

    python -m tests.robustness.contract_server /tmp/contract   # then, in another shell:
    st run openapi/openapi.json --url http://127.0.0.1:PORT \\
        -H "Authorization: Bearer robustness-token-7f3a9c0e51" --checks all --workers 1 ...
"""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path


def build_store(root: Path) -> Path:
    """The session fixtures' store (``tests/conftest.py``: scene ``small``), built once."""
    from tests.scenes import SMALL, build_small_store, write_scan

    store = root / "built"
    if (store / "small" / "manifest.json").is_file():
        return store
    return build_small_store(write_scan(root / "small-scan", SMALL), store)


def main(argv: list[str]) -> int:
    import shutil

    from tests.robustness.service import TOKEN, blocked_jobs, start_service

    root = Path(argv[0] if argv else "/tmp/topofield-contract").resolve()
    root.mkdir(parents=True, exist_ok=True)
    built = build_store(root)
    run = root / "run"
    shutil.rmtree(run, ignore_errors=True)
    run.mkdir()
    served = start_service(built, run, zenoh_enabled=False)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        with blocked_jobs(served):
            print(f"{served.base_url} {TOKEN}", flush=True)
            stop.wait()
    finally:
        served.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
