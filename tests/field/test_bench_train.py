"""The training benchmark's measurement runs (tiny sizes), so it does not rot."""

from __future__ import annotations

import pytest

from benchmarks.bench_train import VARIANTS, measure


@pytest.mark.parametrize("variant", [VARIANTS[0], VARIANTS[-2]], ids=lambda v: v[0])
def test_measure_runs(variant: tuple[str, dict[str, object]]) -> None:
    _, options = variant
    spec = dict(
        preset="cpu", batch=256, options=options, steps=2, warmup=1, points=5000, threads=None
    )
    res = measure(spec)
    assert res["samples_s"] > 0 and res["step_ms"] <= res["median_ms"] + 1e-9
    assert res["rss_mb"] > 0 and res["params_m"] > 1
