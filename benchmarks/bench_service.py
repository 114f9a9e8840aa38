"""Service latency and throughput, HTTP and zenoh, beside the in-process library call.

Starts ``topofield serve`` in its own process (HTTP on loopback, zenoh peer on a loopback
endpoint, multicast off) over a store holding the demo scene (``apartment``, built by
``topofield demo``); without it, a small synthetic scene is built first (and the table says
so). Then, per query — position inference of 1, 1,000 and 100,000 points (JSON, compact JSON
and the ``.npy`` body and answer), text localization,
planning — it times the library call in this process (for regions, the scene's
``RegionLocator``, which the service answers with; beside it "in-process answer": the
service's own operation, body bytes in and answer bytes out, as HTTP and zenoh run it), the same query over HTTP
(``TopoFieldClient``, keep-alive) and over zenoh (``ZenohTopoFieldClient``): p50 / p99 latency,
sequential requests per second, the overhead (p50 minus the in-process p50), and for HTTP the
time the service itself spent in its query workers (its ``Server-Timing`` header) and the CPU
time of the service process per request (all its threads, from ``/proc``: unlike the wall
times, it hardly moves with other work on the machine). Everything
runs on one fresh worker thread, as the service runs queries (on the 2-core build machines
torch's OpenMP made a 1-point field evaluation ~8 ms on the main thread, ~1 ms on a fresh
one), and the three paths take turns call by call, so that each sees the same background
load. Last: the
service process's resident memory with the scene loaded, and the bundle's size on disk.

Then the cold start: ``topofield serve`` started afresh with its default settings (the store's
scenes preloaded on a background thread), ``/readyz`` polled until it turns ready, and the
first query of each kind timed right after; beside it the same with preloading off
(``TOPOFIELD_PRELOAD_SCENES=""``: the first query loads the scene and its encoders).

Usage: ``python -m benchmarks service [--store DIR] [--scene ID] [--repeat N] [--quick]
[--cold-only] [--cold-runs N]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import (
    demo_or_small_scene,
    free_port,
    pct,
    process_rss_mib,
    start_service,
    stop_process,
    table,
)
from topofield_service.cli import DEMO_SCENE


def _start_service(store: Path, scene_id: str) -> tuple[subprocess.Popen[bytes], str, str]:
    zport = free_port()
    env = {
        "TOPOFIELD_PRELOAD_SCENES": scene_id,
        "TOPOFIELD_ZENOH_MULTICAST": "false",
        "TOPOFIELD_ROS2_ENABLED": "true",
    }
    proc, base = start_service(store, env, ["--zenoh-listen", f"tcp/127.0.0.1:{zport}"])
    return proc, base, f"tcp/127.0.0.1:{zport}"


def _cold_start(
    store: Path, sid: str, preload: bool, text: str, one: Any, plan: tuple[Any, Any]
) -> dict[str, float]:
    """Seconds from starting ``topofield serve`` to a listening port and to ``/readyz`` 200,
    and of the first regions / text localization / plan request after that."""
    import httpx

    port = free_port()
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1"}
    env.pop("TOPOFIELD_PRELOAD_SCENES", None)
    if not preload:
        env["TOPOFIELD_PRELOAD_SCENES"] = ""
    cmd = [sys.executable, "-m", "topofield.cli", "serve", "--store", str(store)]
    cmd += ["--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"]
    base = f"http://127.0.0.1:{port}"
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    out: dict[str, float] = {}
    try:
        with httpx.Client(base_url=base, timeout=120) as c:
            while True:
                if proc.poll() is not None:
                    err = proc.stderr.read().decode() if proc.stderr else ""
                    raise RuntimeError(f"the service exited: {err[-2000:]}")
                try:
                    r = c.get("/readyz", timeout=2)
                except httpx.TransportError:
                    time.sleep(0.05)
                    continue
                out.setdefault("listening", time.perf_counter() - t0)
                if r.status_code == 200:
                    out["ready"] = time.perf_counter() - t0
                    break
                time.sleep(0.05)
            url = f"/v1/scenes/{sid}"
            calls = [
                ("regions", lambda: c.post(f"{url}/regions", json={"points": one.tolist()})),
                ("localize text", lambda: c.post(f"{url}/localize", json={"text": text})),
                ("plan", lambda: c.post(f"{url}/plan", json={"start": plan[0], "goal": plan[1]})),
            ]
            for name, fn in calls:
                t1 = time.perf_counter()
                r = fn()
                out[name] = time.perf_counter() - t1
                assert r.status_code == 200, r.text
            t1 = time.perf_counter()
            assert c.post(f"{url}/localize", json={"text": text}).status_code == 200
            out["localize text, 2nd"] = time.perf_counter() - t1
    finally:
        stop_process(proc)
    return out


def _cold_table(
    store: Path, sid: str, runs: int, text: str, one: Any, plan: tuple[Any, Any]
) -> None:
    rows = []
    for preload in (True, False):
        results = [_cold_start(store, sid, preload, text, one, plan) for _ in range(runs)]
        label = "preload (default)" if preload else 'TOPOFIELD_PRELOAD_SCENES=""'
        for key in results[0]:
            vals = np.array([r[key] for r in results])
            rows.append([label, key, float(np.median(vals)), float(vals.max())])
    print(f"\ncold start of `topofield serve` ({runs} run(s) each; seconds after the start for")
    print("listening / ready, else the request's own time right after /readyz turned ready)\n")
    print(table(["setting", "step", "median s", "max s"], rows))


def _cpu_seconds(pid: int) -> float:
    """CPU seconds the process's threads have run so far (``/proc/<pid>/task/*/schedstat``,
    nanoseconds; 0 where Linux does not say)."""
    total = 0
    for stat in Path(f"/proc/{pid}/task").glob("*/schedstat"):
        try:
            total += int(stat.read_text().split()[0])
        except (OSError, ValueError, IndexError):
            continue  # a thread that ended meanwhile
    return total / 1e9


def _interleaved(
    paths: dict[str, Callable[[], object]], n: int, pid: int, warmup: int = 3
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Seconds per call of each path, the paths taking turns call by call, and the service
    process's CPU seconds per call of each (``pid``'s threads, read around each call: on a
    busy machine the wall time waits for the CPU, the CPU time does not)."""
    for _ in range(warmup):
        for fn in paths.values():
            fn()
    out: dict[str, list[float]] = {p: [] for p in paths}
    cpu = dict.fromkeys(paths, 0.0)
    for _ in range(n):
        for p, fn in paths.items():
            c0 = _cpu_seconds(pid)
            t0 = time.perf_counter()
            fn()
            out[p].append(time.perf_counter() - t0)
            cpu[p] += _cpu_seconds(pid) - c0
    return {p: np.asarray(v) for p, v in out.items()}, {p: c / n for p, c in cpu.items()}


def _plannable(scene: Any) -> tuple[list[float], int | str]:
    from topofield.errors import PlanningError

    tm, planner = scene.topomap, scene.planner()
    regions = tm.regions()
    tries: list[tuple[list[float], int | str]] = []
    for a in regions:
        tries += [([*map(float, a.bbox_center)], b.id) for b in regions if b.id != a.id]
    for o in tm.objects():
        r = tm.region_of_object(o.id)
        if r is not None:
            tries.append(([*map(float, r.bbox_center)], o.id))
    best = None
    for start, goal in tries:
        try:
            res = planner.plan(start, goal)
        except PlanningError:
            continue
        if best is None or res.length > best[2]:
            best = (start, goal, res.length)
    if best is None:
        raise RuntimeError("no plannable start/goal in the scene's map")
    return best[0], best[1]


def _graph_work(
    scene: Any, http: Any, zen: Any, sid: str, one: np.ndarray, n1: int
) -> list[tuple[str, int, dict[str, Callable[[], object]]]]:
    """Graph retrieval rows (issue 18): ``vertices?near=`` (k = 5) and ``search``."""
    from topofield.perception.cache import cached
    from topofield.topomap import retrieval as rt

    near = [float(x) for x in one[0]]
    text = "chair in the kitchen"
    embed = cached(scene.query.text_encoder).encode_texts
    flt = rt.VertexFilter(near=(near[0], near[1], near[2]), k=5)
    return [
        (
            "vertices?near= (k 5)",
            n1,
            {
                "in-process": lambda: rt.find_vertices(scene.topomap, flt),
                "HTTP": lambda: http.vertices(sid, near=near, k=5),
                "zenoh": lambda: zen.vertices(sid, near=near, k=5),
            },
        ),
        (
            "search",
            max(10, n1 // 4),
            {
                "in-process": lambda: rt.search(scene.topomap, text, embed),
                "HTTP": lambda: http.search(sid, text),
                "zenoh": lambda: zen.search(sid, text),
            },
        ),
    ]


class _PoseRoundTrip:
    """Publish a pose, wait for its region answer: over our JSON keys and over the ROS 2 ones
    (PoseStamped in, String out, rmw_zenoh layout)."""

    def __init__(self, zen: Any, sid: str, position: list[float]) -> None:
        import threading

        from topofield_client.ros2 import Ros2Robot

        self.zen, self.sid, self.position = zen, sid, position
        self.stamp = 0.0
        self.lock = threading.Lock()
        self.events: dict[float, threading.Event] = {}
        zen.subscribe_region(sid, "bench_json", lambda a: self._got(a.stamp))
        self.robot = Ros2Robot(zen.session, sid, "bench_ros2")
        self.robot.subscribe_region(lambda a: self._got(a.stamp))
        time.sleep(0.5)  # declarations reach the service

    def _got(self, stamp: float | None) -> None:
        with self.lock:
            ev = self.events.pop(float(stamp or 0.0), None)
        if ev is not None:
            ev.set()

    def _wait(self, send: Callable[[float], None]) -> None:
        import threading

        with self.lock:
            self.stamp += 1.0
            stamp = self.stamp
            ev = self.events[stamp] = threading.Event()
        send(stamp)
        if not ev.wait(10):
            raise TimeoutError("no region answer within 10 s")

    def json(self) -> None:
        self._wait(
            lambda t: self.zen.publish_pose(self.sid, "bench_json", position=self.position, stamp=t)
        )

    def ros2(self) -> None:
        self._wait(lambda t: self.robot.publish_pose(*self.position, stamp=t))


Measured = tuple[str, dict[str, np.ndarray], dict[str, np.ndarray], dict[str, float]]
"""A row group: query, seconds per call by path, the service's compute seconds (Server-Timing)
by path, the service process's CPU seconds per call by path."""


def run(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks service")
    parser.add_argument("--store", default=os.environ.get("TOPOFIELD_STORE_PATH", "store"))
    parser.add_argument("--scene", default=DEMO_SCENE)
    parser.add_argument("--repeat", type=int, default=200, help="requests per cell (1 point)")
    parser.add_argument("--quick", action="store_true", help="fewer requests")
    parser.add_argument("--cold-only", action="store_true", help="only the cold start")
    parser.add_argument("--cold-runs", type=int, default=3, help="cold starts per setting")
    args = parser.parse_args(argv)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    # as `topofield serve` does (see topofield_service.cli): idle OpenMP threads sleep
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    omp_note = "" if "torch" not in sys.modules else " (torch was imported before: OpenMP spins)"

    from topofield.scene import Scene
    from topofield.store import SceneStore
    from topofield_client import TopoFieldClient
    from topofield_client.zenoh import ZenohTopoFieldClient

    store, sid, note = demo_or_small_scene(
        Path(args.store), args.scene, Path(tempfile.mkdtemp(prefix="bench-service-"))
    )
    scene = Scene.load(SceneStore(store), sid)
    rng = np.random.default_rng(0)
    lo, hi = (np.array(b) for b in scene.manifest.scan.bounds)
    one = rng.uniform(lo, hi, size=(1, 3))
    many = rng.uniform(lo, hi, size=(1000, 3))
    grid = rng.uniform(lo, hi, size=(100_000, 3))
    text = "sofa in the living room"
    start, goal = _plannable(scene)
    planner = scene.planner()
    locate = scene.region_locator().locate  # what the service answers region queries with
    from topofield_client.arrays import npy_points
    from topofield_client.wire import dumps_json
    from topofield_service import operations as ops

    limits = ops.Limits(len(grid), 1 << 30)
    one_json, many_json = dumps_json({"points": one}), dumps_json({"points": many})
    many_npy, grid_npy = npy_points(many), npy_points(grid)
    grid_compact = dumps_json({"points": grid, "compact": True})
    if args.cold_only:
        print(f"scene: {note}")
        _cold_table(store, sid, args.cold_runs, text, one, (start, goal))
        return

    proc, base, endpoint = _start_service(store, sid)
    try:
        # the service's own time per HTTP request (Server-Timing), by path ("HTTP compact" for
        # the compact region answers)
        compute: dict[str, list[float]] = {"HTTP": [], "HTTP compact": [], "HTTP .npy": []}

        def on_response(r: Any) -> None:
            st = r.headers.get("server-timing", "")
            if st.startswith("compute;dur="):
                if r.request.headers.get("content-type") == "application/x-npy":
                    path = "HTTP .npy"
                else:
                    path = "HTTP compact" if b'"compact":true' in r.request.content else "HTTP"
                compute[path].append(float(st.split("=", 1)[1]))

        http = TopoFieldClient(base, timeout=60, event_hooks={"response": [on_response]})
        zen = ZenohTopoFieldClient(connect=[endpoint], multicast=False, timeout=60)
        time.sleep(0.5)
        n1 = 30 if args.quick else args.repeat
        work: list[tuple[str, int, dict[str, Callable[[], object]]]] = [
            (
                "regions, 1 point",
                n1,
                {
                    "in-process": lambda: locate(one),
                    "in-process answer": lambda: ops.regions_json(scene, one_json, limits),
                    "HTTP": lambda: http.regions(sid, one),
                    "zenoh": lambda: zen.regions(sid, one),
                },
            ),
            (
                "regions, 1k points",
                max(10, n1 // 4),
                {
                    "in-process": lambda: locate(many),
                    "in-process answer": lambda: ops.regions_json(scene, many_json, limits),
                    "in-process answer .npy": lambda: ops.regions_npy_of_npy(
                        scene, many_npy, limits
                    ),
                    "HTTP": lambda: http.regions(sid, many),
                    "HTTP .npy": lambda: http.regions_npy(sid, many),
                    "zenoh": lambda: zen.regions(sid, many),
                },
            ),
            (
                "regions, 100k points",
                3 if args.quick else 10,
                {
                    "in-process": lambda: locate(grid),
                    "in-process answer compact": lambda: ops.regions_json(
                        scene, grid_compact, limits
                    ),
                    "in-process answer .npy": lambda: ops.regions_npy_of_npy(
                        scene, grid_npy, limits
                    ),
                    "HTTP": lambda: http.regions(sid, grid),
                    "HTTP compact": lambda: http.regions(sid, grid, compact=True),
                    "HTTP .npy": lambda: http.regions_npy(sid, grid),
                    "zenoh": lambda: zen.regions(sid, grid),
                    "zenoh compact": lambda: zen.regions(sid, grid, compact=True),
                },
            ),
            (
                "localize text",
                max(10, n1 // 4),
                {
                    "in-process": lambda: scene.query.localize_text(text),
                    "HTTP": lambda: http.localize_text(sid, text),
                    "zenoh": lambda: zen.localize_text(sid, text),
                },
            ),
            (
                "plan",
                max(10, n1 // 8),
                {
                    "in-process": lambda: planner.plan(start, goal),
                    "HTTP": lambda: http.plan(sid, start, goal),
                    "zenoh": lambda: zen.plan(sid, start, goal),
                },
            ),
        ]

        work += _graph_work(scene, http, zen, sid, one, n1)
        poses = _PoseRoundTrip(zen, sid, [float(v) for v in one[0]])
        work.append(
            (
                "robot pose -> region",
                n1,
                {
                    "in-process": lambda: locate(one),
                    "zenoh JSON keys": poses.json,
                    "ROS 2 keys (CDR)": poses.ros2,
                },
            )
        )

        # all on one fresh worker thread (as the service runs queries), interleaved so that each
        # path sees the same background load
        def measure() -> list[Measured]:
            out = []
            for name, n, paths in work:
                for v in compute.values():
                    v.clear()
                times, cpu = _interleaved(paths, n, proc.pid)
                served = {k: np.asarray(v[-n:]) / 1e3 for k, v in compute.items()}
                out.append((name, times, served, cpu))
            return out

        with ThreadPoolExecutor(1) as ex:
            timed = ex.submit(measure).result()
        rows = []
        for name, times, served, cpu in timed:
            base_p50 = pct(times["in-process"], 50) * 1e3
            for path, t in times.items():
                p50 = pct(t, 50) * 1e3
                local = path.startswith("in-process")
                over = "" if local else f"{p50 - base_p50:.2f}"
                got = served.get(path)
                inside = f"{pct(got, 50) * 1e3:.2f}" if got is not None and len(got) else ""
                used = "" if local else f"{cpu[path] * 1e3:.2f}"
                rps = len(t) / float(t.sum())
                rows.append([name, path, p50, pct(t, 99) * 1e3, rps, over, inside, used])
        rss, peak = process_rss_mib(proc.pid)
        size = sum(p.stat().st_size for p in (store / sid).iterdir() if p.is_file())
        http.close()
        zen.close()
    finally:
        stop_process(proc)
    print(f"scene: {note}; {len(scene.query.index)} indexed points, map {scene.topomap!r}")
    print(f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}{omp_note}")
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"{os.cpu_count()} CPUs, load average {load} at the end")
    print(f"plan: start {[round(x, 2) for x in start]} -> vertex {goal}\n")
    headers = ["query", "path", "p50 ms", "p99 ms", "req/s (1 client)", "overhead p50 ms"]
    print(table([*headers, "service compute p50 ms", "service CPU ms/req"], rows))
    print()
    print(
        table(
            ["service process", "value"],
            [
                ["RSS with the scene loaded, MiB", rss],
                ["peak RSS, MiB", peak],
                ["bundle on disk, MB", size / 1e6],
            ],
        )
    )
    print(json.dumps({"rss_mb": round(rss, 1), "bundle_mb": round(size / 1e6, 2)}))
    _cold_table(store, sid, 1 if args.quick else args.cold_runs, text, one, (start, goal))
