"""The service freezes its libraries out of the collector's full passes (``freeze_heap``):
once per process, before it serves; what is made later (scenes, their cycles) is still
collected. Run in fresh processes: the freeze is process-wide."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import httpx

from tests.service.live import free_port, wait_process_ready
from topofield_service.heap import LIBRARIES

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(str(REPO / p) for p in ("", "service"))}


def test_the_libraries_freeze_once_and_later_cycles_are_still_collected() -> None:
    code = textwrap.dedent(
        """
        import gc, json, sys, weakref
        import numpy as np
        from topofield_service.heap import freeze_libraries, frozen
        assert frozen() is None
        first = freeze_libraries()
        again = freeze_libraries()
        tracked = len(gc.get_objects())  # what a full collection still walks

        class Node:
            pass

        a, b = Node(), Node()
        a.other, b.other = b, a  # a cycle, as a dropped scene's field modules are
        a.data = np.ones(1 << 20)
        alive = weakref.ref(a)
        del a, b
        gc.collect()
        print(json.dumps({
            "first": first, "again": again, "tracked": tracked,
            "cycle_freed": alive() is None,
            "imported": [m for m in sys.argv[1:] if m in sys.modules],
        }))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code, *LIBRARIES],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["imported"] == list(LIBRARIES)
    # torch and sentence-transformers alone are ~500k objects; a second call freezes nothing
    assert got["first"] > 200_000 and got["again"] == got["first"]
    assert got["tracked"] < got["first"] // 10
    assert got["cycle_freed"]


def _serve_log(tmp_path: Path, name: str, extra_env: dict[str, str]) -> str:
    """Start ``topofield serve`` on an empty store at ``--log-level info`` until ready; its
    stderr."""

    port = free_port()
    store = tmp_path / name
    cmd = [sys.executable, "-m", "topofield.cli", "serve", "--store", str(store)]
    cmd += ["--port", str(port), "--log-level", "info"]
    env = {**ENV, "TOPOFIELD_PRELOAD_SCENES": "", **extra_env}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    base = f"http://127.0.0.1:{port}"

    def alive() -> None:
        assert proc.poll() is None, proc.communicate()

    try:
        wait_process_ready(base, alive, timeout=240)
        assert httpx.get(f"{base}/v1/scenes", timeout=30).status_code == 200
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=60)
    return err.decode()


def test_the_service_freezes_before_it_serves_unless_told_not_to(tmp_path: Path) -> None:
    on = _serve_log(tmp_path, "on", {})
    assert "long-lived objects out of the collector's full passes" in on, on[-3000:]
    # the freeze comes before the service says it is ready
    assert on.index("out of the collector's full passes") < on.index("TopoField service ready")
    off = _serve_log(tmp_path, "off", {"TOPOFIELD_FREEZE_HEAP": "false"})
    assert "TopoField service ready" in off and "collector's full passes" not in off
