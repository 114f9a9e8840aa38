"""End to end on synthetic apartments: build time and every metric of the paper, per mode.

``python -m benchmarks build [--seeds 101,202,303] [--modes topofield,clipfield] [--quick]``.
For each seed: render the default apartment (6 rooms, 150 frames, 320x240), build it with the
``cpu`` preset in each mode, evaluate on held-out frames and against the ground truth, and print
the tables side by side. The seeds are not the ones used while developing the method.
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

    args = dict(a.split("=", 1) for a in argv if "=" in a)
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


if __name__ == "__main__":
    run(sys.argv[1:])
