"""``topofield build`` and ``topofield update``: a scene built from a scan, new frames folded into
its map; :func:`build_config_from_args` is the one adapter from the arguments to a
:class:`~topofield.config.build.BuildConfig`.
"""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the commands import the library when they run (a fast --help)
    from topofield.cli.options import Subparsers
    from topofield.config.build import BuildConfig

from topofield.cli.options import (
    _add_bag_arguments,
    _add_detector_arguments,
    _bag_options,
    _layout_config,
    _store,
    _store_root,
    _target_config,
)
from topofield.cli.scan import layout_scores


def build_config_from_args(args: argparse.Namespace) -> BuildConfig:
    """The build config of ``topofield build``'s arguments (the preset's tree, then what the
    arguments change); a bad vocabulary file or detector model fails here."""
    from topofield.config.build import BuildConfig
    from topofield.topomap.validators import ValidatorConfig

    source = args.regions if args.regions in ("auto", "scan") else "default"
    return BuildConfig(
        preset=args.preset,
        targets=_target_config(args, mode=args.mode),
        validator=ValidatorConfig(args.validator, args.llm_url, args.llm_model),
        device=args.device,
        evaluate=not args.no_eval,
        layout=_layout_config(args, source),
        refine_poses=bool(getattr(args, "refine_poses", False)),
    ).with_max_seconds(args.max_seconds)


def _build(args: argparse.Namespace) -> int:
    import logging

    from tqdm import tqdm

    from topofield.pipeline import build_scene
    from topofield.scan.formats import open_scan

    logging.basicConfig(level=logging.WARNING)
    _store_root(args)  # a --store that is a file fails before the scan is read
    options: dict[str, object] = {"intrinsics": args.intrinsics} if args.intrinsics else {}
    options.update(_bag_options(args))
    regions = None if args.regions in ("auto", "scan") else args.regions
    scan = open_scan(args.scan, format=args.format, regions=regions, **options)
    config = build_config_from_args(args)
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
    if "poses" in res.metrics:
        po = res.metrics["poses"]
        print(
            f"  refined poses: {po['loop_closures']} loop closures, cameras moved median "
            f"{po['correction_median_m'] * 100:.1f} cm, at most {po['correction_max_m'] * 100:.1f} cm"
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
            print(f"  proposed layout vs the scan's: {layout_scores(ev['layout'])}")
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


def register(sub: Subparsers) -> None:
    """Add ``build`` and ``update``."""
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
    b.add_argument(
        "--refine-poses",
        action="store_true",
        help="refine drifting poses first (GICP + loop closures + pose graph; [poses] extra)",
    )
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
