"""``python -m benchmarks gpu``: the device check runs end to end (here on the CPU, at its small
size), reports every step, and says clearly when there is no CUDA device."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]


def _bench(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "benchmarks", "gpu", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_gpu_check_runs_its_steps_on_the_cpu(tmp_path: Path) -> None:
    out = tmp_path / "gpu.json"
    p = _bench("--device", "cpu", "--quick", "--skip-build", "--out", str(out))
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    doc = json.loads(out.read_text())
    by_step = {r["step"]: r for r in doc["steps"]}
    assert set(by_step) == {
        "environment",
        "training step",
        "tcnn training step",
        "throughput cpu preset",
        "throughput paper preset",
    }
    assert by_step["environment"]["device"] == "cpu"
    train = by_step["training step"]
    assert train["ok"] and train["loss_last"] < train["loss_first"]
    assert train["max_abs_diff_vs_cpu"] == 0.0  # the same model on the same device
    assert by_step["tcnn training step"]["ok"] is None  # skipped: needs CUDA
    assert "CUDA" in by_step["tcnn training step"]["skipped"]
    for name in ("throughput cpu preset", "throughput paper preset"):
        assert by_step[name]["ok"] and by_step[name]["samples_per_s"] > 0
    assert "| step | result |" in p.stdout


def test_gpu_check_without_cuda_says_so() -> None:
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is here: the default device is CUDA")
    p = _bench()
    assert p.returncode == 2
    assert "no CUDA device" in p.stdout and "--device cpu" in p.stdout
