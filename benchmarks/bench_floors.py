"""Floors from geometry on synthetic buildings: storeys, points' storeys and stairs found.

``python -m benchmarks floors [--seeds 9801 9802] [--floors 2 3] [--frames N] [--preset P]
[--depth-noise K] [--pose-drift D]`` writes each
building (``rooms`` 5 per storey, 125 frames per storey unless ``--frames``) into a temporary
directory, finds its floors (:func:`topofield.floors.find_floors`) and prints one row per
building against its ground truth (:mod:`topofield.evaluation.floors`). Aims (issue 27):
storeys found 100 %, points' storey right >= 0.99, stairs found 100 %.

With ``--map`` each building is also built (``topofield build`` at ``--build-preset``, default
``cpu``, evaluated) and a second table prints one row per storey of its map
(:mod:`topofield.evaluation.floor_map`): one region vertex per room, door recall and precision,
region accuracy on held-out surface points and in the free space above the storey's floor
(the mean over the four heights), and per building floor vertices = storeys, stairs vertices =
true stairs and the rooms the stairs open into.

Then plans between rooms on different storeys (:mod:`benchmarks.floor_plans`; ``--plans N``
pairs per building, 0 = none), on the map stage with the true region oracle or, with ``--map``,
on the built scene: success, p50 / p99 ms. Aim: 100 %.

Plans measured 2026-12-22 (2-core machine, load average 10-17 from other jobs: the ms are
loose), seeds 9801 / 9802, every ordered pair of rooms on different storeys (2 storeys: 50,
3 storeys: a sample of 60):

| storeys | map | plans ok | p50 / p99 ms |
|---|---|---|---|
| 2 | built scene (`--map`, cpu preset) | 50/50, 50/50 | 106 / 218, 99 / 146 |
| 3 | built scene (`--map`, cpu preset) | 60/60, 60/60 | 86 / 181, 93 / 168 |
| 2 | map stage + true regions | 50/50, 50/50 | 86 / 177, 108 / 268 |
| 3 | map stage + true regions | 60/60, 60/60 | 78 / 153, 161 / 368 |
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
    parser.add_argument("--map", action="store_true", help="also build and score the map")
    parser.add_argument("--build-preset", default="cpu", help="the build's preset (with --map)")
    parser.add_argument(
        "--plans", type=int, default=60, help="room pairs planned per building (0: none)"
    )
    args = parser.parse_args(argv)
    rows = []
    map_rows: list[list[object]] = []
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
                store = Path(tmp) / f"store-{floors}-{seed}"
                if args.map:
                    map_rows += _map_rows(scan, store, args)
                if args.plans > 0:
                    built = store if args.map else None
                    plan_rows.append(_plans(out, scan, floors, seed, args.plans, built))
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
    if map_rows:
        print()
        print(
            table(
                [
                    "storeys",
                    "seed",
                    "build s",
                    "floor",
                    "rooms",
                    "one vertex / room",
                    "doors",
                    "door recall",
                    "door precision",
                    "surface acc",
                    "free-space acc",
                    "floor vertices",
                    "stairs vertices",
                    "stairs rooms right",
                ],
                map_rows,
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


def _map_rows(scan: object, store: Path, args: argparse.Namespace) -> list[list[object]]:
    """Build ``scan`` and return one table row per storey of its map's evaluation."""
    from topofield.config.build import preset_config
    from topofield.pipeline import build_scene
    from topofield.store import SceneStore

    t0 = time.perf_counter()
    res = build_scene(scan, "building", SceneStore(store), preset_config(args.build_preset))  # type: ignore[arg-type]
    seconds = time.perf_counter() - t0
    ev = res.metrics.get("evaluation", {}).get("floors")
    if ev is None:
        return [["-", "-", round(seconds, 1), "no floors block", *["-"] * 10]]
    out: list[list[object]] = []
    name = Path(str(getattr(scan, "source", ""))).name
    for k, per in sorted(ev["per_floor"].items(), key=lambda kv: int(kv[0])):
        heights = per.get("free_space", {}).get("heights", {})
        free = [h["answer"] for h in heights.values() if h.get("answer") is not None]
        counts = per.get("counts", {})
        out.append(
            [
                ev["storeys"],
                name,
                round(seconds, 1),
                int(k) + 1,
                counts.get("gt_regions"),
                round(per["one_vertex_per_room"], 3),
                f"{counts.get('entrance_vertices')}/{counts.get('gt_entrances')}",
                round(per["entrance_recall"], 3),
                round(per["entrance_precision"], 3),
                round(per.get("accuracy", float("nan")), 4),
                round(sum(free) / len(free), 4) if free else "-",
                f"{ev['floor_vertices']}/{ev['storeys']}",
                f"{ev['stairs_vertices']}/{ev['stairs']}",
                round(ev["stairs_rooms_right"], 2),
            ]
        )
    return out


def _plans(
    out: Path, scan: Scan, floors: int, seed: int, sample: int, built: Path | None
) -> list[object]:
    """One row of the plans table for a building (:mod:`benchmarks.floor_plans`): on the
    scene built in the store ``built`` (``--map``), else on the map stage with the true
    regions."""
    from benchmarks.floor_plans import built_planner, floor_plans, oracle_planner

    gt = GroundTruth.load(out)
    t0 = time.perf_counter()
    if built is None:
        planner, tm = oracle_planner(scan, gt)
        source = "map stage + true regions"
    else:
        planner, tm = built_planner(built, "building")
        source = "built scene"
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
