"""The ``topofield`` command line.

Subcommands are registered by small functions below; each parses its arguments and calls the
library. Errors the user can fix (``TopoFieldError``) print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from topofield.errors import TopoFieldError

__all__ = ["main"]

Handler = Callable[[argparse.Namespace], int]


def _scan_synth(args: argparse.Namespace) -> int:
    import time

    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    cfg = SyntheticConfig(
        seed=args.seed, rooms=args.rooms, frames=args.frames, width=args.width, height=args.height
    )
    t0 = time.perf_counter()
    out = write_synthetic_scan(Path(args.out), cfg)
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(
        f"wrote {out} ({cfg.rooms} rooms, {cfg.frames} frames at {cfg.width}x{cfg.height}, "
        f"{size / 1e6:.1f} MB) in {time.perf_counter() - t0:.1f} s"
    )
    return 0


def _scan_check(args: argparse.Namespace) -> int:
    from topofield.scan.check import check_scan
    from topofield.scan.formats import open_scan

    scan = open_scan(args.scan, format=args.format, regions=args.regions)
    png = (
        args.png
        if args.png
        else str(Path(args.scan) / "check_topdown.png")
        if not args.no_png
        else None
    )
    report = check_scan(scan, max_frames=args.max_frames, png=png)
    if args.json:
        print(json.dumps(report.to_dict(), indent=1))
    else:
        print(report.to_text())
    return 0 if report.ok else 1


def _add_scan(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scan", help="create and validate scans")
    ss = p.add_subparsers(dest="scan_cmd", required=True)
    s = ss.add_parser("synth", help="generate a synthetic apartment scan (the embedded default)")
    s.add_argument("out", help="output scan directory")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--rooms", type=int, default=6)
    s.add_argument("--frames", type=int, default=150)
    s.add_argument("--width", type=int, default=320)
    s.add_argument("--height", type=int, default=240)
    s.set_defaults(func=_scan_synth)
    c = ss.add_parser("check", help="validate a scan and draw it top-down")
    c.add_argument("scan", help="scan directory")
    c.add_argument(
        "--format", default="auto", help="native, replica, scannet, matterport3d or auto"
    )
    c.add_argument("--regions", default=None, help="a separate regions.json")
    c.add_argument(
        "--png",
        default=None,
        help="where to write the top-down PNG (default: <scan>/check_topdown.png)",
    )
    c.add_argument("--no-png", action="store_true")
    c.add_argument("--max-frames", type=int, default=60)
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=_scan_check)


REGISTRARS: list[Callable[[argparse._SubParsersAction], None]] = [_add_scan]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="topofield", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    for register in REGISTRARS:
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except TopoFieldError as exc:
        print(f"topofield: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("topofield: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
