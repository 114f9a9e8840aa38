"""Import throughput of a ROS bag: frames/s and MB/s of ``import_rosbag`` (bag -> native scan).

Writes a synthetic apartment (``--width`` x ``--height``, 40 distinct views) as a ROS 2 MCAP bag
of ``--pairs`` colour + depth pairs (colour rgb8 at 15 Hz, depth 32FC1 at 30 Hz: twice as many
depth messages as pairs, as a real camera publishes them, plus TF), then imports it once and
reports the frames written per second and the image bytes decoded per second (the bytes of the
kept colour and depth messages), with the bag's size. The PNG encoding of the native scan is
part of the import and most of its cost.

Usage: ``python -m benchmarks import [--pairs N] [--width W] [--height H] [--storage mcap]``
(the issue's size: ``--pairs 3000``; the default is 3000, ``--quick`` 300).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path


def run(argv: list[str]) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks import")
    p.add_argument("--pairs", type=int, default=3000)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3", "ros1"])
    p.add_argument("--quick", action="store_true", help="300 pairs")
    args = p.parse_args(argv)
    pairs = 300 if args.quick else args.pairs

    from topofield.scan.formats import read_native
    from topofield.scan.formats.rosbag import BagImportConfig, import_rosbag
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
    from topofield.scan.synthetic.rosbag import write_scan_bag

    tmp = Path(tempfile.mkdtemp(prefix="topofield-bench-import-"))
    try:
        t0 = time.perf_counter()
        cfg = SyntheticConfig(seed=3, rooms=4, frames=40, width=args.width, height=args.height)
        scan = read_native(write_synthetic_scan(tmp / "synth", cfg))
        bag = tmp / ("bag.bag" if args.storage == "ros1" else "bag")
        frames = [i % len(scan) for i in range(pairs)]
        write_scan_bag(scan, bag, args.storage, "32FC1", "rgb8", frames=frames)  # type: ignore[arg-type]
        size = sum(
            f.stat().st_size for f in ([bag] if bag.is_file() else bag.rglob("*")) if f.is_file()
        )
        t_write = time.perf_counter() - t0
        rep = import_rosbag(bag, tmp / "scan", BagImportConfig())
        s = rep.seconds
        print(
            f"| bag | pairs | size | import s | frames/s | MB/s (decoded) | MB/s (bag) |\n"
            f"|---|---|---|---|---|---|---|\n"
            f"| {args.storage} {args.width}x{args.height} | {rep.frames} | {size / 1e6:.0f} MB | "
            f"{s:.1f} | {rep.frames / s:.1f} | {rep.bytes_read / 1e6 / s:.1f} | {size / 1e6 / s:.1f} |"
        )
        print(f"(writing the synthetic scan and the bag took {t_write:.1f} s, not measured)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
