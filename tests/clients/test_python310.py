"""The clients on Python 3.10, the interpreter of ROS 2 Humble robots: topofield-client
declares ``requires-python >= 3.10``, so its modules import there and its clients answer the
live service as they do here. ``make py310`` makes the venv (``build/py310``: pyenv's 3.10 and
``pip install ./clients[zenoh]`` only, no torch or core); `.ci/run` runs it where pyenv has
3.10. Without that venv the test skips with one line."""

from __future__ import annotations

import json
import subprocess
import tomllib
from pathlib import Path

import pytest

from tests.service.live import Live, find_plannable

REPO = Path(__file__).resolve().parents[2]
PY310 = REPO / "build" / "py310" / "bin" / "python"
SCRIPT = Path(__file__).with_name("py310_script.py")


def test_the_client_distribution_admits_python_310() -> None:
    project = tomllib.loads((REPO / "clients" / "pyproject.toml").read_text())
    assert project["project"]["requires-python"] == ">=3.10"
    assert project["tool"]["ruff"]["target-version"] == "py310"


@pytest.mark.skipif(not PY310.exists(), reason="no Python 3.10 client venv: run `make py310`")
def test_clients_answer_on_python_310(live: Live) -> None:
    from topofield_client import TopoFieldClient

    start, goal, _ = find_plannable(live.state.registry.get("small"))
    args = [live.base_url, live.zenoh_endpoint, json.dumps(start), str(goal)]
    p = subprocess.run(
        [str(PY310), str(SCRIPT), *args], capture_output=True, text=True, timeout=240, cwd="/"
    )
    assert p.returncode == 0, p.stderr[-3000:]
    got = json.loads(p.stdout.strip().splitlines()[-1])
    assert got["version"] == [3, 10]
    assert not [m for m in got["modules"] if m.split(".")[0] != "topofield_client"]
    with TopoFieldClient(live.base_url, timeout=60) as c:
        here = c.regions("small", [start]).index
        waypoints = len(c.plan("small", start, goal).waypoints)
    assert got["http"] == got["async"] == got["zenoh"] == here
    assert got["localized"] >= 1 and got["plan_waypoints"] == waypoints
