"""Topometric map: build time per stage, planning latency, map size.

``python -m benchmarks topomap [--scan DIR] [--seed N] [--rooms N] [--frames N] [--width W]
[--height H] [--repeat N] [--noisy]``

Without ``--scan`` it writes the default synthetic apartment (6 rooms, 150 frames, 320x240)
to a temporary directory first. The region oracle is the ground-truth layout (``--noisy``:
:class:`~topofield.evaluation.topomap.NoisyOracle`), the detector the scan's annotations, the
validator the offline prior (its sentence encoder is loaded before timing).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import pct, peak_rss_mb, table

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def run(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks topomap", description=__doc__)
    ap.add_argument("--scan", type=Path, default=None, help="a native scan with ground truth")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rooms", type=int, default=6)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--repeat", type=int, default=3, help="map builds to time")
    ap.add_argument("--plans", type=int, default=60, help="planning queries to time")
    ap.add_argument("--noisy", action="store_true", help="noisy oracle instead of ground truth")
    args = ap.parse_args(argv)

    from scipy import ndimage

    from topofield.errors import PlanningError
    from topofield.evaluation.topomap import (
        MAP_METRICS,
        LayoutOracle,
        NoisyOracle,
        evaluate_topomap,
    )
    from topofield.perception import get_text_encoder
    from topofield.scan import GroundTruth, open_scan
    from topofield.topomap import MapConfig, Planner, PriorValidator, build_topomap

    with tempfile.TemporaryDirectory(prefix="bench-topomap-") as tmp:
        scan_dir = args.scan
        gen_s = 0.0
        if scan_dir is None:
            from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

            t0 = time.perf_counter()
            scan_dir = write_synthetic_scan(
                Path(tmp) / "apartment",
                SyntheticConfig(
                    seed=args.seed,
                    rooms=args.rooms,
                    frames=args.frames,
                    width=args.width,
                    height=args.height,
                ),
            )
            gen_s = time.perf_counter() - t0
        scan = open_scan(scan_dir)
        gt = GroundTruth.load(scan_dir)
        if gt.occupancy is None:
            raise SystemExit(f"{scan_dir} has no occupancy.png: the benchmark needs ground truth")
        oracle = (
            NoisyOracle(gt.regions, seed=1, confuse="across")
            if args.noisy
            else LayoutOracle(gt.regions)
        )
        encoder = get_text_encoder("sbert")
        validator = PriorValidator(encoder)
        validator.plausibility("sink", "kitchen")  # load the model before timing

        stages: dict[str, list[float]] = {}
        totals = []
        tm = None
        for _ in range(max(1, args.repeat)):
            t0 = time.perf_counter()
            tm = build_topomap(scan, oracle, gt.occupancy, validator=validator, config=MapConfig())
            totals.append(time.perf_counter() - t0)
            for k, v in tm.meta.build_seconds.items():
                stages.setdefault(k, []).append(v)
        assert tm is not None

        planner = Planner(tm, gt.occupancy, oracle, encoder)
        rng = np.random.default_rng(0)
        # starts: random cells of the largest piece of free space (not pockets behind furniture)
        pieces, n = ndimage.label(planner.free)
        main = np.argmax(np.bincount(pieces.ravel(), minlength=n + 1)[1:]) + 1
        cells = np.argwhere(pieces == main)
        cells = cells[rng.integers(0, len(cells), args.plans)]
        starts = planner.origin + (cells[:, ::-1] + 0.5) * planner.resolution
        goals = [v.id for v in tm.regions()] + [v.id for v in tm.objects()]
        texts = [
            f"{o.class_name} in the {tm.vertex(o.regions[0]).class_name}"
            for o in tm.objects()
            if o.regions
        ]
        by_id: list[float] = []
        by_text: list[float] = []
        failed: list[str] = []

        def timed(start: np.ndarray, goal: int | str, into: list[float]) -> None:
            t0 = time.perf_counter()
            try:
                planner.plan((*start, 1.0), goal)
            except PlanningError as exc:
                failed.append(f"{goal!r}: {exc.reason}")
            into.append(time.perf_counter() - t0)

        for k, s in enumerate(starts[: len(texts)]):  # warm-up: text embeddings get cached
            timed(s, texts[k % len(texts)], [])
        failed.clear()
        for k, s in enumerate(starts):
            timed(s, goals[k % len(goals)], by_id)
        for k, s in enumerate(starts):
            timed(s, texts[k % len(texts)], by_text)
        m = evaluate_topomap(tm, gt, planner, scan=scan)

    c = tm.counts()
    print(
        f"scene: {scan.name}, {len(scan)} frames {scan.intrinsics[0].width}x{scan.intrinsics[0].height}, "
        f"{len(gt.regions)} rooms; oracle {'noisy' if args.noisy else 'ground truth'}"
        + (f"; generated in {gen_s:.1f} s" if gen_s else "")
    )
    print()
    rows = [[k, 1000 * float(np.median(v)), 1000 * float(np.min(v))] for k, v in stages.items()]
    rows.append(["total", 1000 * float(np.median(totals)), 1000 * float(np.min(totals))])
    print(table(["build stage", "median ms", "min ms"], rows))
    print()
    lat = np.array(by_id), np.array(by_text)
    print(
        table(
            ["planning", "p50 ms", "p99 ms", "queries"],
            [
                [
                    "position -> vertex id",
                    1000 * pct(lat[0], 50),
                    1000 * pct(lat[0], 99),
                    len(lat[0]),
                ],
                ["position -> text", 1000 * pct(lat[1], 50), 1000 * pct(lat[1], 99), len(lat[1])],
            ],
        )
    )
    if failed:
        print(f"\n{len(failed)} planning queries failed: {', '.join(failed[:5])}")
    print()
    print(
        table(
            [
                "map",
                "regions",
                "objects",
                "entrances",
                "vertices",
                "edges",
                "JSON KiB",
                "peak RSS MiB",
            ],
            [
                [
                    tm.meta.scan,
                    c["region"],
                    c["object"],
                    c["entrance"],
                    c["vertices"],
                    c["edges"],
                    len(tm.to_json()) / 1024,
                    peak_rss_mb(),
                ]
            ],
        )
    )
    print()
    keys = [*MAP_METRICS, "plan_length_ratio_max"]
    print(table(["metric", "value"], [[k, float(m[k])] for k in keys]))
