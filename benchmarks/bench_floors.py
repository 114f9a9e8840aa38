"""Floors from geometry on synthetic buildings: storeys, points' storeys and stairs found.

``python -m benchmarks floors [--seeds 9801 9802] [--floors 2 3] [--frames N] [--preset P]
[--depth-noise K] [--pose-drift D]`` writes each
building (``rooms`` 5 per storey, 125 frames per storey unless ``--frames``) into a temporary
directory, finds its floors (:func:`topofield.floors.find_floors`) and prints one row per
building against its ground truth (:mod:`topofield.evaluation.floors`). Aims (issue 27):
storeys found 100 %, points' storey right >= 0.99, stairs found 100 %.

Then plans between rooms on different storeys (:mod:`benchmarks.floor_plans`; ``--plans N``
pairs per building, 0 = none; ``--plans-build PRESET`` plans on a scene built at that preset
instead of the map stage with the true region oracle): success, p50 / p99 ms. Aim: 100 %.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from benchmarks.common import peak_rss_mb, table
from topofield.evaluation.floors import evaluate_floors, surface_points
from topofield.floors import find_floors
from topofield.scan.formats import open_scan
from topofield.scan.ground_truth import GroundTruth, load_exact_poses
from topofield.scan.scan import Scan
from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan


def run(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks floors")
    parser.add_argument("--seeds", type=int, nargs="+", default=[9801, 9802])
    parser.add_argument("--floors", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--rooms", type=int, default=5, help="rooms per storey, hallway included")
    parser.add_argument("--frames", type=int, default=None, help="default 125 per storey")
    parser.add_argument(
        "--preset", default="default", help="synthetic preset (its camera; SyntheticConfig.preset)"
    )
    parser.add_argument("--depth-noise", type=float, default=0.0)
    parser.add_argument("--pose-drift", type=float, default=0.0)
    parser.add_argument(
        "--plans", type=int, default=60, help="room pairs planned per building (0: none)"
    )
    parser.add_argument(
        "--plans-build", default=None, help="plan on a scene built at this preset (e.g. cpu)"
    )
    args = parser.parse_args(argv)
    rows = []
    plan_rows: list[list[object]] = []
    totals = {"floors": 0, "matched": 0, "stairs": 0, "stairs_matched": 0}
    with tempfile.TemporaryDirectory(prefix="bench-floors-") as tmp:
        for floors in args.floors:
            for seed in args.seeds:
                frames = args.frames or 125 * floors
                cfg = SyntheticConfig.preset(
                    args.preset,
                    seed=seed,
                    floors=floors,
                    rooms=args.rooms,
                    frames=frames,
                    depth_noise=args.depth_noise,
                    pose_drift=args.pose_drift,
                )
                t0 = time.perf_counter()
                out = write_synthetic_scan(Path(tmp) / f"b{floors}-{seed}", cfg)
                t1 = time.perf_counter()
                scan = open_scan(out)
                layout = find_floors(scan)
                t2 = time.perf_counter()
                truth = GroundTruth.load(out).building
                assert truth is not None
                exact = load_exact_poses(out)  # the truth of a scan recorded with drift
                seen = surface_points(scan, stride=8)
                placed = None if exact is None else surface_points(scan, stride=8, poses=exact)
                ev = evaluate_floors(layout, truth, seen, true_points=placed)
                totals["floors"] += ev.floors
                totals["matched"] += ev.floors_matched
                totals["stairs"] += ev.stairs
                totals["stairs_matched"] += ev.stairs_matched
                worst = min(ev.points_right_per_floor.values())
                rows.append(
                    [
                        floors,
                        seed,
                        frames,
                        round(t1 - t0, 1),
                        round(t2 - t1, 2),
                        f"{ev.floors_matched}/{ev.floors} ({ev.floors_found} found)",
                        round(100 * ev.height_error, 2),
                        round(ev.points_right, 5),
                        round((1 - ev.points_right) * ev.points),
                        round(worst, 4),
                        ev.points,
                        ev.stair_points,
                        f"{ev.stairs_matched}/{ev.stairs} ({ev.stairs_found} found)",
                        " ".join(s.source for s in layout.stairs),
                    ]
                )
                if args.plans > 0:
                    plan_rows.append(
                        _plans(out, scan, floors, seed, args.plans, args.plans_build, Path(tmp))
                    )
    print(
        table(
            [
                "storeys",
                "seed",
                "frames",
                "synth s",
                "find s",
                "storeys matched",
                "height err cm",
                "points right",
                "points wrong",
                "worst storey",
                "points",
                "on stairs",
                "stairs matched",
                "stairs from",
            ],
            rows,
        )
    )
    if plan_rows:
        print()
        print(
            table(
                [
                    "storeys",
                    "seed",
                    "map",
                    "map s",
                    "pairs",
                    "plans ok",
                    "plan p50 ms",
                    "plan p99 ms",
                    "first failure",
                ],
                plan_rows,
            )
        )
    f_rate = totals["matched"] / max(1, totals["floors"])
    s_rate = totals["stairs_matched"] / max(1, totals["stairs"])
    print(
        f"\nstoreys found {100 * f_rate:.0f} %, stairs found {100 * s_rate:.0f} %; "
        f"peak RSS {peak_rss_mb():.0f} MiB"
    )


def _plans(
    out: Path,
    scan: Scan,
    floors: int,
    seed: int,
    sample: int,
    preset: str | None,
    tmp: Path,
) -> list[object]:
    """One row of the plans table for a building (:mod:`benchmarks.floor_plans`)."""
    from benchmarks.floor_plans import built_planner, floor_plans, oracle_planner

    gt = GroundTruth.load(out)
    t0 = time.perf_counter()
    if preset is None:
        planner, tm = oracle_planner(scan, gt)
        source = "map stage + true regions"
    else:
        planner, tm, _ = built_planner(out, preset, tmp)
        source = f"built ({preset})"
    seconds = time.perf_counter() - t0
    res = floor_plans(planner, tm, gt, sample, seed)
    return [
        floors,
        seed,
        source,
        round(seconds, 1),
        res.planned,
        f"{res.succeeded}/{res.planned} ({100 * res.succeeded / max(1, res.planned):.0f} %)",
        round(res.pct(50), 1),
        round(res.pct(99), 1),
        res.failures[0][:90] if res.failures else "",
    ]
