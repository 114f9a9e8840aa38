"""``python -m benchmarks live``'s own parts (issue 26): the scan size each synthetic preset is
rendered at, the first room's row after the room matching, the text queries' spread and the
differences it lists. (The benchmark itself is run by hand: it times a service.)"""

from __future__ import annotations

import pytest

from benchmarks.bench_live import (
    BENCH_SIZE,
    TEXT_GAP_M,
    _args,
    _first_room,
    _text_differences,
    _text_spread,
    pooled_row,
    run_size,
)
from topofield.scan.regions import Region, RegionLayout
from topofield.scan.synthetic import SyntheticConfig
from topofield.scan.synthetic.config import PRESETS


def test_each_preset_keeps_its_own_camera_size_unless_one_is_given() -> None:
    assert run_size("default", None) == BENCH_SIZE
    assert run_size("hard", None) == BENCH_SIZE
    assert run_size("hard-robot", None) == (256, 192)
    assert run_size("hard-handheld", None) == (240, 180)
    assert run_size("hard-robot", (160, 120)) == (160, 120)
    for name in PRESETS:  # what the benchmark renders is the preset's camera at that size
        w, h = run_size(name, None)
        cfg = SyntheticConfig.preset(name, width=w, height=h)
        assert (cfg.width, cfg.height) == (w, h)
        assert cfg.hfov_deg == SyntheticConfig.preset(name).hfov_deg


def test_arguments_take_presets_and_a_kept_work_folder() -> None:
    a = _args(["--presets", "default,hard", "--work", "/tmp/x", "--drawn", "--seeds", "1"])
    assert a["--presets"] == "default,hard" and a["--work"] == "/tmp/x" and a["--seeds"] == "1"
    assert "--drawn" in a


def _truth() -> RegionLayout:
    return RegionLayout(
        [
            Region(0, "hallway", [(0, 0), (2, 0), (2, 4), (0, 4)]),
            Region(1, "kitchen", [(2, 0), (5, 0), (5, 4), (2, 4)]),
        ]
    )


def test_the_first_room_is_looked_up_by_its_matched_name() -> None:
    # the proposer named the true hallway "bathroom": the evaluation's rows are by that name
    ev = {
        "layout": {
            "pairs": [
                {"true": 0, "proposed": 3, "iou": 0.93, "proposed_label": "bathroom"},
                {"true": 1, "proposed": 1, "iou": 0.97, "proposed_label": "kitchen"},
            ]
        },
        "per_region": {"bathroom": {"accuracy": 0.955}, "hallway": {"accuracy": 0.1}},
    }
    assert _first_room(ev, _truth(), 0) == (0.955, 0.93)
    # drawn rooms (no matching): the true name, no IoU
    drawn = {"layout": {}, "per_region": {"hallway": {"accuracy": 0.99}}}
    assert _first_room(drawn, _truth(), 0) == (0.99, None)
    assert _first_room(drawn, _truth(), None) == (None, None)
    assert _first_room({"layout": {}, "per_region": {}}, _truth(), 1) == (None, None)


def _rows(*dists: float) -> list[dict[str, object]]:
    return [
        {"text": f"q{i}", "distance_m": d, "predicted_region": "hallway"}
        for i, d in enumerate(dists)
    ]


def test_the_text_spread_counts_the_misses_apart_from_the_median() -> None:
    spread = _text_spread(_rows(0.01, 0.012, 3.9, 0.011))
    assert spread == {"text m median": pytest.approx(0.0115), "text misses": "1/4"}
    assert _text_spread([]) == {"text m median": None, "text misses": None}


def test_only_the_queries_that_differ_are_listed() -> None:
    live = {"text_results": _rows(0.01, 1.5, 0.02)}
    batch = {"text_results": _rows(0.01, 0.01, 0.02 + TEXT_GAP_M / 2)}
    rows = _text_differences("default", 7, live, batch)
    assert rows == [["default", 7, "q1", 1.5, "hallway", 0.01, "hallway"]]


def test_the_pooled_row_counts_every_query_and_averages_the_runs() -> None:
    """Text over every query of every run (a run of 3 queries and one of 1 weigh 3:1), image and
    the first room over the runs, the runs at >= 0.97 counted; a missing figure is skipped."""

    def q(d: float, hit: bool) -> dict[str, object]:
        return {"distance_m": d, "correct_region": hit}

    runs = [
        {
            "text_results": [q(0.01, True), q(0.02, True), q(3.0, False)],
            "image m": 0.2,
            "image room acc": 0.9,
            "first room acc": 0.98,
        },
        {
            "text_results": [q(0.01, True)],
            "image m": 0.4,
            "image room acc": float("nan"),
            "first room acc": 0.95,
        },
    ]
    row = pooled_row("live", runs)
    assert row[:3] == ["live", 2, 4]
    assert row[3] == 0.75 and row[4] == pytest.approx((0.04 + 3.0) / 4, abs=1e-4)
    assert row[5] == "1/4" and row[6] == pytest.approx(0.3) and row[7] == 0.9
    assert row[8] == "0.9650 / 0.9500" and row[9] == "1/2"
