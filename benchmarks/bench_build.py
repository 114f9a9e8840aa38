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
IoU, region and text accuracy. ``--rooms`` and ``--frames`` override the presets.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import peak_rss_mb, table


def run(argv: list[str]) -> None:
    from topofield.evaluation.report import markdown_tables
    from topofield.pipeline import BuildConfig, build_scene
    from topofield.scan.formats import read_native
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
    from topofield.store import SceneStore, read_manifest
    from topofield.targets.config import TargetConfig

    argv = _join_flags(argv)
    args = dict(a.split("=", 1) for a in argv if "=" in a)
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
        if a in ("--preset", "--seeds", "--modes", "--against", "--rooms", "--frames"):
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


def run_presets(args: dict[str, str]) -> None:
    """The map table of issue 17 for synthetic presets (see the module docstring)."""
    from topofield.pipeline import BuildConfig, build_scene
    from topofield.scan.formats import read_native
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
    from topofield.store import SceneStore

    presets = args["--preset"].split(",")
    against = args.get("--against", "default")
    if against != "none" and against not in presets:
        presets.append(against)
    seeds = [int(s) for s in args.get("--seeds", "7001,7002,7003").split(",")]
    overrides = {k: int(args[f"--{k}"]) for k in ("rooms", "frames") if f"--{k}" in args}
    by_preset: dict[str, list[dict]] = {p: [] for p in presets}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        store = SceneStore(Path(tmp) / "store")
        for preset in presets:
            for seed in seeds:
                name = f"{preset}-{seed}"
                cfg = SyntheticConfig.preset(preset, seed=seed, **overrides)
                t0 = time.perf_counter()
                scan_dir = write_synthetic_scan(Path(tmp) / name, cfg)
                res = build_scene(read_native(scan_dir), name, store, BuildConfig())
                ev = res.metrics.get("evaluation", {})
                tm = dict(ev.get("topomap", {}))
                tm["region_accuracy"] = ev.get("region_accuracy")
                tm["text_accuracy"] = ev.get("text_accuracy")
                by_preset[preset].append(tm)
                row = [preset, seed, *(tm.get(k) for _, k in MAP_COLUMNS)]
                rows.append(row)
                print(
                    f"{name}: {time.perf_counter() - t0:.0f} s "
                    + ", ".join(f"{h} {v}" for (h, _), v in zip(MAP_COLUMNS, row[2:], strict=True)),
                    flush=True,
                )
                fails = [f for f in ev.get("topomap_failures", []) if not f.startswith("object")]
                for f in fails[:12]:
                    print(f"    {f}", flush=True)
    headers = ["preset", "seed", *(h for h, _ in MAP_COLUMNS)]
    print()
    print(table(headers, rows))
    print()
    print(
        table(
            ["preset", "apartments", *(h for h, _ in MAP_COLUMNS)],
            [[p, len(r), *_pooled(r)] for p, r in by_preset.items() if r],
        )
    )
    print(f"\nseeds {seeds}; peak RSS {peak_rss_mb():.0f} MB")


if __name__ == "__main__":
    run(sys.argv[1:])
