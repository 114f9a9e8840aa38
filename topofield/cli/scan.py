"""``topofield scan synth|check|import|topics|regions|withhold|slice|replay``: create and validate
scans, and send one to a running service as a robot stream."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from topofield.errors import InputError

if TYPE_CHECKING:  # the commands import the library when they run (a fast --help)
    from topofield.cli.options import Subparsers

from topofield.cli.options import (
    _add_bag_arguments,
    _add_detector_arguments,
    _bag_options,
    _layout_config,
    _target_config,
)

BUILDING_ROOMS = 5
"""Rooms per storey of ``scan synth --floors 2|3`` (the hallway with the stairs included)."""
BUILDING_FRAMES_PER_FLOOR = 125
"""Frames per storey of ``scan synth --floors 2|3``."""


def _scan_synth(args: argparse.Namespace) -> int:
    import time

    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    given = {
        k: getattr(args, k)
        for k in ("rooms", "frames", "width", "height", "depth_noise", "pose_drift", "floors")
        if getattr(args, k) is not None
    }
    if given.get("floors", 1) > 1:  # a small building unless told otherwise
        given.setdefault("rooms", BUILDING_ROOMS)
        given.setdefault("frames", BUILDING_FRAMES_PER_FLOOR * given["floors"])
    try:
        cfg = SyntheticConfig.preset(args.preset, seed=args.seed, **given)
    except ValueError as exc:
        raise InputError(f"scan synth: {exc}") from exc
    t0 = time.perf_counter()
    out = write_synthetic_scan(Path(args.out), cfg)
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    rooms = (
        f"{cfg.rooms} rooms" if cfg.floors == 1 else f"{cfg.floors} storeys of {cfg.rooms} rooms"
    )
    print(
        f"wrote {out} ({rooms}, {cfg.frames} frames at {cfg.width}x{cfg.height}, "
        f"{size / 1e6:.1f} MB) in {time.perf_counter() - t0:.1f} s"
    )
    return 0


def _scan_check(args: argparse.Namespace) -> int:
    from topofield.scan.check import check_scan
    from topofield.scan.formats import open_scan

    scan = open_scan(args.scan, format=args.format, regions=args.regions)
    src = Path(args.scan)
    # beside the scan, never into it: a check must not change what it checks
    beside = src.parent / f"{src.name.rstrip('/') or 'scan'}.check.png"
    png = None if args.no_png else str(args.png or beside)
    report = check_scan(
        scan,
        max_frames=args.max_frames,
        png=png,
        consistency=not args.no_consistency,
        drift_threshold_m=args.drift_threshold,
    )
    if args.json:
        print(json.dumps(report.to_dict(), indent=1))
    else:
        print(report.to_text())
    return 0 if report.ok else 1


def _scan_refine(args: argparse.Namespace) -> int:
    from topofield.atomic_files import atomic_write_text
    from topofield.poses import refine_poses, require_extra, with_poses
    from topofield.scan.formats import open_scan
    from topofield.scan.formats.native import write_native

    require_extra("gtsam", "small_gicp")  # one clear line before any frame is read
    scan = open_scan(args.scan, format=args.format)
    poses, report = refine_poses(scan)
    out = write_native(with_poses(scan, poses), args.out)
    atomic_write_text(Path(out) / "refine.json", json.dumps(report.to_dict(), indent=1))
    print(report.to_text())
    print(f"wrote {out} (the report: {Path(out) / 'refine.json'})")
    return 0


def _scan_import(args: argparse.Namespace) -> int:
    from topofield.scan.formats import detect_format, open_scan, write_native

    fmt = detect_format(args.source) if args.format == "auto" else args.format
    if fmt == "rosbag":
        from topofield.scan.formats.rosbag import BagImportConfig, import_rosbag
        from topofield.scan.regions import RegionLayout

        cfg = BagImportConfig(**_bag_options(args), progress=not args.quiet)  # type: ignore[arg-type]
        regions = RegionLayout.load(args.regions) if args.regions else None
        rep = import_rosbag(args.source, args.out, cfg, regions)
        print(
            f"wrote {args.out}: {rep.frames} frames ({rep.pairs} colour/depth pairs, "
            f"{rep.without_pose} without a pose) from {rep.color_topic} + {rep.depth_topic}, "
            f"camera {rep.camera_frame} in {rep.fixed_frame}; {rep.frames / max(rep.seconds, 1e-9):.1f} "
            f"frames/s, {rep.bytes_read / 1e6 / max(rep.seconds, 1e-9):.1f} MB/s"
        )
        return 0
    scan = open_scan(args.source, format=fmt, regions=args.regions)
    write_native(scan, args.out)
    print(f"wrote {args.out}: {len(scan)} frames from {fmt} {args.source}")
    return 0


def _scan_topics(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from topofield.scan.formats.rosbag import bag_topics

    topics = bag_topics(args.bag)
    if args.json:
        print(json.dumps([asdict(t) for t in topics], indent=1))
        return 0
    width = max((len(t.topic) for t in topics), default=5)
    for t in topics:
        mark = "" if t.kind == "other" else f"  [{t.kind}]"
        print(f"{t.topic:<{width}}  {t.count:>7}  {t.msgtype}{mark}")
    return 0


def _scan_slice(args: argparse.Namespace) -> int:
    from topofield.scan.slice import parse_frame_range, slice_frames

    start, stop = parse_frame_range(args.frames)
    out, n = slice_frames(args.scan, args.out, start, stop)
    print(f"wrote {out}: {n} frames ({args.frames}) of {args.scan}, with its layout and intrinsics")
    return 0


def _scan_withhold(args: argparse.Namespace) -> int:
    from topofield.scan.withhold import withhold_answers

    what = [w.strip() for w in args.what.split(",") if w.strip()]
    out = withhold_answers(args.scan, args.out, what)
    print(
        f"wrote {out}: frames, poses and intrinsics of {args.scan} without "
        f"{', '.join(what) or 'nothing'} and the map's ground truth; "
        f"evaluate with `topofield eval SCENE --truth {args.scan}`"
    )
    return 0


def _scan_replay(args: argparse.Namespace) -> int:
    import tempfile

    from topofield.scan.formats import detect_format, open_scan

    fmt = detect_format(args.scan) if args.format == "auto" else args.format
    with tempfile.TemporaryDirectory(prefix="topofield-replay-") as tmp:
        if fmt == "rosbag":  # the bag's frames paired and posed as `scan import` does
            from topofield.scan.formats.rosbag import BagImportConfig, import_rosbag

            cfg = BagImportConfig(**_bag_options(args), progress=False)  # type: ignore[arg-type]
            import_rosbag(args.scan, Path(tmp) / "scan", cfg, None)
            scan = open_scan(Path(tmp) / "scan", format="native")
        else:
            scan = open_scan(args.scan, format=fmt)
        return _replay(args, scan)


def _replay(args: argparse.Namespace, scan: Any) -> int:
    import os
    import sys

    from topofield.scan.replay import ReplayFailed, replay_scan

    frames = None
    if args.frames is not None:
        from topofield.scan.slice import parse_frame_range

        start, stop = parse_frame_range(args.frames)
        frames = list(range(len(scan)))[start:stop]
    token = args.token or os.environ.get("TOPOFIELD_API_TOKEN") or None
    n = len(frames) if frames is not None else len(scan)
    print(
        f"replaying {n} frames of {scan.name} to {args.to} scene {args.scene} "
        f"at {args.fps:g} fps x {args.rate:g}, {args.batch} a batch",
        flush=True,
    )
    try:
        report = replay_scan(
            scan,
            args.to,
            args.scene,
            rate=args.rate,
            fps=args.fps,
            batch=args.batch,
            token=token,
            frames=frames,
            on_batch=lambda a: print(a.summary(), flush=True),
        )
    except ReplayFailed as exc:
        print(f"topofield: {exc}", file=sys.stderr)
        return 1
    print(f"sent {report.frames} frames in {len(report.answers)} batches in {report.seconds:.1f} s")
    if args.finish:  # the stream's end: the live scene trains its last steps, writes its bundle
        from topofield.cli.live import LiveRequestFailed, finish_live, summary

        print(f"finishing live scene {args.scene} (its last training steps, then the bundle)")
        try:
            state = finish_live(args.to, args.scene, token)
        except LiveRequestFailed as exc:
            print(f"topofield: {exc}", file=sys.stderr)
            return 1
        print(f"finished {summary(state)}")
    return 0


def layout_scores(ev: dict[str, Any]) -> str:
    """A proposed layout's scores against a drawn one (``evaluate_layout``'s) in one line."""
    return (
        f"mean IoU {ev['mean_iou']:.3f}, worst {ev['worst_iou']:.3f}, "
        f"{ev['matched']}/{ev['rooms_true']} rooms matched, {ev['extra']} extra, "
        f"names {ev['name_accuracy']:.2f}"
    )


def _scan_regions(args: argparse.Namespace) -> int:
    from topofield.evaluation.rooms import evaluate_layout
    from topofield.perception.pool import DEFAULT_POOL
    from topofield.rooms import propose_regions
    from topofield.rooms.render import render_layout
    from topofield.scan.formats import open_scan

    scan = open_scan(args.scan, format=args.format)
    targets = _target_config(args)
    from topofield.perception.choice import choose_detector

    chosen = choose_detector(scan, targets.detector, targets.detector_options)
    targets = dataclasses.replace(targets, detector=chosen.name, detector_options=chosen.options)
    enc = DEFAULT_POOL.encoders(targets)
    from topofield.pipeline import prepare_detector

    prepare_detector(enc.detector, scan)
    image = enc.image if getattr(enc.image, "supports_text", False) else None
    llm = None
    if args.llm_url or args.llm_model:
        from topofield.topomap.validators import ValidatorConfig, build_validator

        llm = build_validator(ValidatorConfig("llm", args.llm_url, args.llm_model), enc.text)
    try:
        proposal = propose_regions(
            scan,
            _layout_config(args, "auto"),
            text=enc.text,
            image=image,
            detector=enc.detector,
            llm=llm,
        )
    finally:
        if llm is not None:
            llm.close()  # type: ignore[attr-defined]
    from topofield.scan.folder import PROPOSED_REGIONS_FILE

    out = Path(args.out) if args.out else Path(args.scan) / PROPOSED_REGIONS_FILE
    proposal.layout.save(out)
    report: dict[str, Any] = {
        "regions": str(out),
        "rooms": [
            {
                "id": r.id,
                "label": r.label,
                "method": n.method,
                "confidence": n.confidence,
                "area_m2": round(r.area, 2),
                "objects": n.objects,
                **({"llm": n.llm_reason} if n.llm_reason else {}),
            }
            for r, n in zip(proposal.layout, proposal.names, strict=True)
        ],
    }
    if scan.regions is not None:
        ev = evaluate_layout(proposal.layout, scan.regions)
        report["against_scan_layout"] = {k: v for k, v in ev.items() if k != "pairs"}
    if args.png:
        render_layout(
            proposal.layout,
            args.png,
            proposal.segmentation.grid,
            truth=scan.regions,
            title=f"{scan.name}: proposed rooms",
            doors=proposal.segmentation.doors,
        )
        report["png"] = args.png
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"proposed {len(proposal.layout)} rooms -> {out}")
    for room in report["rooms"]:
        print(
            f"  [{room['id']}] {room['label']} ({room['method']}, confidence "
            f"{room['confidence']:.2f}, {room['area_m2']} m²)"
        )
    if "against_scan_layout" in report:
        print(f"  against the scan's own layout: {layout_scores(report['against_scan_layout'])}")
    if args.png:
        print(f"picture: {args.png}")
    print(f"edit it if need be, then: topofield build {args.scan} --regions {out} ...")
    return 0


def _add_scan(sub: Subparsers) -> None:
    p = sub.add_parser("scan", help="create and validate scans")
    ss = p.add_subparsers(dest="scan_cmd", required=True)
    _add_scan_synth(ss)
    _add_scan_check(ss)
    _add_scan_import(ss)
    _add_scan_copies(ss)
    _add_scan_replay(ss)


def _add_scan_synth(ss: Subparsers) -> None:
    """``scan synth``."""
    s = ss.add_parser("synth", help="generate a synthetic apartment scan (the embedded default)")
    s.add_argument("out", help="output scan directory")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--preset",
        default="default",
        help="default | hard | hard-robot | hard-handheld (SyntheticConfig.preset); "
        "the options below override it",
    )
    s.add_argument(
        "--rooms",
        type=int,
        default=None,
        help="4..40 (default 6; beyond 8 the rest are offices; per storey of a building: 5)",
    )
    s.add_argument(
        "--frames", type=int, default=None, help="default 150 (a building: 125 per storey)"
    )
    s.add_argument(
        "--floors",
        type=int,
        default=None,
        help="1..3 storeys (default 1, the apartment); 2 or 3: a building, a straight flight "
        "of stairs between storeys, the camera walking up it; floors.json beside the scan",
    )
    s.add_argument("--width", type=int, default=None, help="default 320 (preset's)")
    s.add_argument("--height", type=int, default=None, help="default 240 (preset's)")
    s.add_argument(
        "--depth-noise",
        type=float,
        default=None,
        help="K: depth noise sigma = K*(1.2 mm + 1.9 mm (z-0.4)^2) and 5-10%% dropout (default 0)",
    )
    s.add_argument(
        "--pose-drift",
        type=float,
        default=None,
        help="odometry drift of the recorded poses, fraction of the distance travelled "
        "(0.01: ~1%%); the exact poses go to poses_exact.txt (default 0)",
    )
    s.set_defaults(func=_scan_synth)


def _add_scan_check(ss: Subparsers) -> None:
    """``scan check`` and ``scan refine``: a scan's consistency, and the fix for drifting poses."""
    c = ss.add_parser("check", help="validate a scan and draw it top-down")
    c.add_argument("scan", help="scan directory")
    c.add_argument(
        "--format", default="auto", help="native, replica, scannet, matterport3d or auto"
    )
    c.add_argument("--regions", default=None, help="a separate regions.json")
    c.add_argument(
        "--png",
        default=None,
        help="where to write the top-down PNG (default: beside the scan, <scan>.check.png)",
    )
    c.add_argument("--no-png", action="store_true")
    c.add_argument("--max-frames", type=int, default=60)
    c.add_argument("--json", action="store_true")
    c.add_argument(
        "--no-consistency",
        action="store_true",
        help="skip the global pose consistency at revisits (GICP of frames far apart in time)",
    )
    c.add_argument(
        "--drift-threshold",
        type=float,
        default=None,
        help="revisit disagreement, metres, above which the poses are reported drifting "
        "(default 0.15)",
    )
    c.set_defaults(func=_scan_check)
    rf = ss.add_parser(
        "refine",
        help="refine a scan's poses (frame-to-frame GICP, loop closures, pose graph) into OUT",
    )
    rf.add_argument("scan")
    rf.add_argument("out", help="output native scan directory (with refine.json, the report)")
    rf.add_argument("--format", default="auto")
    rf.set_defaults(func=_scan_refine)


def _add_scan_import(ss: Subparsers) -> None:
    """``scan import`` and ``scan regions``: other formats in, rooms proposed."""
    im = ss.add_parser(
        "import", help="write a ROS bag, Record3D .r3d or dataset scan as a native scan"
    )
    im.add_argument(
        "source", help="a .bag / .mcap file, ROS 2 bag directory, .r3d or scan directory"
    )
    im.add_argument("out", help="output native scan directory")
    im.add_argument("--format", default="auto")
    im.add_argument("--regions", default=None, help="a regions.json to store with the scan")
    im.add_argument("--quiet", action="store_true")
    _add_bag_arguments(im)
    im.set_defaults(func=_scan_import)
    rg = ss.add_parser(
        "regions", help="propose a region layout from the scan's depth (rooms, named) and draw it"
    )
    rg.add_argument("scan")
    rg.add_argument("--format", default="auto")
    rg.add_argument(
        "--out", default=None, help="where to write it (default <scan>/regions.proposed.json)"
    )
    rg.add_argument("--png", default=None, help="draw the proposed layout here")
    rg.add_argument(
        "--detector", default="auto", help="finds the objects that name the rooms (as in build)"
    )
    _add_detector_arguments(rg)
    rg.add_argument("--image-encoder", default="appearance", choices=["appearance", "clip"])
    rg.add_argument("--clip-model", default=None)
    rg.add_argument(
        "--room-types", default=None, help="room names: comma-separated, or a file (one a line)"
    )
    rg.add_argument(
        "--llm-url", default=None, help="an OpenAI-compatible server that names the rooms too"
    )
    rg.add_argument("--llm-model", default=None)
    rg.add_argument("--json", action="store_true")
    rg.set_defaults(func=_scan_regions)


def _add_scan_copies(ss: Subparsers) -> None:
    """``scan withhold``, ``scan slice`` and ``scan topics``: copies of a scan, and what a bag holds."""
    wh = ss.add_parser(
        "withhold",
        help="copy a scan without its answers (regions, instance masks, map ground truth)",
    )
    wh.add_argument("scan")
    wh.add_argument("out")
    wh.add_argument(
        "--what",
        default="regions,instances",
        help="answers to leave out, comma-separated: regions, instances (default both); "
        "the map's ground truth (entrances, occupancy) is always left out",
    )
    wh.set_defaults(func=_scan_withhold)
    sl = ss.add_parser(
        "slice",
        help="copy a stretch of a scan's walk (frames START:STOP) as a scan of its own, e.g. "
        "the new frames for `topofield update`",
    )
    sl.add_argument("scan", help="a native scan directory")
    sl.add_argument("out", help="the new scan directory (must not exist)")
    sl.add_argument(
        "--frames",
        required=True,
        help="START:STOP in walk order, as a Python slice: 0:75, 75: (to the end), -20:",
    )
    sl.set_defaults(func=_scan_slice)
    tp = ss.add_parser("topics", help="a ROS bag's topics, their types and message counts")
    tp.add_argument("bag")
    tp.add_argument("--json", action="store_true")
    tp.set_defaults(func=_scan_topics)


def _add_scan_replay(ss: Subparsers) -> None:
    """``scan replay``: a recorded scan streamed to a running service."""
    from topofield.scan.replay import DEFAULT_FPS

    rp = ss.add_parser(
        "replay",
        help="send a recorded scan's frames to a running service (POST .../frames) at its pace",
    )
    rp.add_argument("scan", help="a scan directory, .bag / .mcap file or ROS 2 bag directory")
    rp.add_argument(
        "--to", required=True, help="the service's base URL, e.g. http://127.0.0.1:8000"
    )
    rp.add_argument(
        "--scene", required=True, help="the scene to feed (a live scene, or a built one to update)"
    )
    rp.add_argument(
        "--rate", type=float, default=1.0, help="times the recorded pace (2: twice as fast)"
    )
    rp.add_argument(
        "--fps",
        type=float,
        default=DEFAULT_FPS,
        help=f"frames per second of the recording (scans keep no timestamps; default {DEFAULT_FPS:g})",
    )
    rp.add_argument("--batch", type=int, default=4, help="frames per request (1..256, default 4)")
    rp.add_argument(
        "--token", default=None, help="the service's API token (default: $TOPOFIELD_API_TOKEN)"
    )
    rp.add_argument("--frames", default=None, help="START:STOP, only these frames (as in slice)")
    rp.add_argument(
        "--finish",
        action="store_true",
        help="finish the live scene after the last frame (POST .../finish: its bundle)",
    )
    rp.add_argument("--format", default="auto")
    _add_bag_arguments(rp)
    rp.set_defaults(func=_scan_replay)
