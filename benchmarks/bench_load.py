"""A bounded load test of the service: concurrent clients, several scenes, mixed requests.

Starts ``topofield serve`` as its own process on a free loopback port over a temporary store
holding ``--scenes`` copies of one scene under different ids (the demo scene ``apartment``
when ``--store`` has it, else a small synthetic scene built now; the output says which), all
preloaded. ``--concurrency`` client threads (one keep-alive ``httpx.Client`` each) then share a
fixed list of ``--requests`` requests — position inference of 1 and of 100 points, text
localization, the topometric map, planning — spread over the scenes, and stop when the list is
done or after ``--max-seconds``, whichever comes first. Before the measured run a warm-up
(``--warmup`` requests of every kind on every scene) settles caches and allocator pools.

Reported (markdown): per request kind and overall the count, errors, p50 / p99 latency and
throughput; the service process's resident memory (``VmRSS`` of ``/proc/<pid>/status``)
after the warm-up and after the run, and the growth bound. Exits with status 1 when any request
failed (a non-2xx answer, a timeout, a dropped connection) or the memory grew by more than
``--rss-bound-mb`` (default 100 MiB).

Usage: ``python -m benchmarks load [--requests N] [--concurrency C] [--max-seconds S]
[--scenes K] [--store DIR] [--quick]`` (``make load``).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import (
    demo_or_small_scene,
    pct,
    process_rss_mib,
    start_service,
    stop_process,
    table,
)
from topofield_service.cli import DEMO_SCENE

KINDS = ("regions, 1 point", "regions, 100 points", "localize text", "topomap", "plan")
TEXTS = ("sofa in the living room", "bed in the bedroom", "sink in the kitchen", "a table")


def _start(store: Path) -> tuple[subprocess.Popen[bytes], str]:
    env = {"TOPOFIELD_PRELOAD_SCENES": "*", "TOPOFIELD_MAX_LOADED_SCENES": "16"}
    return start_service(store, env)


def _rss_mib(pid: int) -> float:
    return process_rss_mib(pid)[0]


def _copy_scenes(src_store: Path, sid: str, dest: Path, n: int) -> list[str]:
    """``n`` copies of scene ``sid`` under ids ``load-0`` ... in ``dest``."""
    ids = []
    for i in range(n):
        new = f"load-{i}"
        shutil.copytree(src_store / sid, dest / new)
        m = json.loads((dest / new / "manifest.json").read_text())
        m["scene_id"] = new
        (dest / new / "manifest.json").write_text(json.dumps(m))
        ids.append(new)
    return ids


def _requests(
    scenes: dict[str, dict[str, Any]], n: int, rng: random.Random
) -> list[tuple[str, str, str, Any]]:
    """``n`` (kind, method, path, json body) spread evenly over kinds and scenes."""
    out = []
    ids = sorted(scenes)
    for i in range(n):
        kind = KINDS[i % len(KINDS)]
        sid = ids[(i // len(KINDS)) % len(ids)]
        s = scenes[sid]
        lo, hi = s["bounds"]
        base = f"/v1/scenes/{sid}"
        if kind.startswith("regions"):
            k = 1 if kind == "regions, 1 point" else 100
            pts = [
                [round(rng.uniform(a, b), 3) for a, b in zip(lo, hi, strict=True)] for _ in range(k)
            ]
            out.append((kind, "POST", f"{base}/regions", {"points": pts, "probabilities": k == 1}))
        elif kind == "localize text":
            out.append((kind, "POST", f"{base}/localize", {"text": rng.choice(TEXTS), "top_k": 64}))
        elif kind == "topomap":
            out.append((kind, "GET", f"{base}/topomap", None))
        else:
            start, goal = rng.choice(s["plans"])
            out.append((kind, "POST", f"{base}/plan", {"start": start, "goal": goal}))
    rng.shuffle(out)
    return out


def _plans(scene: Any, limit: int = 6) -> list[tuple[list[float], int]]:
    """(start, goal vertex) pairs the planner can plan on ``scene``."""
    from topofield.errors import PlanningError

    tm, planner = scene.topomap, scene.planner()
    regions = tm.regions()
    tries = [
        ([float(x) for x in a.bbox_center], b.id) for a in regions for b in regions if a.id != b.id
    ]
    for o in tm.objects():
        r = tm.region_of_object(o.id)
        if r is not None:
            tries.append(([float(x) for x in r.bbox_center], o.id))
    ok = []
    for start, goal in tries:
        try:
            planner.plan(start, goal)
        except PlanningError:
            continue
        ok.append((start, goal))
        if len(ok) >= limit:
            break
    if not ok:
        raise RuntimeError("no plannable start/goal in the scene's map")
    return ok


def _drive(
    base: str,
    work: list[tuple[str, str, str, Any]],
    concurrency: int,
    max_seconds: float,
    timeout: float,
) -> tuple[dict[str, list[float]], dict[str, int], list[str], float]:
    """Run ``work`` with ``concurrency`` threads; (latencies by kind, errors by kind, first
    error messages, wall seconds)."""
    import httpx

    lock = threading.Lock()
    it = iter(work)
    lat: dict[str, list[float]] = defaultdict(list)
    errors: dict[str, int] = defaultdict(int)
    messages: list[str] = []
    deadline = time.monotonic() + max_seconds

    def worker() -> None:
        with httpx.Client(base_url=base, timeout=timeout) as http:
            while time.monotonic() < deadline:
                with lock:
                    item = next(it, None)
                if item is None:
                    return
                kind, method, path, body = item
                t0 = time.perf_counter()
                try:
                    r = http.request(method, path, json=body)
                    ok = r.status_code < 300
                    why = f"{kind}: HTTP {r.status_code} {r.text[:200]}"
                except httpx.HTTPError as exc:
                    ok, why = False, f"{kind}: {type(exc).__name__}: {exc}"
                dt = time.perf_counter() - t0
                with lock:
                    lat[kind].append(dt)
                    if not ok:
                        errors[kind] += 1
                        if len(messages) < 5:
                            messages.append(why)

    threads = [threading.Thread(target=worker, name=f"load-{i}") for i in range(concurrency)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return lat, errors, messages, time.perf_counter() - t0


def run(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks load")
    parser.add_argument("--store", default=os.environ.get("TOPOFIELD_STORE_PATH", "store"))
    parser.add_argument("--scene", default=DEMO_SCENE, help="scene to copy (default: the demo's)")
    parser.add_argument("--scenes", type=int, default=3, help="copies served (default 3)")
    parser.add_argument("--requests", type=int, default=3000, help="measured requests")
    parser.add_argument("--concurrency", type=int, default=8, help="client threads")
    parser.add_argument("--max-seconds", type=float, default=120.0, help="duration cap")
    parser.add_argument("--warmup", type=int, default=150, help="warm-up requests")
    parser.add_argument("--timeout", type=float, default=30.0, help="per-request timeout, s")
    parser.add_argument("--rss-bound-mb", type=float, default=100.0, help="allowed RSS growth")
    parser.add_argument("--quick", action="store_true", help="600 requests, 60 s cap")
    args = parser.parse_args(argv)
    if args.quick:
        args.requests, args.max_seconds, args.warmup = 600, 60.0, 60
    os.environ.setdefault("HF_HUB_OFFLINE", "1")

    from topofield.scene import Scene
    from topofield.store import SceneStore

    rng = random.Random(0)
    with tempfile.TemporaryDirectory(prefix="bench-load-") as tmp:
        work = Path(tmp)
        src, sid, note = demo_or_small_scene(Path(args.store), args.scene, work)
        store = work / "store"
        store.mkdir()
        ids = _copy_scenes(src, sid, store, args.scenes)
        scene = Scene.load(SceneStore(src), sid)
        lo, hi = scene.manifest.scan.bounds
        info = {"bounds": (lo, hi), "plans": _plans(scene)}
        scenes = {i: info for i in ids}
        del scene

        proc, base = _start(store)
        try:
            warm = _requests(scenes, max(args.warmup, len(KINDS) * len(ids)), rng)
            _, warm_errors, warm_msgs, _ = _drive(base, warm, args.concurrency, 120.0, args.timeout)
            rss_before = _rss_mib(proc.pid)
            work_list = _requests(scenes, args.requests, rng)
            lat, errors, messages, wall = _drive(
                base, work_list, args.concurrency, args.max_seconds, args.timeout
            )
            rss_after = _rss_mib(proc.pid)
            alive = proc.poll() is None
        finally:
            stop_process(proc)

    done = sum(len(v) for v in lat.values())
    n_err = sum(errors.values()) + sum(warm_errors.values())
    rows = []
    for kind in KINDS:
        t = np.asarray(lat.get(kind, [0.0]))
        rows.append(
            [
                kind,
                len(lat.get(kind, [])),
                errors.get(kind, 0),
                pct(t, 50) * 1e3,
                pct(t, 99) * 1e3,
                len(lat.get(kind, [])) / wall,
            ]
        )
    every = np.concatenate([np.asarray(v) for v in lat.values()]) if lat else np.zeros(1)
    rows.append(
        ["all", done, sum(errors.values()), pct(every, 50) * 1e3, pct(every, 99) * 1e3, done / wall]
    )
    growth = rss_after - rss_before
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"scenes: {len(ids)} {note} ({', '.join(ids)}), all preloaded")
    print(f"{os.cpu_count()} CPUs, load average {load} at the end; loopback only\n")
    print(table(["request", "count", "errors", "p50 ms", "p99 ms", "req/s (of the mix)"], rows))
    print()
    print(
        table(
            ["run", "value"],
            [
                ["requests (measured, of planned)", f"{done} of {args.requests}"],
                ["concurrency (client threads)", args.concurrency],
                ["duration, s (cap)", f"{wall:.1f} ({args.max_seconds:g})"],
                ["throughput, req/s", done / wall],
                ["errors (warm-up + measured)", n_err],
                ["service RSS after warm-up, MiB", rss_before],
                ["service RSS after the run, MiB", rss_after],
                ["RSS growth, MiB (bound)", f"{growth:+.1f} (< {args.rss_bound_mb:g})"],
            ],
        )
    )
    print(
        json.dumps(
            {
                "requests": done,
                "errors": n_err,
                "throughput": round(done / wall, 1),
                "rss_before_mb": round(rss_before, 1),
                "rss_after_mb": round(rss_after, 1),
            }
        )
    )
    failures = []
    if n_err:
        failures.append(f"{n_err} requests failed: " + "; ".join(warm_msgs + messages))
    if growth >= args.rss_bound_mb:
        failures.append(f"the service's RSS grew by {growth:.1f} MiB (bound {args.rss_bound_mb:g})")
    if not alive:
        failures.append("the service process died during the run")
    if failures:
        print("FAILED: " + " | ".join(failures), file=sys.stderr)
        raise SystemExit(1)
