"""Synthetic apartment generation: seconds per stage (layout, render, write) and scan size.

``python -m benchmarks synthetic [--frames N] [--seed S] [--workers W]`` writes the default scene
(6 rooms, 150 frames, 320x240) and the 4- and 8-room variants into a temporary directory and
prints one row per scene.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from benchmarks.common import peak_rss_mb, table
from topofield.scan.synthetic import (
    SyntheticConfig,
    SyntheticTimings,
    generate_apartment,
    plan_trajectory,
    render_frames,
    write_synthetic_scan,
)


def _size_mb(root: Path) -> float:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) / 1e6


def run(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks synthetic")
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=SyntheticConfig.workers)
    args = parser.parse_args(argv)
    scenes = [(6, 320, 240), (4, 320, 240), (8, 320, 240)]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-synthetic-") as tmp:
        for rooms, width, height in scenes:
            cfg = SyntheticConfig(
                seed=args.seed,
                rooms=rooms,
                frames=args.frames,
                width=width,
                height=height,
                workers=args.workers,
            )
            tm = SyntheticTimings()
            t0 = time.perf_counter()
            out = write_synthetic_scan(Path(tmp) / f"scan-{rooms}", cfg, timings=tm)
            total = time.perf_counter() - t0
            apartment = generate_apartment(cfg)
            poses = plan_trajectory(apartment, cfg)
            t1 = time.perf_counter()
            for _ in render_frames(apartment, cfg, poses):
                pass
            render_alone = time.perf_counter() - t1
            rows.append(
                [
                    rooms,
                    len(apartment.objects),
                    cfg.frames,
                    f"{width}x{height}",
                    round(tm.layout, 3),
                    round(render_alone, 2),
                    round(tm.write, 2),
                    round(total, 2),
                    round(_size_mb(out), 1),
                    round(cfg.frames / total, 1),
                ]
            )
    print(
        table(
            [
                "rooms",
                "objects",
                "frames",
                "resolution",
                "layout s",
                "render s (alone)",
                "write s (in total)",
                "total s",
                "scan MB",
                "frames/s",
            ],
            rows,
        )
    )
    print(
        f"\nworkers={args.workers} render threads. total s = write_synthetic_scan wall time, in which "
        "rendering overlaps writing; render s (alone) = a separate pass that only renders; "
        "write s = time in PNG encoding, fsync'd writes, ground truth and the final rename. "
        f"Peak RSS {peak_rss_mb():.0f} MiB."
    )
