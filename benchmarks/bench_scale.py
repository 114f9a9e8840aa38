"""Buildings, not apartments (issue 27): one floor of 6 / 12 / 20 / 40 rooms, and long scans.

``python -m benchmarks scale [--rooms 6,12,20,40] [--frames-only 640,2000,5000] [--seeds 9811]
[--frames-per-room 32] [--withhold regions] [--floors 2] [--work DIR] [--max-seconds S]``

Per room count and seed: a synthetic floor (``SyntheticConfig(rooms=N)``: beyond 8 rooms the
rest are offices, the floor area scales with the rooms) of ``frames-per-room`` x N frames at
320x240, built at the ``cpu`` preset with its drawn rooms, and its build seconds, peak RSS,
bundle MB, what the targets' budget kept, region accuracy (the field alone on held-out surface
points; the scene's answer on surfaces and in the rooms' free space at 0.1 / 0.6 / 1.2 / 1.8 m,
``topofield/evaluation/free_space.py``), one region vertex per room, door recall, plans success
(the evaluation's topometric figures) and the p50 / p99 of region-to-region plans on the built
scene (60 random pairs). Then, per ``--frames-only`` count, a 6-room apartment of that many
frames: build seconds and peak RSS (issue 27 item 4: memory bounded by the targets' budget,
``TargetConfig.max_points``, not by the scan).

``--floors N``: each floor is a building of N storeys of that many rooms each (frames: per room
and storey), and a second table gives per storey its rows of the evaluation's ``floors`` block
(one region vertex per room, door recall, region accuracy on its surfaces and above its own
floor) with the building's figures (floor vertices, stairs found, stairs' rooms right, rooms on
their storey).

``--withhold regions``: each floor is built from a copy without its drawn rooms
(:func:`~topofield.scan.withhold.withhold_answers`, as ``benchmarks build --withhold regions``),
so the build proposes the rooms from the depth; the scene is then evaluated against the scan
with its answers (:func:`~topofield.evaluation.report.evaluate_built_scene`): the proposed rooms
matched one to one to the drawn ones (``evaluation/rooms.py``: matched / drawn, extra rooms,
mean IoU), and every other figure after the matching (a room found under the wrong name counts
as found). Peak RSS is the build's, before the evaluation.

Each build runs in its own process (``python -m benchmarks scale --one ...``), so its peak RSS
is its own (``ru_maxrss`` of the build process, taken before the plans are timed). Scans are
written to ``--work`` (default: a temporary folder) and reused there when present (rendering
5,000 frames takes ~15 min on two loaded cores).

Measured 2026-12-22 09:40-10:16 (2-core AMD EPYC, load 8-13: the lead's and three other
helpers' tests and benchmarks on the same two cores; the build seconds are inflated several
times and the ``cpu`` preset's 40 s training budget got 5-86 steps instead of several hundred,
so "region acc (field)", the field alone, is an undertrained field's; peak RSS does not
depend on the load), seed 9811 (never used while developing; the 640 / 2,000-frame rows reuse
seed 5's apartments), ``targets.max_points`` 1.5 M. Rooms 6 / 12 / 20 at commit 2927ea9, the
rest at ed4bfc4 (the same but the occupancy grid's points no longer concatenated):

| rooms | frames | build s | peak RSS MB | bundle MB | targets kept | region acc (field) | surface answer | free 0.1 / 0.6 / 1.2 / 1.8 | region vertices / rooms | door recall | plan success | plan p50 / p99 ms |
|---|---|---|---|---|---|---|---|---|---|---|---|---|
| 6 | 192 | 245.8 | 1435 | 37.9 | 0.81 / 0.81 M | 0.893 | 1.0 | 1.0 / 1.0 / 1.0 / 1.0 | 6 / 6 | 1.0 | 1.0 (15 pairs) | 215 / 409 |
| 12 | 384 | 252.3 | 1884 | 62.7 | 1.49 / 1.55 M | 0.949 | 1.0 | 1.0 / 1.0 / 1.0 / 1.0 | 12 / 12 | 1.0 | 1.0 (66) | 47 / 134 |
| 20 | 640 | 271.7 | 2193 | 95.5 | 1.48 / 2.57 M | 0.952 | 1.0 | 1.0 / 1.0 / 1.0 / 1.0 | 20 / 20 | 1.0 (19 doors) | 1.0 (190) | 255 / 557 |
| 40 | 1280 | 877.7 | 2242 | 124.3 | 1.45 / 5.14 M | 0.769 | 1.0 | 1.0 / 1.0 / 1.0 / 1.0 | 40 / 40 | 1.0 (39 doors) | 1.0 (780) | 102 / 208 |

| frames (6 rooms) | seed | build s | peak RSS MB | targets kept | training steps | region acc (field) |
|---|---|---|---|---|---|---|
| 640 | 5 | 388.3 | 1774 | 1.49 / 2.63 M | 18 | 0.878 |
| 2,000 | 5 | 560.2 | 1789 | 1.49 / 8.24 M | 15 | 0.822 |
| 5,000 | 9811 | 1246.3 | 2385 | 1.49 / 21.08 M | 5 | 0.111 |

Before the budget (main at dd48407, the same machine and load, ``topofield build``): the
default 150-frame apartment 1,501 MB (617 k targets, all kept now too). With the budget but
the occupancy grid still made from one float64 copy of every point: 2,000 frames 2,931 MB (the
map stage's peak); with the grid counted in chunks of the concatenated points, 2,371 MB; with
the frames' arrays as they are (this module's rows), 1,789 MB. What is left of the peak at
5,000 frames is the occupancy grid's input (2,500 training frames x ~19 k points x 12 bytes
plus their heights in float64 for the floor percentile, ~1 GB during the map stage) over the
~1.3 GB every build holds (torch, the encoders, the field, 1.5 M targets).

Drawn against proposed rooms, measured 2026-12-22 12:25-13:00 (2-core AMD EPYC, load 8-16: the
lead's and other helpers' work, the two runs side by side; the ``cpu`` preset's 20 s of
training got few steps, hence "region acc (field)"), seed 9812 (unseen), commit ba582e4 (the
floors rows at 9cab762), ``--rooms 6,12,20 --frames-only '' --seeds 9812`` with and without
``--withhold regions``. "build s" of the drawn rows includes the build's own evaluation
(37 / 89 / 189 s); of the proposed rows it includes proposing the rooms (62 / 102 / 123 s) but
not the evaluation, run after the build:

| rooms | frames | rooms (proposed matched) | build s | peak RSS MB | bundle MB | targets kept | region acc (field) | surface answer | free 0.1 / 0.6 / 1.2 / 1.8 | region vertices / rooms | one vertex/room | door recall | plan success | plan p50 / p99 ms |
|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|
| 6 | 192 | drawn | 187.0 | 1270 | 36.8 | 0.80 / 0.80 M | 0.811 | 1.0 | 1.0 / 1.0 / 1.0 / 1.0 | 6 / 6 | 1.0 | 1.0 | 1.0 | 150 / 264 |
| 6 | 192 | 6 / 6 (+0), IoU 0.95 | 181.3 | 1410 | 42.0 | 0.88 / 0.88 M | 0.770 | 0.978 | 1.0 / 1.0 / 1.0 / 0.993 | 6 / 6 | 1.0 | 1.0 | 1.0 | 214 / 689 |
| 12 | 384 | drawn | 345.6 | 1732 | 57.3 | 1.48 / 1.60 M | 0.472 | 1.0 | 1.0 / 1.0 / 1.0 / 1.0 | 12 / 12 | 1.0 | 1.0 | 1.0 | 321 / 694 |
| 12 | 384 | 12 / 12 (+0), IoU 0.94 | 318.8 | 1776 | 66.8 | 1.48 / 1.76 M | 0.472 | 0.970 | 0.993 / 0.993 / 0.993 / 0.993 | 12 / 12 | 1.0 | 1.0 | 1.0 | 231 / 593 |
| 20 | 640 | drawn | 516.1 | 2022 | 85.2 | 1.48 / 2.63 M | 0.579 | 1.0 | 1.0 / 1.0 / 1.0 / 1.0 | 20 / 20 | 1.0 | 1.0 | 1.0 | 287 / 814 |
| 20 | 640 | 20 / 20 (+0), IoU 0.94 | 420.4 | 2006 | 101.3 | 1.48 / 2.94 M | 0.579 | 0.986 | 0.998 / 0.998 / 0.998 / 0.998 | 20 / 20 | 1.0 | 1.0 | 1.0 | 183 / 491 |

``--rooms 6 --floors 2`` (drawn; 384 frames, build 90.7 s at load 8, peak RSS 1742 MB, bundle
60.9 MB; the building: 12 / 12 region vertices, one vertex per room 1.0, door recall 1.0, plans
1.0, p50 / p99 11 / 90 ms):

| storey | region vertices / rooms | one vertex/room | door recall | region acc (field) | surface answer | free 0.1 / 0.6 / 1.2 / 1.8 | floor vertices / storeys | stairs found | stairs rooms right | rooms on their storey |
|---|---|---|---|---|---|---|---|---|---|---|
| 1 | 6 / 6 | 1.0 | 1.0 | 0.994 | 1.0 | 1.0 / 1.0 / 1.0 / 1.0 | 2 / 2 | 1.0 | 1.0 | 1.0 |
| 2 | 6 / 6 | 1.0 | 1.0 | 0.993 | 1.0 | 1.0 / 1.0 / 1.0 / 1.0 | 2 / 2 | 1.0 | 1.0 | 1.0 |

The same building with ``--withhold regions`` (9cab762, load 8) is not there yet: the rooms are
proposed on one plane, not per storey (``pipeline.py``'s layout stage, ``rooms/segment.py``), so
6 of the 12 rooms are matched (+1 extra, mean IoU 0.44), all on the lowest storey: storey 1
7 region vertices for 6 rooms (one vertex per room 0.83, door recall 1.0, free 0.91), storey 2
none (free 0.42-0.54, the answer from the lowest storey's rooms); stairs found 1.0, their rooms
0.0.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.common import pct, peak_rss_mb, table

FREE_HEIGHTS = ("0.1", "0.6", "1.2", "1.8")
PLANS = 60


def _args(argv: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    it = iter(argv)
    for a in it:
        if a.startswith("--") and "=" in a:
            k, v = a.split("=", 1)
            out[k] = v
        elif a.startswith("--"):
            out[a] = next(it, "")
    return out


def scan_dir(work: Path, rooms: int, frames: int, seed: int, floors: int = 1) -> Path:
    """The synthetic floor's (``floors`` > 1: building's, ``rooms`` a storey) folder in
    ``work``, rendered when it is not there yet."""
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    name = f"floor-r{rooms}-f{frames}-s{seed}" + (f"-x{floors}" if floors > 1 else "")
    out = work / name
    if not (out / "poses.txt").exists():
        t0 = time.perf_counter()
        config = SyntheticConfig(seed=seed, rooms=rooms, frames=frames, floors=floors)
        write_synthetic_scan(out, config)
        print(f"  rendered {out.name} in {time.perf_counter() - t0:.0f} s", flush=True)
    return out


def withheld_dir(work: Path, scan: Path) -> Path:
    """A copy of ``scan`` in ``work`` without its drawn rooms (``--withhold regions``: the
    build proposes the rooms from the depth), made when it is not there yet."""
    from topofield.scan.withhold import withhold_answers

    out = work / f"{scan.name}-noregions"
    if not (out / "poses.txt").exists():
        withhold_answers(scan, out, ("regions",))
    return out


def build_one(
    scan: Path, store: Path, out: Path, max_seconds: float | None, truth: Path | None = None
) -> None:
    """The child process: build ``scan`` into ``store``, write its figures to ``out`` (JSON).
    With ``truth`` (the scan with its answers; ``scan`` a copy without its rooms) the built
    scene is evaluated against it, its proposed rooms matched to the drawn ones."""
    import numpy as np

    from topofield.evaluation.report import evaluate_built_scene
    from topofield.pipeline import BuildConfig, build_scene
    from topofield.scan.formats import read_native
    from topofield.scene import Scene
    from topofield.store import SceneStore
    from topofield.topomap.planning import PlanningError

    config = BuildConfig(evaluate=truth is None).with_max_seconds(max_seconds)
    t0 = time.perf_counter()
    res = build_scene(read_native(scan), "floor", SceneStore(store), config)
    seconds = time.perf_counter() - t0
    rss = peak_rss_mb()  # the build's peak, before the evaluation and the plans
    scene = Scene.load(SceneStore(store), "floor")
    if truth is None:
        ev = res.metrics.get("evaluation", {})
    else:
        ev = evaluate_built_scene(scene, read_native(truth))
    tm, fs = ev.get("topomap", {}), ev.get("free_space", {})
    planner = scene.planner()
    assert scene.topomap is not None
    regions = [v.id for v in scene.topomap.regions()]
    rng = np.random.default_rng(0)
    pairs = [tuple(rng.choice(regions, 2, replace=False)) for _ in range(PLANS)]
    times, failed = [], 0
    for k, (a, b) in enumerate([*pairs[:3], *pairs]):  # three warm-ups
        t1 = time.perf_counter()
        try:
            planner.plan(int(a), int(b))
        except PlanningError:
            failed += k >= 3
        if k >= 3:
            times.append(time.perf_counter() - t1)
    ms = np.array(times) * 1e3
    figures = {
        "build_s": round(seconds, 1),
        "peak_rss_mb": round(rss),
        "bundle_mb": round(res.bundle.size_bytes / 1e6, 1),
        "targets": res.metrics["targets"],
        "region_accuracy": ev.get("region_accuracy"),
        "surface_answer": fs.get("surface_answer"),
        "free": {h: fs.get("heights", {}).get(h, {}).get("answer") for h in FREE_HEIGHTS},
        "one_vertex_per_room": tm.get("one_vertex_per_room"),
        "layout": {k: v for k, v in (ev.get("layout") or {}).items() if k != "pairs"},
        "entrance_recall": tm.get("entrance_recall"),
        "plan_success_rate": tm.get("plan_success_rate"),
        "counts": tm.get("counts", {}),
        "region_vertices": len(regions),
        "floors": _storeys(ev.get("floors")),
        "plan_p50_ms": round(pct(ms, 50), 1),
        "plan_p99_ms": round(pct(ms, 99), 1),
        "plans_failed": failed,
        "timings": res.timings,
    }
    out.write_text(json.dumps(figures, default=float))


def _child(
    scan: Path, work: Path, max_seconds: float | None, withhold: bool = False
) -> dict[str, Any]:
    """One build in its own process (of a copy without the drawn rooms when ``withhold``);
    its figures."""
    src = withheld_dir(work, scan) if withhold else scan
    out = work / f"{src.name}.result.json"
    store = Path(tempfile.mkdtemp(prefix="store-", dir=work))
    cmd = [sys.executable, "-m", "benchmarks", "scale", "--one", str(src), "--store", str(store)]
    cmd += ["--out", str(out)] + (["--max-seconds", str(max_seconds)] if max_seconds else [])
    cmd += ["--truth", str(scan)] if withhold else []
    subprocess.run(cmd, check=True)
    return dict(json.loads(out.read_text()))


def _storeys(block: dict[str, Any] | None) -> dict[str, Any] | None:
    """The building's figures of the evaluation's ``floors`` block (None: one storey): stairs
    found, rooms on the right storey, and per storey its map and region figures."""
    if not block:
        return None
    per = {}
    for k, p in block.get("per_floor", {}).items():
        fs = p.get("free_space", {})
        per[str(k)] = {
            "one_vertex_per_room": p.get("one_vertex_per_room"),
            "entrance_recall": p.get("entrance_recall"),
            "rooms": p.get("counts", {}).get("gt_regions"),
            "region_vertices": p.get("counts", {}).get("region_vertices"),
            "accuracy": p.get("accuracy"),
            "surface_answer": fs.get("surface_answer"),
            "free": {h: fs.get("heights", {}).get(h, {}).get("answer") for h in FREE_HEIGHTS},
        }
    keys = ("storeys", "floor_vertices", "stairs_found", "stairs_rooms_right")
    return {k: block.get(k) for k in (*keys, "region_floors_right")} | {"per_floor": per}


def _rooms(f: dict[str, Any]) -> str:
    """Proposed rooms matched to the drawn ones ("matched / drawn (+extra)", mean IoU); "drawn"
    where the build had the drawn rooms."""
    lay = f.get("layout") or {}
    if not lay:
        return "drawn"
    return f"{lay['matched']} / {lay['rooms_true']} (+{lay['extra']}), IoU {lay['mean_iou']:.2f}"


def _kept(f: dict[str, Any]) -> str:
    kept = f["targets"].get("kept") or {}
    if not kept:
        return "?"
    return f"{kept['kept'] / 1e6:.2f} / {kept['sampled'] / 1e6:.2f} M"


def run(argv: list[str]) -> None:
    args = _args(argv)
    max_seconds = float(args["--max-seconds"]) if args.get("--max-seconds") else None
    if "--one" in args:
        truth = Path(args["--truth"]) if args.get("--truth") else None
        build_one(
            Path(args["--one"]), Path(args["--store"]), Path(args["--out"]), max_seconds, truth
        )
        return
    withhold = [w for w in args.get("--withhold", "").split(",") if w]
    if set(withhold) - {"regions"}:
        raise SystemExit(f"--withhold: only 'regions' can be withheld here, got {withhold}")
    rooms = [int(r) for r in args.get("--rooms", "6,12,20,40").split(",") if r]
    frames_only = [int(f) for f in args.get("--frames-only", "640,2000,5000").split(",") if f]
    seeds = [int(s) for s in args.get("--seeds", "9811").split(",")]
    per_room = int(args.get("--frames-per-room", "32"))
    floors = int(args.get("--floors", "1"))
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.get("--work") or tmp)
        work.mkdir(parents=True, exist_ok=True)
        rows: list[list[Any]] = []
        storey_rows: list[list[Any]] = []
        for n in rooms:
            for seed in seeds:
                frames = per_room * n * floors
                scan = scan_dir(work, n, frames, seed, floors)
                f = _child(scan, work, max_seconds, bool(withhold))
                for k, p in sorted((f.get("floors") or {}).get("per_floor", {}).items()):
                    b = f["floors"]
                    storey_rows.append(
                        [
                            n,
                            seed,
                            int(k) + 1,
                            f"{p['region_vertices']} / {p['rooms']}",
                            p["one_vertex_per_room"],
                            p["entrance_recall"],
                            p["accuracy"],
                            p["surface_answer"],
                            *(p["free"][h] for h in FREE_HEIGHTS),
                            f"{b['floor_vertices']} / {b['storeys']}",
                            b["stairs_found"],
                            b["stairs_rooms_right"],
                            b["region_floors_right"],
                        ]
                    )
                free = [f["free"][h] for h in FREE_HEIGHTS]
                rows.append(
                    [
                        n,
                        seed,
                        frames,
                        _rooms(f),
                        f["build_s"],
                        f["peak_rss_mb"],
                        f["bundle_mb"],
                        _kept(f),
                        f["region_accuracy"],
                        f["surface_answer"],
                        *free,
                        f"{f['region_vertices']} / {f['counts'].get('gt_regions')}",
                        f["one_vertex_per_room"],
                        f["entrance_recall"],
                        f["plan_success_rate"],
                        f["plan_p50_ms"],
                        f["plan_p99_ms"],
                    ]
                )
                print(f"rooms {n} seed {seed}: {json.dumps(f, default=float)}", flush=True)
        frame_rows = []
        for frames in frames_only:
            seed = seeds[0]
            f = _child(scan_dir(work, 6, frames, seed), work, max_seconds)
            frame_rows.append(
                [frames, seed, f["build_s"], f["peak_rss_mb"], _kept(f), f["region_accuracy"]]
            )
            print(f"frames {frames} seed {seed}: {json.dumps(f, default=float)}", flush=True)
    if rows:
        print()
        print(
            table(
                [
                    "rooms",
                    "seed",
                    "frames",
                    "rooms (proposed matched)",
                    "build s",
                    "peak RSS MB",
                    "bundle MB",
                    "targets kept",
                    "region acc (field)",
                    "surface answer",
                    *(f"free {h}" for h in FREE_HEIGHTS),
                    "region vertices / rooms",
                    "one vertex/room",
                    "door recall",
                    "plan success",
                    "plan p50 ms",
                    "plan p99 ms",
                ],
                rows,
            )
        )
    if storey_rows:
        print()
        print(
            table(
                [
                    "rooms a storey",
                    "seed",
                    "storey",
                    "region vertices / rooms",
                    "one vertex/room",
                    "door recall",
                    "region acc (field)",
                    "surface answer",
                    *(f"free {h}" for h in FREE_HEIGHTS),
                    "floor vertices / storeys",
                    "stairs found",
                    "stairs rooms right",
                    "rooms on their storey",
                ],
                storey_rows,
            )
        )
    if frame_rows:
        print()
        print(
            table(
                [
                    "frames (6 rooms)",
                    "seed",
                    "build s",
                    "peak RSS MB",
                    "targets kept",
                    "region acc",
                ],
                frame_rows,
            )
        )
