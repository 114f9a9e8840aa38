"""End to end on synthetic apartments: build time and every metric of the paper, per mode.

``python -m benchmarks build [--seeds 101,202,303] [--modes topofield,clipfield] [--quick]``.
For each seed: render the default apartment (6 rooms, 150 frames, 320x240), build it with the
``cpu`` preset in each mode, evaluate on held-out frames and against the ground truth, and print
the tables side by side. The seeds are not the ones used while developing the method.

``python -m benchmarks build --preset hard [--seeds ...] [--against default]`` (issue 17): the
map's figures on apartments of a synthetic preset (``SyntheticConfig.preset``; several as
``--preset hard,hard-robot``), seed by seed, pooled, and beside the ``--against`` preset's on
the same seeds (``--against none`` skips it): one region vertex per room, door recall,
entrances through walls, planning success between door-connected rooms, the worst region box
IoU, region and text accuracy. ``--rooms`` and ``--frames`` override the presets;
``--no-doorways`` builds the maps without moving entrances into their doorways (issue 25's
before).

``python -m benchmarks build --withhold regions,instances [--seeds ...]`` (issue 12): each
seed's default apartment built three ways: with all its answers; from a copy without
``regions.json`` (rooms proposed from the depth, named from the annotated objects); and from a
copy without the answers named (``regions,instances``: rooms from the depth, objects from the
weight-free ``geometric`` detector). Each is evaluated against the original scan
(``evaluate_built_scene(scene, truth)``, as ``topofield eval SCENE --truth SCAN``): rooms
matched one to one on IoU, extra rooms, names, region accuracy after the matching, door
recall, planning success, class-agnostic object recall; seed by seed and pooled. With
``--preset a,b,...`` each preset's apartments are built so, pooled per preset and over all.

Both tables also print issue 25's columns (``FREE_COLUMNS``): the scene's position -> region
answer (what the service answers: the layout inside a room, the field near one, none outside)
on a 5x5 grid per ground-truth room inset 0.25 m at 0.1 / 0.6 / 1.2 / 1.8 m above the floor,
at the camera poses' floor projections and on the held-out surface points; pooled over the
points of all apartments, and the worst apartment's worst height.

Measured 2026-12-22 06:28-07:10 (2-core AMD EPYC, load ~10: other helpers' tests and
benchmarks), after the proposer grows a room seen only through its door over the unseen floor
enclosed between seen cells and keeps its outlines within half a wall (``simplify`` 0.04 m),
``--withhold regions --proposed-only`` and ``--drawn-only --preset
hard,hard-robot,hard-handheld,default --seeds 9701,9702`` (never used while developing).
Proposed rooms: rooms matched 11/12 / 11/12 / 11/12 / 12/12 (hard / hard-robot / hard-handheld
/ default; 45/48, 0 extra), room IoU mean 0.803 / 0.809 / 0.797 / 0.955, worst 0 / 0 / 0 /
0.931; free space pooled at 0.1 / 0.6 / 1.2 / 1.8 m: hard 0.96 / 0.953 / 0.953 / 0.953,
hard-robot 0.953 / 0.953 / 0.957 / 0.953, hard-handheld 0.953 / 0.946 / 0.95 / 0.942, default
0.993 at every height; all 8 apartments 0.966 / 0.962 / 0.964 / 0.961 (worst apartment 0.909 /
0.909 / 0.886 / 0.993; 9701 0.993 on every preset); poses 0.993-0.997; surface answer 0.977 /
0.978 / 0.975 / 0.984 (0.956-0.994 per apartment), the field alone 0.97 / 0.97 / 0.968 /
0.968; door recall 0.8 / 0.6 / 0.8 / 1.0 (0.8 pooled); planning 0.967 / 0.933 / 0.967 / 1.0.
What is left is seed 9702's open-plan kitchen + living room (no wall stub on the opening's
line: one proposed room, so one true room unmatched and its two doors missed, on every hard
variant) and, on hard-robot 9701, two proposed rooms both named ``bedroom`` that the map joins
into one region vertex (two doors missed; rooms as instances, issue 27). Drawn rooms, the same seeds: free space 1.0 at every height
on every preset (worst apartment 1.0), poses 1.0, surface answer 1.0 (the field alone 0.994 /
0.99 / 0.992 / 0.996), door recall 1.0 / 0.8 / 0.8 / 1.0 (0.9 pooled: on 9701 hard-robot and
hard-handheld two drawn bedrooms behind one door became one region vertex, issue 27),
planning 0.983 pooled.
On seeds 9501 and 9502 (development seeds since), ``--withhold regions --proposed-only
--preset hard,hard-handheld`` with the grown rooms (before the outline tolerance): rooms 12/12
per preset, room IoU worst 0.81 (was 0.32 / 0.29), free space 0.993-0.997 at every height,
worst apartment 0.993 (was 0.90 / 0.893), door recall 1.0 / 1.0 (was 0.9 / 0.9); the
proposer alone, on 9501 / 9502 hard, puts 0.88 / 0.90 of the held-out surface points in their
room's polygon with the old 0.08 m tolerance and 0.97 / 0.99 with 0.04 m.

Measured 2026-12-22 04:27 (2-core AMD EPYC, load 9-10: five other test runs), after the
proposer's doorway cuts (``layout/segment.py: doorway_cuts``), ``--withhold regions
--proposed-only --preset hard,hard-robot,hard-handheld,default --seeds 9501,9502`` (never used
while developing; ``--proposed-only`` skips the drawn-room builds, which the proposer does not
touch): rooms matched 12/12 on every preset (48/48, 0 extra; before 9 of 12 on the hard
presets), room IoU mean 0.885 / 0.897 / 0.888 / 0.945 (hard / hard-robot / hard-handheld /
default), worst 0.32 / 0.40 / 0.29 / 0.90 (seed 9501's hard apartments: one room cut short);
free space pooled at 0.1 / 0.6 / 1.2 / 1.8 m: hard 0.945 / 0.948 / 0.952 / 0.938, hard-robot
0.966 / 0.966 / 0.962 / 0.955, hard-handheld 0.938 / 0.934 / 0.931 / 0.934, default 0.997 /
0.997 / 0.993 / 0.993 (worst apartment 0.90 / 0.927 / 0.893 / 0.993; before 0.739-0.761 on the
hard presets); poses 0.993-0.997; door recall 0.9 / 1.0 / 0.9 / 1.0 (before 0.3-0.5); surface
answer 0.949 / 0.957 / 0.955 / 0.983, the field alone 0.897 / 0.94 / 0.948 / 0.973 (its 40 s
training budget on a loaded machine); planning 1.0.

Measured 2026-12-22 (2-core AMD EPYC, other benchmarks running), ``--withhold regions --preset
default,hard,hard-robot,hard-handheld --seeds 9401,9402`` (never used while developing; the
hard-handheld rows rerun after the 2.3 m minimum ceiling): drawn rooms, every preset: free
space 1.0 at 0.1 / 0.6 / 1.2 / 1.8 m, poses 1.0, surfaces 1.0 (the field alone 0.994-0.996),
worst apartment 1.0, door recall 1.0; proposed rooms: default 0.993 at every height (worst
apartment 0.993), hard / hard-robot / hard-handheld 0.87 / 0.88 / 0.87 (worst 0.739 / 0.761 /
0.739): there the proposed layout merged rooms (9 of 12 matched, worst room IoU 0), and a room
the layout lacks cannot be answered. ``--preset hard,hard-robot,hard-handheld --seeds
9401,9402 --no-doorways``: door recall 1.0 / 1.0 / 1.0 as with doorways (these seeds show no
misplaced door). With the final doorways (a shared gap no entrance came near gets one),
``--preset hard,hard-robot,hard-handheld --against none --seeds 9404,9405``: door recall 1.0 /
1.0 / 1.0, no entrance in a wall, planning 1.0, free space 1.0 at every height, region acc
0.998 / 0.994 / 0.997, text acc 1.0 / 0.979 / 0.979.

Measured 2026-12-16 (2-core Xeon, two benchmarks at once), seeds 8201-8205, never used while
developing. Pooled: all answers: region acc 0.997, doors 1.0, planning 0.92, objects 0.984;
no regions: 30/30 rooms matched, 0 extra, room IoU mean 0.947 / worst 0.904, names 0.967,
region acc 0.971, doors 1.0, planning 0.92; no regions / instances (geometric): the same rooms,
names `room N`, region acc 0.970, text acc 0.917, doors 1.0, planning 0.92, objects 0.738.
Planning misses only on 8205, in all three builds alike (its dining room became two region
vertices). ``--preset hard,hard-robot,hard-handheld --seeds 9101,9102,9103,9104`` (unseen
then): one vertex per room 0.917 / 0.875 / 1.0, doors 0.9 / 0.85 / 1.0, planning 0.917 / 0.833 /
0.917, worst region IoU 0.489 / 0 / 0.593, region acc 0.998; default preset 1.0 / 1.0 / 1.0,
0.861. Later the same day, with walls that leave furniture edges out, L arms joined, the
planner's fine-grid retry and starts on unseen floor, ``--preset hard,hard-robot,hard-handheld
--against default --seeds 9301,9302,9303,9304`` (never used while developing; 12 hard
apartments): one vertex per room 1.0 / 1.0 / 1.0, doors 1.0 / 0.952 / 1.0, no entrance in a
wall, planning 1.0 / 1.0 / 1.0, worst region IoU 0.644 / 0.622 / 0.631, region acc 0.999 /
0.998 / 0.998, text acc 0.99 / 0.98 / 0.99; default preset 1.0, 1.0, 0, 1.0, 0.863, 0.998, 1.0.
"""

from __future__ import annotations

import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from benchmarks.common import peak_rss_mb, table


def run(argv: list[str]) -> None:
    from topofield.evaluation.report import markdown_tables
    from topofield.pipeline import BuildConfig, build_scene
    from topofield.scan.formats import read_native
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
    from topofield.store import SceneStore, read_manifest
    from topofield.targets.config import TargetConfig

    if any(a == "--perturb" or a.startswith("--perturb=") for a in argv):
        from benchmarks.bench_drift import run as run_drift  # issue 29: poses with drift

        run_drift(argv)
        return
    argv = _join_flags(argv)
    args = dict(a.split("=", 1) for a in argv if "=" in a)
    args.update({a: "" for a in argv if a in ("--no-doorways", "--proposed-only", "--drawn-only")})
    if "--withhold" in args:
        run_withheld(args)
        return
    if "--preset" in args:
        run_presets(args)
        return
    quick = "--quick" in argv
    seeds = [int(s) for s in args.get("--seeds", "101" if quick else "101,202,303").split(",")]
    modes = args.get("--modes", "topofield,clipfield").split(",")
    rows, results = [], []
    with tempfile.TemporaryDirectory() as tmp:
        store = SceneStore(Path(tmp) / "store")
        for seed in seeds:
            t0 = time.perf_counter()
            scan_dir = write_synthetic_scan(Path(tmp) / f"apt{seed}", SyntheticConfig(seed=seed))
            t_scan = time.perf_counter() - t0
            scan = read_native(scan_dir)
            for mode in modes:
                res = build_scene(
                    scan, f"apt{seed}-{mode}", store, BuildConfig(targets=TargetConfig(mode=mode))
                )
                ev = res.metrics.get("evaluation", {})
                tm = ev.get("topomap", {})
                m = read_manifest(res.bundle)
                results.append(
                    {
                        "scene_id": f"apt{seed}",
                        "mode": mode,
                        "build_seconds": m.build_seconds,
                        **ev,
                    }
                )
                rows.append(
                    [
                        seed,
                        mode,
                        round(t_scan, 1),
                        m.timings["targets"],
                        m.timings["train"],
                        res.metrics["train"]["samples_per_second"],
                        m.timings["index"],
                        m.timings["map"],
                        m.build_seconds,
                        ev.get("region_accuracy"),
                        ev.get("text_accuracy"),
                        ev.get("text_distance_m"),
                        ev.get("image_distance_m"),
                        tm.get("region_iou_mean"),
                        tm.get("region_iou_min"),
                        tm.get("entrance_recall"),
                        tm.get("entrance_precision"),
                        tm.get("object_recall"),
                        tm.get("object_region_edge_accuracy"),
                        tm.get("plan_success_rate"),
                        tm.get("plan_length_ratio"),
                        round(res.bundle.size_bytes / 1e6, 1),
                    ]
                )
                print(
                    f"seed {seed} {mode}: built in {m.build_seconds:.1f} s, region accuracy {ev.get('region_accuracy', float('nan')):.3f}",
                    flush=True,
                )
    print()
    print(
        table(
            [
                "seed",
                "mode",
                "scan s",
                "targets s",
                "train s",
                "samples/s",
                "index s",
                "map s",
                "build s",
                "region acc",
                "text acc",
                "text dist m",
                "image dist m",
                "region IoU mean",
                "region IoU min",
                "entr. recall",
                "entr. precision",
                "object recall",
                "obj-region edges",
                "plan success",
                "plan length ratio",
                "bundle MB",
            ],
            rows,
        )
    )
    print()
    print(markdown_tables(results))
    print(f"\npeak RSS {peak_rss_mb():.0f} MB")


def _join_flags(argv: list[str]) -> list[str]:
    """``--flag value`` -> ``--flag=value`` for the flags that take a value."""
    out: list[str] = []
    it = iter(argv)
    for a in it:
        if a in (
            "--preset",
            "--seeds",
            "--modes",
            "--against",
            "--rooms",
            "--frames",
            "--withhold",
        ):
            out.append(f"{a}={next(it, '')}")
        else:
            out.append(a)
    return out


MAP_COLUMNS = [
    ("one vertex/room", "one_vertex_per_room"),
    ("door recall", "entrance_recall"),
    ("entr. in walls", "entrances_through_walls"),
    ("plan success", "plan_success_rate"),
    ("worst region IoU", "region_iou_min"),
    ("region acc", "region_accuracy"),
    ("text acc", "text_accuracy"),
]


FREE_COLUMNS = [
    ("free 0.1", "0.1"),
    ("free 0.6", "0.6"),
    ("free 1.2", "1.2"),
    ("free 1.8", "1.8"),
    ("poses", "poses"),
    ("surface answer", "surface_answer"),
]
"""Issue 25's columns: the scene's position -> region answer in the rooms' free space at four
heights, at the camera poses' floor projections and on the held-out surface points."""


def _free_row(ev: dict) -> dict:
    """The free-space figures of one evaluation (accuracy and point count per column)."""
    fs = ev.get("free_space", {})
    out: dict = {}
    for _, key in FREE_COLUMNS[:4]:
        h = fs.get("heights", {}).get(key, {})
        out[key] = (h.get("answer"), h.get("points", 0))
    p = fs.get("poses", {})
    out["poses"] = (p.get("answer"), p.get("points", 0))
    out["surface_answer"] = (fs.get("surface_answer"), ev.get("region_points", 0))
    out["worst"] = fs.get("worst_height")
    return out


def _free_cells(free: dict) -> list[object]:
    return [None if free[k][0] is None else round(free[k][0], 3) for _, k in FREE_COLUMNS]


def _free_pooled(frees: list[dict]) -> list[object]:
    """Pooled over the points of every apartment, then the worst apartment's worst height."""
    out: list[object] = []
    for _, k in FREE_COLUMNS:
        n = sum(f[k][1] for f in frees if f[k][0] is not None)
        hit = sum(f[k][0] * f[k][1] for f in frees if f[k][0] is not None)
        out.append(round(hit / n, 3) if n else None)
    worst = [f["worst"] for f in frees if f.get("worst") is not None]
    out.append(round(min(worst), 3) if worst else None)
    return out


def _pooled(results: list[dict]) -> list[object]:
    """Figures over all apartments: rooms and doors pooled, walls summed, the worst IoU, the
    rest averaged."""
    rooms = sum(r["counts"]["gt_regions"] for r in results)
    doors = sum(r["counts"]["gt_entrances"] for r in results)
    pairs = sum(r["counts"]["plan_pairs"] for r in results)
    good = sum(r["one_vertex_per_room"] * r["counts"]["gt_regions"] for r in results)
    found = sum(r["entrance_recall"] * r["counts"]["gt_entrances"] for r in results)
    planned = sum(r["plan_success_rate"] * r["counts"]["plan_pairs"] for r in results)
    return [
        round(good / rooms, 3) if rooms else None,
        round(found / doors, 3) if doors else None,
        sum(r["entrances_through_walls"] for r in results),
        round(planned / pairs, 3) if pairs else None,
        round(min(r["region_iou_min"] for r in results), 3),
        round(sum(r["region_accuracy"] for r in results) / len(results), 3),
        round(sum(r["text_accuracy"] for r in results) / len(results), 3),
    ]


def _apartments(presets: list[str], seeds: list[int]) -> Iterator[tuple[Path, Any, str, int, str]]:
    """(work folder, scene store, preset, seed, name) of each preset's apartment of each seed,
    in one temporary folder (removed after the last)."""
    from topofield.store import SceneStore

    with tempfile.TemporaryDirectory() as tmp:
        store = SceneStore(Path(tmp) / "store")
        for preset in presets:
            for seed in seeds:
                yield Path(tmp), store, preset, seed, f"{preset}-{seed}"


def _print_failures(ev: dict, most: int) -> None:
    """The first ``most`` map failures of an evaluation (but the objects'), indented."""
    fails = [f for f in ev.get("topomap_failures", []) if not f.startswith("object")]
    for f in fails[:most]:
        print(f"    {f}", flush=True)


def run_presets(args: dict[str, str]) -> None:
    """The map table of issue 17 for synthetic presets (see the module docstring)."""
    from topofield.pipeline import BuildConfig, build_scene
    from topofield.scan.formats import read_native
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    presets = args["--preset"].split(",")
    against = args.get("--against", "default")
    if against != "none" and against not in presets:
        presets.append(against)
    seeds = [int(s) for s in args.get("--seeds", "7001,7002,7003").split(",")]
    overrides = {k: int(args[f"--{k}"]) for k in ("rooms", "frames") if f"--{k}" in args}
    by_preset: dict[str, list[dict]] = {p: [] for p in presets}
    build_config = BuildConfig()
    if "--no-doorways" in args:  # entrances where the field's labels meet (before issue 25)
        from topofield.topomap.config import MapConfig

        build_config = BuildConfig(map=MapConfig(doorway_entrances=False))
    rows = []
    for tmp, store, preset, seed, name in _apartments(presets, seeds):
        cfg = SyntheticConfig.preset(preset, seed=seed, **overrides)
        t0 = time.perf_counter()
        scan_dir = write_synthetic_scan(tmp / name, cfg)
        res = build_scene(read_native(scan_dir), name, store, build_config)
        ev = res.metrics.get("evaluation", {})
        tm = dict(ev.get("topomap", {}))
        tm["region_accuracy"] = ev.get("region_accuracy")
        tm["text_accuracy"] = ev.get("text_accuracy")
        tm["_free"] = _free_row(ev)
        by_preset[preset].append(tm)
        row = [preset, seed, *(tm.get(k) for _, k in MAP_COLUMNS)]
        row += _free_cells(tm["_free"])
        rows.append(row)
        print(
            f"{name}: {time.perf_counter() - t0:.0f} s "
            + ", ".join(
                f"{h} {v}" for (h, _), v in zip(MAP_COLUMNS + FREE_COLUMNS, row[2:], strict=True)
            ),
            flush=True,
        )
        _print_failures(ev, 12)
    free_h = [h for h, _ in FREE_COLUMNS]
    headers = ["preset", "seed", *(h for h, _ in MAP_COLUMNS), *free_h]
    print()
    print(table(headers, rows))
    print()
    print(
        table(
            ["preset", "apartments", *(h for h, _ in MAP_COLUMNS), *free_h, "worst apt free"],
            [
                [p, len(r), *_pooled(r), *_free_pooled([x["_free"] for x in r])]
                for p, r in by_preset.items()
                if r
            ],
        )
    )
    print(f"\nseeds {seeds}; peak RSS {peak_rss_mb():.0f} MB")


WITHHELD_COLUMNS = [
    ("detector", "detector"),
    ("rooms", "rooms"),
    ("extra", "extra"),
    ("room IoU mean", "mean_iou"),
    ("room IoU worst", "worst_iou"),
    ("names", "name_accuracy"),
    ("region acc", "region_accuracy"),
    ("text acc", "text_accuracy"),
    ("door recall", "entrance_recall"),
    ("plan success", "plan_success_rate"),
    ("object recall", "object_recall"),
    ("build s", "build_seconds"),
]


def _withheld_row(ev: dict, detector: str, seconds: float) -> dict:
    lay, tm, obj = ev.get("layout"), ev.get("topomap", {}), ev.get("objects", {})
    return {
        "detector": detector,
        "rooms": f"{lay['matched']}/{lay['rooms_true']}" if lay else "drawn",
        "extra": lay["extra"] if lay else None,
        "mean_iou": lay["mean_iou"] if lay else None,
        "worst_iou": lay["worst_iou"] if lay else None,
        "name_accuracy": lay["name_accuracy"] if lay else None,
        "region_accuracy": round(ev.get("region_accuracy", float("nan")), 3),
        "text_accuracy": round(ev.get("text_accuracy", float("nan")), 3),
        "entrance_recall": round(tm.get("entrance_recall", float("nan")), 3),
        "plan_success_rate": round(tm.get("plan_success_rate", float("nan")), 3),
        "object_recall": round(obj["recall"], 3) if obj else None,
        "build_seconds": round(seconds, 1),
        "_free": _free_row(ev),
        # for pooling
        "_matched": lay["matched"] if lay else None,
        "_true": lay["rooms_true"] if lay else None,
        "_named": round(lay["name_accuracy"] * lay["matched"]) if lay else None,
        "_doors": tm.get("counts", {}).get("gt_entrances", 0),
        "_pairs": tm.get("counts", {}).get("plan_pairs", 0),
        "_objects": obj.get("objects", 0),
        "_found": obj.get("found", 0),
    }


def _pool_withheld(rows: list[dict]) -> list[object]:
    def frac(num: float, den: float) -> object:
        return round(num / den, 3) if den else None

    lay = [r for r in rows if r["_true"] is not None]
    doors = sum(r["_doors"] for r in rows)
    pairs = sum(r["_pairs"] for r in rows)
    return [
        ", ".join(sorted({r["detector"] for r in rows})),
        f"{sum(r['_matched'] for r in lay)}/{sum(r['_true'] for r in lay)}" if lay else "drawn",
        max(r["extra"] for r in lay) if lay else None,
        round(sum(r["mean_iou"] for r in lay) / len(lay), 3) if lay else None,
        min(r["worst_iou"] for r in lay) if lay else None,
        frac(sum(r["_named"] for r in lay), sum(r["_matched"] for r in lay)) if lay else None,
        round(sum(r["region_accuracy"] for r in rows) / len(rows), 3),
        round(sum(r["text_accuracy"] for r in rows) / len(rows), 3),
        frac(sum(r["entrance_recall"] * r["_doors"] for r in rows), doors),
        frac(sum(r["plan_success_rate"] * r["_pairs"] for r in rows), pairs),
        frac(sum(r["_found"] for r in rows), sum(r["_objects"] for r in rows)),
        round(sum(r["build_seconds"] for r in rows) / len(rows), 1),
    ]


def run_withheld(args: dict[str, str]) -> None:
    """Issue 12's table: full answers vs regions withheld vs ``--withhold`` (module docstring)."""
    from topofield.evaluation.report import evaluate_built_scene
    from topofield.pipeline import BuildConfig, build_scene
    from topofield.scan.formats import read_native
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
    from topofield.scan.withhold import withhold_answers
    from topofield.scene import Scene

    what = tuple(w for w in args["--withhold"].split(",") if w)
    variants: list[tuple[str, tuple[str, ...]]] = [
        ("all answers", ()),
        ("no regions", ("regions",)),
    ]
    if set(what) != {"regions"} and what:
        variants.append(("no " + " / ".join(what), what))
    if "--proposed-only" in args:  # the builds with drawn rooms skipped (half the time)
        variants = variants[1:]
    elif "--drawn-only" in args:  # only the builds with the scan's drawn rooms
        variants = variants[:1]
    seeds = [int(s) for s in args.get("--seeds", "8201,8202,8203").split(",")]
    presets = args.get("--preset", "default").split(",")
    overrides = {k: int(args[f"--{k}"]) for k in ("rooms", "frames") if f"--{k}" in args}
    by_variant: dict[tuple[str, str], list[dict]] = {
        (p, v): [] for p in presets for v, _ in variants
    }
    lines = []
    for tmp, store, preset, seed, name in _apartments(presets, seeds):
        original = write_synthetic_scan(
            tmp / name, SyntheticConfig.preset(preset, seed=seed, **overrides)
        )
        truth = read_native(original)
        for k, (variant, withheld) in enumerate(variants):
            src = (
                withhold_answers(original, tmp / f"{name}-{k}", withheld) if withheld else original
            )
            sid = f"{name}-{k}"
            t0 = time.perf_counter()
            res = build_scene(read_native(src), sid, store, BuildConfig(evaluate=False))
            seconds = time.perf_counter() - t0
            ev = evaluate_built_scene(Scene.load(store, sid), truth)
            row = _withheld_row(ev, res.metrics["detector"]["chosen"], seconds)
            by_variant[(preset, variant)].append(row)
            lines.append(
                [
                    preset,
                    seed,
                    variant,
                    *(row[key] for _, key in WITHHELD_COLUMNS),
                    *_free_cells(row["_free"]),
                ]
            )
            print(" | ".join(str(c) for c in lines[-1]), flush=True)
            _print_failures(ev, 6)
    headers = [h for h, _ in WITHHELD_COLUMNS]
    free_h = [h for h, _ in FREE_COLUMNS]
    print()
    print(table(["preset", "seed", "build", *headers, *free_h], lines))
    print()
    pooled = [
        [p, v, len(r), *_pool_withheld(r), *_free_pooled([x["_free"] for x in r])]
        for (p, v), r in by_variant.items()
        if r
    ]
    if len(presets) > 1:
        for v, _ in variants:
            rows = [x for p in presets for x in by_variant[(p, v)]]
            pooled.append(
                [
                    "all",
                    v,
                    len(rows),
                    *_pool_withheld(rows),
                    *_free_pooled([x["_free"] for x in rows]),
                ]
            )
    print(table(["preset", "build", "apartments", *headers, *free_h, "worst apt free"], pooled))
    print(f"\nseeds {seeds}, presets {presets}; peak RSS {peak_rss_mb():.0f} MB")


if __name__ == "__main__":
    run(sys.argv[1:])
