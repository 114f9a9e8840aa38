"""Detectors without ground truth: class-agnostic object recall of ``geometric`` vs ``annotations``.

``python -m benchmarks detect [--seeds 0,1,2,3] [--rooms N] [--frames N] [--width W]
[--height H] [--stride N]``

For each seed it writes a synthetic apartment (default 6 rooms, 150 frames at 320x240) to a
temporary directory, runs each detector over the training frames (every 2nd) into the map's
object tracker (every ``MapConfig.frame_stride``-th of those, as a build does) and counts the
ground-truth objects seen in >= 3 of those frames (instance masks, >= 50 pixels) that a track
seen >= ``min_observations`` times matches one to one with 3D box IoU >= 0.25
(:func:`topofield.evaluation.objects.box_recall`). The annotations row is the ceiling the box
geometry allows.

Measured 2026-12-16 (2-core Xeon shared with other jobs, default apartment, geometric /
annotations), after (1) the tracker keeps class-agnostic detections that had different ids in one
frame in different tracks, (2) ``geometric`` takes as wall a vertical plane reaching 2.25 m however
narrow, the points inside a wall's slab (its end at a door) and fits a wall's normal to its
points, and (3) links pixels of one up-facing plane seen obliquely (a bed's top no longer falls
apart in strips): seeds 0-6 (development, looked at) 0.913 / 1.000, 0.720 / 1.000,
0.704 / 1.000, 0.875 / 1.000, 0.808 / 0.962, 0.906 / 0.969, 0.778 / 1.000 (mean 0.815; 32-44
boxes per apartment; before 0.735 with 30-43 boxes; (1) alone 0.757, (1)+(2) without the normal
fit 0.785, with it 0.811); seeds 8111-8115 (looked at once, after) 0.821 / 1.000,
0.750 / 1.000, 0.750 / 1.000, 0.759 / 1.000, 0.714 / 0.964 (mean 0.759; the code before, same
seeds: 0.643, 0.625, 0.643, 0.724, 0.714, mean 0.670). 70-160 ms per frame under load. What it still misses: rugs (removed with the floor), pictures and mirrors on walls
the registry does not know or on a wall piece left in, objects merged with a piece of wall the
registry missed (a toilet, a sink or a nightstand against a wall seen only in part), chairs at
tables, lamps (a thin pole under a shade) and plants.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from benchmarks.common import table

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def run(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks detect", description=__doc__)
    ap.add_argument("--seeds", default="0", help="comma-separated apartment seeds")
    ap.add_argument("--rooms", type=int, default=6)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    args = ap.parse_args(argv)

    from topofield.evaluation.objects import box_recall
    from topofield.evaluation.topomap import instance_visibility
    from topofield.perception import get_detector
    from topofield.scan.formats import read_native
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
    from topofield.topomap.config import MapConfig
    from topofield.topomap.mapping import track_objects

    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-detect-") as tmp:
        for seed in [int(s) for s in args.seeds.split(",")]:
            cfg = SyntheticConfig(
                seed=seed,
                rooms=args.rooms,
                frames=args.frames,
                width=args.width,
                height=args.height,
            )
            scan = read_native(write_synthetic_scan(Path(tmp) / f"s{seed}", cfg))
            frames = list(range(0, len(scan), 2))
            map_cfg = MapConfig()
            used = frames[:: map_cfg.frame_stride]
            visibility = instance_visibility(scan, 50, used)
            for name in ("geometric", "annotations"):
                t0 = time.perf_counter()
                det = (
                    get_detector(name, min_score=0.6, instance_table=scan.instance_table)
                    if (name == "annotations")
                    else get_detector(name, min_score=0.6)
                )
                prepare = getattr(det, "prepare", None)
                if callable(prepare):
                    prepare(scan, frames)
                tracker, _ = track_objects(scan, used, det, map_cfg)
                seconds = time.perf_counter() - t0
                boxes = [
                    (t.lo, t.hi)
                    for t in tracker.tracks
                    if t.observations >= map_cfg.min_observations
                ]
                r = box_recall(boxes, scan.instance_table, visibility)
                rows.append(
                    [
                        seed,
                        name,
                        f"{r['recall']:.3f}",
                        f"{r['found']}/{r['objects']}",
                        r["boxes"],
                        f"{r['mean_iou']:.2f}",
                        f"{1000 * seconds / len(used):.0f}",
                        ", ".join(r["missed"]),
                    ]
                )
                print(" | ".join(str(c) for c in rows[-1]), flush=True)
    print()
    print(
        table(
            ["seed", "detector", "recall", "found", "boxes", "mean IoU", "ms/frame", "missed"],
            rows,
        )
    )
