"""``topofield eval|query|map|plan``: ask built scenes."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from topofield.errors import InputError

if TYPE_CHECKING:  # the commands import the library when they run (a fast --help)
    from topofield.cli.options import Subparsers
    from topofield.scene import Scene

from topofield.cli.options import _store


def _eval(args: argparse.Namespace) -> int:
    from topofield.evaluation.report import evaluate_built_scene, markdown_tables
    from topofield.scan.formats import open_scan
    from topofield.scene import Scene

    store = _store(args)
    truth = open_scan(args.truth) if args.truth else None
    results = []
    from tqdm import tqdm

    from topofield.evaluation.report import EVAL_STEPS

    for sid in args.scene_id:
        scene = Scene.load(store, sid, defer_encoders=True)
        m = scene.manifest
        # progress on stderr, one step per metric family (stdout stays the tables / JSON)
        with tqdm(total=len(EVAL_STEPS), desc=f"eval {sid}", disable=args.quiet) as bar:

            def step(name: str, bar: tqdm = bar) -> None:
                bar.set_postfix_str(name)
                bar.update(EVAL_STEPS.index(name) + 1 - bar.n)

            ev = evaluate_built_scene(scene, truth, progress=step)
            bar.update(bar.total - bar.n)
        results.append({"scene_id": sid, "mode": m.mode, "build_seconds": m.build_seconds, **ev})
    if args.json:
        print(json.dumps(results[0] if len(results) == 1 else results, indent=1, default=float))
    else:
        print(markdown_tables(results))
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
    import numpy as np

    from topofield.image_files import read_rgb
    from topofield.scene import Scene

    pts = _parse_xyz(args.args) if args.kind == "region" else []
    if args.kind != "region" and len(args.args) != 1:
        raise InputError(f"query {args.kind} takes one argument, got {len(args.args)}")
    scene = Scene.load(_store(args), args.scene_id, defer_encoders=True)
    q = scene.query
    if args.kind == "region":
        pred = q.regions(np.asarray(pts, dtype=np.float64))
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
        loc = scene.localize_text(args.args[0], with_heatmap=bool(args.png))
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

    scene = Scene.load(_store(args), args.scene_id, defer_encoders=True)
    if scene.topomap is None:
        raise InputError(f"scene {args.scene_id} has no map")
    pictures = _pictures(scene, args.png, args.floor)
    for k, path in pictures:
        render_topomap(
            scene.topomap,
            path,
            scene.occupancy if k is None else scene.occupancy_of(k),
            title=f"{args.scene_id}: topometric map" + ("" if k is None else f", floor {k + 1}"),
            floor=k,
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
        for _, path in pictures:
            print(f"picture: {path}")
    return 0


def _pictures(scene: Scene, png: str | None, floor: int | None) -> list[tuple[int | None, Path]]:
    """Where the pictures of ``--png`` go: the one file for a scene of one storey (or the storey
    ``--floor`` names: 0 the lowest), else one per storey, ``<stem>.floor<k>.png`` beside it."""
    if not png:
        return []
    if floor is not None:
        scene.occupancy_of(floor)  # InputError naming the storeys there are
        return [(floor, Path(png))]
    if scene.floor_count < 2:
        return [(None, Path(png))]
    p = Path(png)
    return [
        (k, p.with_name(f"{p.stem}.floor{k}{p.suffix or '.png'}")) for k in range(scene.floor_count)
    ]


def _parse_place(text: str) -> tuple[float, ...] | int | str:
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
    from topofield.scene import Scene
    from topofield.topomap import render_topomap

    scene = Scene.load(_store(args), args.scene_id, defer_encoders=True)
    goal = _parse_place(args.to)
    if isinstance(goal, tuple):
        raise InputError("--to takes a vertex id or a text, not a position")
    # no route raises PlanningError: exit 1, or 2 for a --from / --to naming nothing in the map
    result = scene.planner().plan(_parse_place(args.start), goal)
    topomap = scene.topomap  # (it has one: the planner plans on it)
    pictures = _pictures(scene, args.png, args.floor) if topomap is not None else []
    if scene.floor_count > 1 and args.floor is None:  # only the storeys the route visits
        on_route = {w.floor or 0 for w in result.waypoints}
        pictures = [(k, path) for k, path in pictures if k in on_route]
    for k, path in pictures:
        assert topomap is not None
        render_topomap(
            topomap,
            path,
            scene.occupancy if k is None else scene.occupancy_of(k),
            plan=result,
            title=f"{args.start} -> {args.to}" + ("" if k is None else f" (floor {k + 1})"),
            floor=k,
        )
    if args.json:
        print(json.dumps(result.to_dict(), indent=1, default=float))
    else:
        route = " -> ".join(f"{s.class_name}[{s.id}]" for s in result.route)
        print(f"route: {route}")
        print(f"{len(result.waypoints)} waypoints, {result.length:.2f} m")
        regions = [w.region for w in result.waypoints]
        print("regions along the way: " + " -> ".join(r or "?" for r in dict.fromkeys(regions)))
        if any(w.floor is not None for w in result.waypoints):  # a building
            from topofield.topomap.storeys import floor_name

            storeys = [
                "stairs" if w.stairs is not None else floor_name(w.floor or 0)
                for w in result.waypoints
            ]
            runs = [k for i, k in enumerate(storeys) if i == 0 or storeys[i - 1] != k]
            print("floors along the way: " + " -> ".join(runs))
        for _, path in pictures:
            print(f"picture: {path}")
    return 0


def register(sub: Subparsers) -> None:
    """Add ``eval``, ``query``, ``map`` and ``plan``."""
    e = sub.add_parser("eval", help="the paper's metrics of built scenes, side by side")
    e.add_argument("scene_id", nargs="+")
    e.add_argument("--store", default=None)
    e.add_argument(
        "--truth",
        default=None,
        help="the scan with its answers (drawn regions, instance masks, entrances), when the "
        "scenes were built from a copy without them (`topofield scan withhold`)",
    )
    e.add_argument("--quiet", action="store_true")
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
    mp.add_argument(
        "--png", default=None, help="write a top-down picture here (a building: one per storey)"
    )
    mp.add_argument("--floor", type=int, default=None, help="the storey to draw (0 the lowest)")
    mp.set_defaults(func=_map)

    pl = sub.add_parser("plan", help="plan a route: --from X,Y,Z|VERTEX|TEXT --to VERTEX|TEXT")
    pl.add_argument("scene_id")
    pl.add_argument("--from", dest="start", required=True)
    pl.add_argument("--to", required=True)
    pl.add_argument("--store", default=None)
    pl.add_argument("--json", action="store_true")
    pl.add_argument(
        "--png", default=None, help="draw the route on the map (a building: per storey visited)"
    )
    pl.add_argument("--floor", type=int, default=None, help="the storey to draw (0 the lowest)")
    pl.set_defaults(func=_plan)
