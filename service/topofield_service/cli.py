"""``topofield serve`` and ``topofield demo``, registered into the core CLI through the
``topofield.cli`` entry-point group (the core never imports the service).

Imports stay inside the handlers, so that ``topofield --help`` stays quick.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from typing import Any

__all__ = ["DEMO_SCENE", "DEMO_SEED", "demo_examples", "register"]

DEMO_SCENE = "apartment"
"""Scene id of the demo."""
DEMO_SEED = 3
"""Seed of the demo's synthetic apartment (the other sizes are ``SyntheticConfig()``'s)."""


def _quiet_openmp() -> None:
    """Idle OpenMP threads sleep instead of spinning (before torch is imported).

    A service answers many small requests: spinning OpenMP workers (the default) keep both
    cores of a small machine busy after every field evaluation, and the event loop waits for
    them — HTTP p50 of a 1-point query measured 8-17 ms spinning, 4-5 ms passive. Set
    OMP_WAIT_POLICY yourself to override.
    """
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def _settings(args: argparse.Namespace, **more: Any) -> Any:
    from pydantic import ValidationError

    from topofield_service.settings import load_settings

    overrides = {
        "store_path": args.store,
        "host": args.host,
        "port": args.port,
        **more,
    }
    try:
        return load_settings(**overrides)
    except ValidationError as exc:
        found = "; ".join(
            f"{'.'.join(str(x) for x in e['loc']) or 'settings'}: {e['msg']}" for e in exc.errors()
        )
        print(f"topofield: error: invalid settings (TOPOFIELD_* / flags): {found}", file=sys.stderr)
        raise SystemExit(2) from None


def _serve(settings: Any, log_level: str, access_log: bool | None = None) -> int:
    """uvicorn with the service's log config: ``settings.log_format`` (text or JSON lines) for
    every logger, request ids on the lines; the access log (the service's own, with duration
    and request id) when ``access_log``, by default at ``--log-level debug``."""
    import logging.config

    import uvicorn

    from topofield_service.app import create_app
    from topofield_service.logs import log_config

    if access_log is None:
        access_log = log_level == "debug"
    config = log_config(settings.log_format, log_level, access_log)
    logging.config.dictConfig(config)
    uvicorn.run(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        log_level=log_level,
        log_config=config,
        access_log=False,  # the service logs each request itself (RequestMiddleware)
        # open event streams (dashboards) would hold a graceful shutdown up to their time limit
        timeout_graceful_shutdown=10,
    )
    return 0


def _cmd_serve(args: argparse.Namespace) -> int:
    _quiet_openmp()
    more: dict[str, Any] = {}
    if args.zenoh:
        more["zenoh_enabled"] = True
    if args.zenoh_listen:
        more["zenoh_enabled"] = True
        more["zenoh_listen"] = args.zenoh_listen
    if args.zenoh_connect:
        more["zenoh_enabled"] = True
        more["zenoh_connect"] = args.zenoh_connect
    settings = _settings(args, **more)
    print(
        f"topofield: serving {settings.store_path} on http://{settings.host}:{settings.port}"
        + (" and zenoh" if settings.zenoh_enabled else ""),
        flush=True,
    )
    return _serve(settings, args.log_level, args.access_log)


def demo_examples(scene: Any, base_url: str, token: bool = False) -> list[str]:
    """curl commands that work on ``scene`` as served at ``base_url``: regions, text
    localization, the map, a plan the planner can make."""
    from topofield.errors import PlanningError

    tm = scene.topomap
    regions = tm.regions() if tm is not None else []
    url = f"{base_url}/v1/scenes/{scene.scene_id}"
    json_h = "-H 'content-type: application/json'"
    auth = ' -H "Authorization: Bearer $TOPOFIELD_API_TOKEN"' if token else ""

    def post(path: str, body: dict[str, Any]) -> str:
        return f"curl -s{auth} -X POST {url}/{path} {json_h} -d {shlex.quote(json.dumps(body))}"

    point = [round(float(x), 2) for x in (regions[0].bbox_center if regions else (0.0, 0.0, 1.0))]
    lines = [f"curl -s{auth} {url}", post("regions", {"points": [point]})]
    objects = tm.objects() if tm is not None else []
    text = "sink in the kitchen"
    for o in objects:
        r = tm.region_of_object(o.id)
        if r is not None:
            text = f"{o.class_name} in the {r.class_name}"
            break
    lines.append(post("localize", {"text": text}))
    lines.append(f"curl -s{auth} {url}/topomap")
    # a plan that works: prefer one across regions, else to an object in the start's region
    if tm is not None and scene.occupancy is not None:
        planner = scene.planner()
        tries: list[tuple[list[float], Any]] = []
        for a in regions:
            start = [round(float(x), 2) for x in a.bbox_center]
            tries += [(start, b.class_name) for b in regions if b.class_name != a.class_name]
        for o in objects:
            r = tm.region_of_object(o.id)
            if r is not None:
                start = [round(float(x), 2) for x in r.bbox_center]
                tries.append((start, f"{o.class_name} in the {r.class_name}"))
        for start, goal in tries[:40]:
            try:
                planner.plan(start, goal)
            except (PlanningError, ValueError):
                continue
            lines.append(post("plan", {"start": start, "goal": goal}))
            break
    return lines


def _cmd_demo(args: argparse.Namespace) -> int:
    _quiet_openmp()
    import logging

    from topofield.pipeline import build_scene
    from topofield.scan.formats import open_scan
    from topofield.scan.formats.native import is_native
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
    from topofield.scene import Scene
    from topofield.store import SceneStore
    from topofield_client.models import BuildOptions
    from topofield_service.tasks import from_request, synthetic_scan_dir

    logging.basicConfig(level=logging.WARNING)
    settings = _settings(args)
    store = SceneStore(settings.store_path)
    sid = args.scene_id
    if not store.exists(sid):
        cfg = SyntheticConfig(
            seed=args.seed,
            **{
                k: getattr(args, k)
                for k in ("rooms", "frames", "width", "height")
                if getattr(args, k)
            },
        )
        scan_dir = synthetic_scan_dir(store.root, sid)
        if not is_native(scan_dir):
            print(
                f"demo: generating the synthetic apartment (seed {cfg.seed}, {cfg.rooms} rooms, "
                f"{cfg.frames} frames at {cfg.width}x{cfg.height}) into {scan_dir}",
                flush=True,
            )
            t0 = time.perf_counter()
            write_synthetic_scan(scan_dir, cfg)
            print(f"demo: scan written in {time.perf_counter() - t0:.1f} s", flush=True)
        config = from_request(BuildOptions(max_seconds=args.max_seconds or None), settings)
        last: dict[str, Any] = {"stage": "", "pct": -10}

        def progress(stage: str, frac: float) -> bool:
            pct = int(frac * 100)
            if stage != last["stage"] or pct >= last["pct"] + 10:
                last.update(stage=stage, pct=pct)
                print(f"demo: build {pct:3d}% ({stage})", flush=True)
            return True

        t0 = time.perf_counter()
        res = build_scene(open_scan(scan_dir), sid, store, config, progress=progress)
        print(
            f"demo: built scene {sid} in {time.perf_counter() - t0:.1f} s "
            f"({res.metrics['topomap']['vertices']} map vertices, "
            f"bundle {res.bundle.size_bytes / 1e6:.1f} MB)",
            flush=True,
        )
    else:
        print(f"demo: scene {sid} is in {store.root}", flush=True)
    scene = Scene.load(store, sid, device=settings.device)
    host = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
    base = f"http://{host}:{settings.port}"
    print("\nTry (once the service is up):")
    for line in demo_examples(
        scene, base, token=settings.api_token is not None and settings.protect_reads
    ):
        print(f"  {line}")
    print(flush=True)
    del scene
    if args.no_serve:
        return 0
    return _serve(settings, args.log_level, args.access_log)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``serve`` and ``demo`` to the ``topofield`` command."""
    s = sub.add_parser("serve", help="run the HTTP (+ zenoh) service")
    s.add_argument(
        "--store", default=None, help="scene store (default $TOPOFIELD_STORE_PATH or ./store)"
    )
    s.add_argument("--host", default=None, help="interface (default $TOPOFIELD_HOST or 127.0.0.1)")
    s.add_argument("--port", type=int, default=None, help="port (default $TOPOFIELD_PORT or 8000)")
    s.add_argument("--zenoh", action="store_true", help="also serve on zenoh")
    s.add_argument("--zenoh-listen", action="append", default=None, metavar="ENDPOINT")
    s.add_argument("--zenoh-connect", action="append", default=None, metavar="ENDPOINT")
    s.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    s.add_argument(
        "--access-log",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="one log line per request (default: on at --log-level debug)",
    )
    s.set_defaults(func=_cmd_serve)

    d = sub.add_parser(
        "demo",
        help="generate + build the synthetic apartment (once), print example requests, serve",
    )
    d.add_argument("--store", default=None)
    d.add_argument("--host", default=None)
    d.add_argument("--port", type=int, default=None)
    d.add_argument("--scene-id", default=DEMO_SCENE)
    d.add_argument("--seed", type=int, default=DEMO_SEED)
    d.add_argument("--rooms", type=int, default=None, help="(default 6)")
    d.add_argument("--frames", type=int, default=None, help="(default 150)")
    d.add_argument("--width", type=int, default=None, help="(default 320)")
    d.add_argument("--height", type=int, default=None, help="(default 240)")
    d.add_argument("--max-seconds", type=float, default=None, help="training time budget")
    d.add_argument("--no-serve", action="store_true", help="only prepare the scene (and print)")
    d.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    d.add_argument("--access-log", action=argparse.BooleanOptionalAction, default=None)
    d.set_defaults(func=_cmd_demo)

    m = sub.add_parser("mcp", help="serve the store's scenes to LLM agents over MCP (stdio)")
    m.add_argument(
        "--store",
        default=None,
        help="scene store directory (default $TOPOFIELD_STORE_PATH or ./store)",
    )
    m.set_defaults(func=_cmd_mcp)


def _cmd_mcp(args: argparse.Namespace) -> int:
    """``topofield mcp [--store DIR]``: the MCP tools over stdio (stdout is the protocol's)."""
    import logging

    from topofield.cli.options import _store_root
    from topofield.errors import InputError

    root = _store_root(args)  # as every command: --store, $TOPOFIELD_STORE_PATH or ./store
    if not root.is_dir():
        raise InputError(f"store {root} does not exist (--store, $TOPOFIELD_STORE_PATH)")

    try:
        from topofield_service.mcp_server import run_stdio
    except ImportError as exc:
        print(
            f"topofield: error: mcp needs the extra: pip install 'topofield-service[mcp]' ({exc})",
            file=sys.stderr,
        )
        return 2
    logging.basicConfig(level=logging.WARNING)  # stderr
    run_stdio(str(root))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m topofield_service.cli serve ...`` (the same as ``topofield serve``, with
    its exit statuses: ``topofield.cli.EXIT_STATUS``)."""
    from topofield.cli import EXIT_STATUS, run_command

    parser = argparse.ArgumentParser(
        prog="topofield-service",
        epilog=EXIT_STATUS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    register(parser.add_subparsers(dest="cmd", required=True))
    return run_command(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
