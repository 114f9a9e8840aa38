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

from topofield.errors import InputError, TopoFieldError

__all__ = ["main"]

Handler = Callable[[argparse.Namespace], int]


def _scan_synth(args: argparse.Namespace) -> int:
    import time

    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    given = {
        k: getattr(args, k)
        for k in ("rooms", "frames", "width", "height")
        if getattr(args, k) is not None
    }
    try:
        cfg = SyntheticConfig.preset(args.preset, seed=args.seed, **given)
    except ValueError as exc:
        raise InputError(f"scan synth: {exc}") from exc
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


def _bag_options(args: argparse.Namespace) -> dict[str, object]:
    """The rosbag reader's options given on the command line (others keep their defaults)."""
    names = {
        "color_topic": "color_topic",
        "depth_topic": "depth_topic",
        "info_topic": "info_topic",
        "pose_topic": "pose_topic",
        "frame": "fixed_frame",
        "camera_frame": "camera_frame",
        "pair_tolerance": "pair_tolerance",
        "min_interval": "min_interval",
        "min_translation": "min_translation",
        "min_rotation": "min_rotation_deg",
        "max_frames": "max_frames",
    }
    return {
        opt: getattr(args, arg)
        for arg, opt in names.items()
        if getattr(args, arg, None) is not None
    }


def _add_bag_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("ROS bags (see `topofield scan topics BAG`)")
    g.add_argument("--color-topic", default=None, help="sensor_msgs/Image or CompressedImage")
    g.add_argument("--depth-topic", default=None, help="depth registered to the colour camera")
    g.add_argument("--info-topic", default=None, help="sensor_msgs/CameraInfo of that camera")
    g.add_argument("--pose-topic", default=None, help="optional PoseStamped / Odometry topic")
    g.add_argument("--frame", default=None, help="fixed TF frame of the poses (default: map)")
    g.add_argument("--camera-frame", default=None, help="default: the depth images' frame_id")
    g.add_argument("--pair-tolerance", type=float, default=None, help="seconds (default 0.02)")
    g.add_argument("--min-interval", type=float, default=None, help="seconds between frames")
    g.add_argument("--min-translation", type=float, default=None, help="metres between frames")
    g.add_argument("--min-rotation", type=float, default=None, help="degrees between frames")
    g.add_argument("--max-frames", type=int, default=None)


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


def _room_types(value: str | None) -> tuple[str, ...] | None:
    """``--room-types``: a comma-separated list, or a text file of one room type a line."""
    from topofield.errors import InputError

    if value is None:
        return None
    path = Path(value)
    if path.is_file():
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"{value}: cannot read room types (one per line): {exc}") from exc
        names = [line.strip() for line in text.splitlines() if line.strip()]
    else:
        names = [n.strip() for n in value.split(",") if n.strip()]
    if not names:
        raise InputError(f"--room-types {value!r} names no room type")
    return tuple(names)


def _add_detector_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--detector-model",
        default=None,
        help="open-vocabulary detector: FAMILY=DIR|HUB_ID (family owlv2, owlvit or "
        "grounding-dino; a hub id must be in the local cache), or DIR|HUB_ID with --detector "
        "FAMILY; nothing is downloaded",
    )
    p.add_argument(
        "--vocabulary",
        default="default",
        help="object classes to detect: 'default' (the shipped indoor vocabulary) or a text "
        "file, one class a line",
    )


def _detector_config(args: argparse.Namespace, targets) -> None:
    """--detector-model and --vocabulary into the target config; a bad vocabulary file fails
    here, before anything is built."""
    from topofield.perception.choice import AUTO, OPEN_VOCABULARY
    from topofield.perception.vocabulary import load_vocabulary

    load_vocabulary(args.vocabulary)  # InputError: missing, empty or not text
    targets.vocabulary = args.vocabulary
    spec = args.detector_model
    if not spec:
        return
    family, sep, model = spec.partition("=")
    if sep and family in OPEN_VOCABULARY:
        if args.detector not in (AUTO, family):
            raise InputError(f"--detector-model {spec!r} is a {family} model, not {args.detector}")
        if args.detector == AUTO:
            targets.detector_options = {"family": family, "model": model}
        else:
            targets.detector_options = {"model": model}
    elif args.detector in OPEN_VOCABULARY:
        targets.detector_options = {"model": spec}
    else:
        raise InputError(
            f"--detector-model {spec!r}: say which family it is (owlv2=DIR, owlvit=DIR, "
            "grounding-dino=DIR) or pass --detector owlv2|owlvit|grounding-dino"
        )


def _layout_config(args: argparse.Namespace, source: str):
    from topofield.rooms import LayoutConfig, NamingConfig

    types = _room_types(getattr(args, "room_types", None))
    naming = NamingConfig(room_types=types) if types else NamingConfig()
    return LayoutConfig(source=source, naming=naming)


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


def _scan_regions(args: argparse.Namespace) -> int:
    from topofield.evaluation.rooms import evaluate_layout
    from topofield.perception.pool import DEFAULT_POOL
    from topofield.rooms import propose_regions
    from topofield.rooms.render import render_layout
    from topofield.scan.formats import open_scan
    from topofield.targets.config import TargetConfig

    scan = open_scan(args.scan, format=args.format)
    targets = TargetConfig(detector=args.detector, image_encoder=args.image_encoder)
    if args.clip_model:
        targets.image_encoder_options = {"model": args.clip_model}
    _detector_config(args, targets)
    from topofield.perception.choice import choose_detector

    chosen = choose_detector(scan, targets.detector, targets.detector_options)
    targets.detector, targets.detector_options = chosen.name, chosen.options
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
    out = Path(args.out) if args.out else Path(args.scan) / "regions.proposed.json"
    proposal.layout.save(out)
    report: dict[str, object] = {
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
    for room in report["rooms"]:  # type: ignore[attr-defined]
        print(
            f"  [{room['id']}] {room['label']} ({room['method']}, confidence "
            f"{room['confidence']:.2f}, {room['area_m2']} m²)"
        )
    if "against_scan_layout" in report:
        ev = report["against_scan_layout"]
        print(
            f"  against the scan's own layout: mean IoU {ev['mean_iou']:.3f}, worst "  # type: ignore[index]
            f"{ev['worst_iou']:.3f}, {ev['matched']}/{ev['rooms_true']} rooms matched, "  # type: ignore[index]
            f"{ev['extra']} extra, names {ev['name_accuracy']:.2f}"  # type: ignore[index]
        )
    if args.png:
        print(f"picture: {args.png}")
    print(f"edit it if need be, then: topofield build {args.scan} --regions {out} ...")
    return 0


def _add_scan(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scan", help="create and validate scans")
    ss = p.add_subparsers(dest="scan_cmd", required=True)
    s = ss.add_parser("synth", help="generate a synthetic apartment scan (the embedded default)")
    s.add_argument("out", help="output scan directory")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--preset",
        default="default",
        help="default | hard | hard-robot | hard-handheld (SyntheticConfig.preset); "
        "the options below override it",
    )
    s.add_argument("--rooms", type=int, default=None, help="4..8 (default 6)")
    s.add_argument("--frames", type=int, default=None, help="default 150")
    s.add_argument("--width", type=int, default=None, help="default 320 (preset's)")
    s.add_argument("--height", type=int, default=None, help="default 240 (preset's)")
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
    tp = ss.add_parser("topics", help="a ROS bag's topics, their types and message counts")
    tp.add_argument("bag")
    tp.add_argument("--json", action="store_true")
    tp.set_defaults(func=_scan_topics)


DEFAULT_STORE = "store"


def _store_root(args: argparse.Namespace) -> Path:
    """The store folder of ``--store`` / ``$TOPOFIELD_STORE_PATH`` / ``./store``; a file there
    is an error (before any work)."""
    import os

    root = Path(args.store or os.environ.get("TOPOFIELD_STORE_PATH", DEFAULT_STORE))
    if root.exists() and not root.is_dir():
        raise InputError(f"store {root} is a file, not a folder of scenes (--store)")
    return root


def _store(args: argparse.Namespace, create: bool = False):
    """The scene store. Only a command that writes a scene (``create``: build) makes the
    folder; the others refuse a store that is not there, so a mistyped path says so instead of
    leaving an empty store behind."""
    from topofield.store import SceneStore

    root = _store_root(args)
    if not create and not root.is_dir():
        raise InputError(
            f"store {root} does not exist (--store, $TOPOFIELD_STORE_PATH; "
            "`topofield build` makes one)"
        )
    try:
        return SceneStore(root)
    except OSError as exc:
        raise InputError(f"store {root} cannot be used: {exc.strerror or exc}") from exc


def _build(args: argparse.Namespace) -> int:
    import logging

    from tqdm import tqdm

    from topofield.pipeline import BuildConfig, build_scene
    from topofield.scan.formats import open_scan
    from topofield.targets.config import TargetConfig
    from topofield.topomap.validators import ValidatorConfig

    logging.basicConfig(level=logging.WARNING)
    _store_root(args)  # a --store that is a file fails before the scan is read
    options: dict[str, object] = {"intrinsics": args.intrinsics} if args.intrinsics else {}
    options.update(_bag_options(args))
    source = args.regions if args.regions in ("auto", "scan") else "default"
    regions = None if args.regions in ("auto", "scan") else args.regions
    scan = open_scan(args.scan, format=args.format, regions=regions, **options)
    targets = TargetConfig(mode=args.mode, image_encoder=args.image_encoder, detector=args.detector)
    _detector_config(args, targets)
    if args.clip_model:
        targets.image_encoder_options = {"model": args.clip_model}
    if args.text_model:
        targets.text_encoder_options = {"model": args.text_model}
    config = BuildConfig(
        preset=args.preset,
        targets=targets,
        max_seconds=args.max_seconds,
        validator=ValidatorConfig(args.validator, args.llm_url, args.llm_model),
        device=args.device,
        evaluate=not args.no_eval,
        layout=_layout_config(args, source),
    )
    bar = tqdm(total=100, desc=f"build {args.scene_id}", unit="%", disable=args.quiet)
    state = {"stage": ""}

    def progress(stage: str, frac: float) -> bool:
        if stage != state["stage"]:
            state["stage"] = stage
            bar.set_postfix_str(stage)
        bar.update(int(frac * 100) - bar.n)
        return True

    res = build_scene(scan, args.scene_id, _store(args, create=True), config, progress=progress)
    bar.close()
    ev = res.metrics.get("evaluation", {})
    print(
        f"built scene {args.scene_id} ({args.mode}, preset {args.preset}) in {res.timings['total'] - res.timings.get('evaluate', 0.0):.1f} s: "
        f"{res.metrics['targets']['points']} target points, {res.metrics['train']['samples_per_second']:.0f} samples/s, "
        f"{res.metrics['topomap']['vertices']} map vertices; bundle {res.bundle.size_bytes / 1e6:.1f} MB at {res.bundle.path}"
    )
    det = res.metrics.get("detector")
    if det:
        print(f"  detector {det['chosen']} ({det['reason']})")
    lay = res.metrics.get("layout")
    if lay:
        names = ", ".join(f"{n['label']} ({n['method']})" for n in lay["names"])
        print(f"  proposed {lay['rooms']} rooms: {names}")
    if ev:
        print(f"  held-out region accuracy {ev.get('region_accuracy', float('nan')):.3f}")
        if "layout" in ev:
            le = ev["layout"]
            print(
                f"  proposed layout vs the scan's: mean IoU {le['mean_iou']:.3f}, worst "
                f"{le['worst_iou']:.3f}, {le['matched']}/{le['rooms_true']} rooms, "
                f"{le['extra']} extra, names {le['name_accuracy']:.2f}"
            )
    return 0


def _eval(args: argparse.Namespace) -> int:
    from topofield.evaluation.report import evaluate_built_scene, markdown_tables
    from topofield.scan.formats import open_scan
    from topofield.scene import Scene

    store = _store(args)
    truth = open_scan(args.truth) if args.truth else None
    results = []
    for sid in args.scene_id:
        scene = Scene.load(store, sid)
        m = scene.manifest
        ev = evaluate_built_scene(scene, truth)
        results.append({"scene_id": sid, "mode": m.mode, "build_seconds": m.build_seconds, **ev})
    if args.json:
        print(json.dumps(results[0] if len(results) == 1 else results, indent=1, default=float))
    else:
        print(markdown_tables(results))
    return 0


def _update(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from topofield.scan.formats import open_scan
    from topofield.topomap.validators import ValidatorConfig
    from topofield.update import SceneUpdateConfig, update_scene

    frames_scan = open_scan(args.frames, format=args.format)
    validator = ValidatorConfig(args.validator, args.llm_url, args.llm_model)
    config = SceneUpdateConfig(validator=validator, device=args.device)
    with tqdm(
        total=len(frames_scan),
        desc=f"update {args.scene_id}",
        unit="frame",
        disable=args.quiet or args.json,
    ) as bar:
        result = update_scene(
            _store(args),
            args.scene_id,
            frames_scan.frames(range(len(frames_scan))),
            config,
            labels=frames_scan.instance_table,
            progress=lambda done: bar.update(done - bar.n),
        )
    summary = result.summary()
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        r = result.report
        print(
            f"updated scene {args.scene_id} with {r.frames} frames: bundle revision "
            f"{summary['revision']}, map revision {r.revision}; {len(r.new_vertices)} new "
            f"objects, {len(r.observed_vertices)} seen again, {len(r.grown_regions)} regions "
            f"grown, {len(r.edges_added)} edges added, {len(r.edges_removed)} removed, "
            f"{r.pending_candidates} candidates pending"
        )
    return 0


def _parse_xyz(values: list[str]) -> list[list[float]]:
    try:
        nums = [float(v) for v in values]
    except ValueError as exc:
        raise InputError(f"give points as X Y Z numbers ({exc})") from None
    if len(nums) % 3 or not nums:
        raise InputError(f"give points as X Y Z triples ({len(nums)} numbers given)")
    return [nums[i : i + 3] for i in range(0, len(nums), 3)]


def _query(args: argparse.Namespace) -> int:
    from topofield.io import read_rgb
    from topofield.scene import Scene

    pts = _parse_xyz(args.args) if args.kind == "region" else []
    if args.kind != "region" and len(args.args) != 1:
        raise InputError(f"query {args.kind} takes one argument, got {len(args.args)}")
    scene = Scene.load(_store(args), args.scene_id)
    q = scene.query
    if args.kind == "region":
        pred = q.regions(pts)
        rows = [
            {
                "point": p,
                "region": pred.label[i],
                "scores": dict(
                    zip(pred.labels, pred.probabilities[i].round(4).tolist(), strict=True)
                ),
            }
            for i, p in enumerate(pts)
        ]
        if args.json:
            print(json.dumps(rows, indent=1))
        else:
            for r in rows:
                print(f"{r['point']}: {r['region']}")
        return 0
    if args.kind == "text":
        loc = q.localize_text(args.args[0], with_heatmap=bool(args.png))
    else:
        loc = q.localize_image(read_rgb(Path(args.args[0])), with_heatmap=bool(args.png))
    out = {
        "query": loc.query,
        "view_region": loc.view_region,
        "clusters": [c.to_dict() for c in loc.clusters],
        "top_points": loc.points[:10].round(3).tolist(),
    }
    if args.png and loc.heatmap is not None:
        loc.heatmap.save_png(args.png, loc.points, title=f"{args.kind}: {loc.query}")
        out["png"] = args.png
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        if loc.view_region:
            print(f"view region: {loc.view_region}")
        for i, c in enumerate(loc.clusters):
            print(
                f"#{i + 1} {c.region or '?'}: centre {[round(v, 2) for v in c.center.tolist()]}, score {c.score:.3f}, {c.n_points} points"
            )
        if args.png:
            print(f"heatmap: {args.png}")
    return 0


def _map(args: argparse.Namespace) -> int:
    from topofield.scene import Scene
    from topofield.topomap import render_topomap

    scene = Scene.load(_store(args), args.scene_id)
    if scene.topomap is None:
        raise InputError(f"scene {args.scene_id} has no map")
    if args.png:
        render_topomap(
            scene.topomap, args.png, scene.occupancy, title=f"{args.scene_id}: topometric map"
        )
    if args.json:
        print(scene.topomap.to_json())
    elif args.node_link:
        print(json.dumps(scene.topomap.to_node_link(), indent=1))
    else:
        c = scene.topomap.counts()
        print(
            f"scene {args.scene_id} map revision {scene.topomap.meta.revision}: {c['region']} regions, "
            f"{c['entrance']} entrances, {c['object']} objects; {c['edges']} edges "
            f"({c['object_region']} object-region, {c['object_object']} object-object, "
            f"{c['region_region']} region-region, {c['region_entrance']} region-entrance)"
        )
        for v in scene.topomap.regions():
            objs = ", ".join(o.class_name for o in scene.topomap.objects_in_region(v.id))
            print(f"  [{v.id}] {v.class_name}: {objs or 'no objects'}")
        if args.png:
            print(f"picture: {args.png}")
    return 0


def _parse_place(text: str) -> object:
    """'X,Y,Z' -> position, an integer -> vertex id, anything else -> text."""
    parts = text.split(",")
    if len(parts) in (2, 3):
        try:
            return tuple(float(p) for p in parts)
        except ValueError:
            pass
    if text.strip().isdigit():
        return int(text)
    return text


def _plan(args: argparse.Namespace) -> int:
    from topofield.errors import PlanningError
    from topofield.scene import Scene
    from topofield.topomap import render_topomap

    scene = Scene.load(_store(args), args.scene_id)
    goal = _parse_place(args.to)
    if isinstance(goal, tuple):
        raise InputError("--to takes a vertex id or a text, not a position")
    try:
        result = scene.planner().plan(_parse_place(args.start), goal)
    except PlanningError as exc:
        print(f"topofield: no path ({exc.reason}): {exc}", file=sys.stderr)
        return 1
    if args.png:
        render_topomap(
            scene.topomap,
            args.png,
            scene.occupancy,
            plan=result,
            title=f"{args.start} -> {args.to}",
        )
    if args.json:
        print(json.dumps(result.to_dict(), indent=1, default=float))
    else:
        route = " -> ".join(f"{s.class_name}[{s.id}]" for s in result.route)
        print(f"route: {route}")
        print(f"{len(result.waypoints)} waypoints, {result.length:.2f} m")
        regions = [w.region for w in result.waypoints]
        print("regions along the way: " + " -> ".join(r or "?" for r in dict.fromkeys(regions)))
        if args.png:
            print(f"picture: {args.png}")
    return 0


def _add_library_commands(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("build", help="targets -> field -> index -> map, saved as a scene bundle")
    b.add_argument("scan")
    b.add_argument("--scene-id", required=True)
    b.add_argument(
        "--store",
        default=None,
        help="scene store directory (default $TOPOFIELD_STORE_PATH or ./store)",
    )
    b.add_argument("--preset", default="cpu", choices=["cpu", "paper"])
    b.add_argument("--mode", default="topofield", choices=["topofield", "clipfield"])
    b.add_argument("--format", default="auto")
    b.add_argument(
        "--regions",
        default=None,
        help="a separately drawn regions.json, 'auto' (rooms proposed from the depth, see "
        "`topofield scan regions`) or 'scan' (the scan's own, an error without one); default: "
        "the scan's layout when it has one, else auto",
    )
    b.add_argument(
        "--room-types", default=None, help="room names for auto regions: comma list or file"
    )
    b.add_argument("--intrinsics", default=None, help="intrinsics JSON (Replica scans carry none)")
    b.add_argument("--image-encoder", default="appearance", choices=["appearance", "clip"])
    b.add_argument(
        "--detector",
        default="auto",
        help="object detector by registry name: auto (default: annotations when the scan has "
        "instance masks, else the --detector-model open-vocabulary model, else geometric), "
        "annotations (the scan's instance masks), geometric (weight-free, from depth), owlv2, "
        "owlvit, grounding-dino (with --detector-model), none (regions only) or a plugin's",
    )
    _add_detector_arguments(b)
    b.add_argument(
        "--clip-model", default=None, help="CLIP directory or hub id (with --image-encoder clip)"
    )
    b.add_argument("--text-model", default=None, help="sentence-transformers directory or hub id")
    b.add_argument("--validator", default="prior", choices=["prior", "llm"])
    b.add_argument("--llm-url", default=None)
    b.add_argument("--llm-model", default=None)
    b.add_argument("--max-seconds", type=float, default=None, help="training time budget")
    b.add_argument("--device", default="cpu")
    b.add_argument("--no-eval", action="store_true")
    b.add_argument("--quiet", action="store_true")
    _add_bag_arguments(b)
    b.set_defaults(func=_build)

    u = sub.add_parser(
        "update", help="fold new posed RGB-D frames (a scan folder) into a built scene's map"
    )
    u.add_argument("scene_id")
    u.add_argument("frames", help="a scan folder of the new frames (any format `build` reads)")
    u.add_argument("--store", default=None)
    u.add_argument("--format", default="auto")
    u.add_argument("--validator", default="prior", choices=["prior", "llm"])
    u.add_argument("--llm-url", default=None)
    u.add_argument("--llm-model", default=None)
    u.add_argument("--device", default="cpu")
    u.add_argument("--json", action="store_true", help="print what changed as JSON")
    u.add_argument("--quiet", action="store_true")
    u.set_defaults(func=_update)

    e = sub.add_parser("eval", help="the paper's metrics of built scenes, side by side")
    e.add_argument("scene_id", nargs="+")
    e.add_argument("--store", default=None)
    e.add_argument(
        "--truth",
        default=None,
        help="the scan with its answers (drawn regions, instance masks, entrances), when the "
        "scenes were built from a copy without them (`topofield scan withhold`)",
    )
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=_eval)

    q = sub.add_parser("query", help='ask a built scene: region X Y Z ..., text "...", image PATH')
    q.add_argument("scene_id")
    q.add_argument("kind", choices=["region", "text", "image"])
    q.add_argument("args", nargs="+")
    q.add_argument("--store", default=None)
    q.add_argument("--json", action="store_true")
    q.add_argument("--png", default=None, help="write the top-down heatmap here")
    q.set_defaults(func=_query)

    mp = sub.add_parser("map", help="the scene's topometric map: summary, JSON or picture")
    mp.add_argument("scene_id")
    mp.add_argument("--store", default=None)
    mp.add_argument("--json", action="store_true", help="our topomap JSON")
    mp.add_argument("--node-link", action="store_true", help="networkx node-link JSON")
    mp.add_argument("--png", default=None, help="write a top-down picture here")
    mp.set_defaults(func=_map)

    pl = sub.add_parser("plan", help="plan a route: --from X,Y,Z|VERTEX|TEXT --to VERTEX|TEXT")
    pl.add_argument("scene_id")
    pl.add_argument("--from", dest="start", required=True)
    pl.add_argument("--to", required=True)
    pl.add_argument("--store", default=None)
    pl.add_argument("--json", action="store_true")
    pl.add_argument("--png", default=None, help="draw the route on the map")
    pl.set_defaults(func=_plan)


REGISTRARS: list[Callable[[argparse._SubParsersAction], None]] = [_add_scan, _add_library_commands]

PLUGIN_GROUP = "topofield.cli"
"""Entry-point group of extra subcommand registrars (the service adds ``serve`` and ``demo``):
each entry point is a function ``register(subparsers)``."""


def _plugin_registrars() -> list[Callable[[argparse._SubParsersAction], None]]:
    from importlib.metadata import entry_points

    out = []
    for ep in sorted(entry_points(group=PLUGIN_GROUP), key=lambda e: e.name):
        try:
            out.append(ep.load())
        except Exception as exc:  # a broken plugin must not break the core commands
            print(f"topofield: warning: cannot load CLI plugin {ep.name!r}: {exc}", file=sys.stderr)
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="topofield", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    for register in [*REGISTRARS, *_plugin_registrars()]:
        register(sub)
    return parser


def _one_line(exc: BaseException) -> str:
    """An error as one line (a multi-line message is joined with "; ")."""
    text = str(exc) or type(exc).__name__
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


def main(argv: Sequence[str] | None = None) -> int:
    from topofield.runtime import configure_threads

    configure_threads()  # before anything loads numpy
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except TopoFieldError as exc:
        print(f"topofield: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # a path given on the command line: missing, a folder, no access
        print(f"topofield: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("topofield: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
