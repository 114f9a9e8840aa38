"""A live scene fed a recorded walk at its pace, against a batch build of the same frames
(issue 26).

``python -m benchmarks live [--seeds 7701,7702] [--presets default,hard,hard-robot,hard-handheld]
[--frames 150] [--size WxH] [--rate 3] [--fps 2.5] [--steps 20] [--snapshot 2] [--finish-steps
100] [--min-steps 500] [--threads 1] [--nice 0] [--train-share 1] [--drawn] [--transport
http|ros2] [--work DIR]`` (``--nice`` / ``--train-share``: the service's ``live_nice`` /
``live_train_share``; ``--work``: the scans and stores are kept there, not in a temporary folder)

For each preset and seed (every seed of every preset, one after another; ``--presets``:
:data:`~topofield.scan.synthetic.config.PRESETS`, default ``default``): a synthetic apartment
(``topofield scan synth --preset``; ``--frames`` frames) is rendered at ``--size``, else at the
preset's own camera size where it has one (``hard-robot`` 256x192 at 90 degrees, ``hard-handheld``
240x180 at 60 degrees: :func:`run_size`), else at 160x120; its even frames are the robot's stream,
its odd ones held out for the figures. A service (``topofield serve``, its own process) is started on a fresh store, a live
scene created (``POST /v1/scenes`` with ``live``; the robot starts once it is past ``loading``,
its encoders in: "ready after s"), and the stream replayed into it at the walk's pace
(``--fps``, the recording's; even frames only, so half that) times ``--rate``: with
``--transport http`` (the default) by :func:`topofield.scan.replay.replay_scan` (``POST
.../frames``, ``--batch`` frames a request), with ``--transport ros2`` as a ROS 2 robot sends
them (``topofield_client.ros2.Ros2Camera``: colour, depth, camera info and instance masks on
the rmw_zenoh keys, the pose on ``/tf``) to the service's ROS 2 node (``ros2_frames``), which
hands each frame to the live scene; while

- a monitor polls the served map (``GET .../topomap``) and notes when each room first holds a
  region vertex (its box centre inside the room), against the time the room's first frame was
  sent (the first frame whose camera stands in it): the timeline, p50 / max;
- a client asks region, text-localization and plan queries one after another, timing them
  while the scene trains and, after ``POST .../finish``, while it idles: p50 / p99 each.

At the end the live scene's final bundle and a batch build (``build_scene``, the cpu preset)
of the same frames — both proposing the rooms from the depth, or both given the apartment's
drawn layout with ``--drawn`` — are evaluated alike on the held-out frames: region vertices per room
(``one_vertex_per_room``), doors (``entrance_recall``), region accuracy of surface points, of
the free space (mean over the four heights), of the first room, text localization and image
localization (the view query as the batch build's evaluation measures it: the
similarity-weighted distance from the answer's points to the view's own points, and the share
of views placed in the camera's room). Peak RSS is the service process's, and its live trainer
process's (``live_process``; 0 with ``TOPOFIELD_LIVE_PROCESS=false``: a thread in the service).

Measured 2026-12-22 on the 2-core AMD EPYC shared with the lead and 3-4 other helpers (load
average 3-12 throughout, so every time is under load), defaults (150 frames at 160x120, the 75
even ones streamed at 3.75 frames/s over 20 s, both builds proposing the rooms):

- timeline, p50 / max: seed 7701 3.8 / 10.8 s (load ~3), 9.7 / 22.9 s (load ~5), 11.3 / 18.1 s
  (load ~9); seed 7703 17.5 / 20.9 s (load ~9); every room got its vertex;
- at the end, live vs batch: seed 7703 the same (vertices/room 1 / 1, doors 1 / 1, surface
  0.888 / 0.888, free space 1 / 1, first room 0.815 / 0.812, text 1 / 1 at 0.01 / 0.41 m);
  seed 7701 vertices/room 0.83 / 1, surface 0.90 / 0.98 (not understood yet), free space
  0.995 / 0.993, first room 0.987 / 0.986, text 1 / 1;
- query p99 while training vs idle: region 150-500 vs 25-115 ms, localize 70-160 vs 13-41 ms,
  plan 105-230 vs 28-105 ms (2-10x: the snapshot's Python work holds the GIL);
- service peak RSS 1.8-2.0 GiB.

Measured 2026-12-22 afternoon, same machine and load (load average 8-16 throughout), seed 7705,
defaults, over HTTP and over ROS 2 (``--transport ros2``, all 75 frames arrived, none refused):

| | vertices/room | doors | surface | free space | text acc / m | image m / room acc |
|---|---|---|---|---|---|---|
| live over HTTP | 1 | 1 | 0.985 | 0.992 | 1 / 0.010 | 0.28 / 0.947 |
| live over ROS 2 | 1 | 1 | 0.986 | 0.995 | 1 / 0.010 | 0.31 / 0.947 |
| batch build (two runs) | 1 | 1 | 0.966-0.971 | 0.990 | 0.79-0.86 / 2.0-2.4 | 1.32 / 0.92-0.95 |

Timeline p50 / max 19.4 / 28.2 s (HTTP), 23.0 / 32.1 s (ROS 2); query p99 while training
region 483 / 533 ms, localize 144 / 127 ms, plan 293 / 509 ms (idle 142 / 13, 37 / 33, 93 /
99 ms); service peak RSS 1874 / 1740 MiB. The "first room acc" column printed None for both
scenes (its room's label is not a key of the evaluation's per-region table): not looked into.
(Fixed since: the row is the matched proposed room's, ``first room IoU`` beside it.)

Measured 2026-12-22 evening, same machine (2-core AMD EPYC; load average 1.6-3.0, the lead and
another helper running), ``--seeds 7709 --presets default,hard,hard-robot,hard-handheld`` (an
unseen seed; each run 110-137 s; live 500 steps in all, the batch build 140-210 in its 20 s):

| preset | rooms p50 / max s | vertices/room, doors | surface live / batch | free space | first room acc (IoU) live / batch | text m live / batch (misses) | image m live / batch |
|---|---|---|---|---|---|---|---|
| default | 4.3 / 7.5 | 1, 1 / 1, 1 | 0.985 / 0.986 | 0.992 / 0.992 | 0.972 / 0.976 (0.969) | 0.011 / 0.301 (0 / 2 of 27) | 0.33 / 0.46 |
| hard | 4.9 / 14.5 | 1, 1 / 1, 1 | 0.989 / 0.990 | 0.991 / 0.991 | 0.990 / 0.992 (0.951) | 0.010 / 0.010 | 0.25 / 0.31 |
| hard-robot (256x192) | 3.5 / 9.8 | 1, 1 / 1, 1 | 0.991 / 0.991 | 0.993 / 0.991 | 0.996 / 0.995 (0.951) | 0.007 / 0.524 (0 / 3 of 23) | 0.16 / 0.25 |
| hard-handheld (240x180) | 6.2 / 15.8 | 1, 1 / 1, 1 | 0.988 / 0.988 | 0.993 / 0.996 | 0.991 / 0.992 (0.951) | 0.007 / 0.424 (0 / 4 of 22) | 0.30 / 0.43 |

Every room got its vertex on every preset (24/24); query p99 training / idle: region 13.9-23.3 /
5.4-8.4 ms (2.3-4.0x), localize 32.6-107 / 13.1-170.8 ms, plan 80.3-102 / 37-68.8 ms; service
peak RSS 1677-1907 MiB. The text distance is a mean over 22-27 queries in which a hit lies
~0.01 m from its objects (the median, live and batch alike: 0.005-0.009 m) and a miss 0.4-6 m:
the mean is its misses' (``text > 0.5 m``). A miss is a query whose best cluster is another
place in the right room, of nearly the same similarity (7708's "rug in the bathroom", live: the
rug's cluster 0.419, one 1.5 m away and 0.55 m up at 0.416, ranked first by its 71 points
against 49). Which
queries miss changes with the steps and the schedule, live and batch alike (the batch build's
steps fall with the load). Over the thirteen runs of the evening (7707 twice, 7708 three times,
7709 on every preset twice) the live text distance was 0.007-0.276 m, the batch's 0.010-1.115 m:
the live scene never more than 0.052 m behind (7708: 0.063 / 0.011), ahead by 0.2-1.1 m on
eight; 7708's live misses were the rug, the rug and a mirror, then a mirror and a picture (0.063,
0.128, 0.276 m; batch 0.011, 0.353, 0.267).
In-process (a :class:`~topofield.live.LiveScene` fed the same frames without a service: 0-760
steps while streaming, 500-860 in all, margin 0 or 4 m, 1 or 2 threads, snapshots or none, once
paced at 3.75 frames/s with the trainer on its own thread as the service runs it) 7707 and 7708
gave 0.010-0.015 m on each of nine runs; the batch build, 240 steps, 0.039 / 0.296. The frames
the service decodes are bit-identical to the scan's (colour, depth, masks, poses): what differs
is only the schedule.

Measured 2026-12-22 late evening, the final code (the trainer in its own process, niced 10), the
same 2-core AMD EPYC with nothing else running (load average 1.2-1.6), ``--seeds 7711,7712
--presets default,hard,hard-robot,hard-handheld`` (unseen seeds; each run 104-114 s): every
room got its vertex (48/48), timeline p50 2.6-5.7 s per run, max 5.6-15.4 s (pooled 4.7 /
15.4 s); vertices per room and doors 1 / 1 live and batch everywhere; surface, free-space and
first-room accuracy live within 0.003 of the batch on every run; query p99 training / idle
region 1.2-2.4x, localize 0.9-2.3x, plan 0.8-1.9x except hard-robot 7711 (142 / 32 ms, 4.5x;
rerun 104 / 31 ms, 3.3x: one slow plan query of ~75 while snapshots are swapped in); service
peak RSS 875-1030 MiB plus the trainer process 1343-1618 MiB. Over ROS 2 (``--transport ros2``,
7711 default, twice): 75/75 frames, none refused; the figures of HTTP (surface 0.989 / 0.989,
text 1 / 0.010 m, image 0.17 m, 0.92 of views in their room), timeline 4.1 / 7.8 s.
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import pct, peak_rss_mb, process_rss_mib, start_service, stop_process, table
from topofield.scan.synthetic.config import PRESETS

QUERY_TEXT = "bed in the bedroom"
QUERY_KINDS = ("region", "localize", "plan", "plan mapped")
"""The timed queries, one after another: a position's region, :data:`QUERY_TEXT` localized, a
plan from the walk's start to "kitchen" (the same text at every revision), and a plan to the
served map's room farthest from the start (a room the map has at every revision)."""
BENCH_SIZE = (160, 120)
"""The scan's size of a preset that sets none (``default``, ``hard``), without ``--size``."""
TEXT_GAP_M = 0.05
"""Text queries whose distance differs by more than this, live vs batch, are listed."""
TEXT_MISS_M = 0.5
"""A text query whose best cluster lies farther than this from its objects is a miss (the
mean distance is mostly its misses': a hit is ~0.01 m, a miss 0.5-8 m)."""


def run_size(preset: str, size: tuple[int, ...] | None) -> tuple[int, int]:
    """The scan's (width, height) for ``preset``: ``--size`` when given, else the preset's own
    camera size where it sets one (``hard-robot`` 256x192, ``hard-handheld`` 240x180: their
    cameras), else :data:`BENCH_SIZE`."""
    if size is not None:
        w, h = size
        return int(w), int(h)
    own = PRESETS[preset]
    return int(own.get("width", BENCH_SIZE[0])), int(own.get("height", BENCH_SIZE[1]))


def _first_room(ev: dict[str, Any], truth: Any, first_room: int | None) -> tuple[Any, Any]:
    """The region accuracy of the room the walk starts in and its proposed room's IoU with it
    (None: drawn rooms, or none matched): its row of ``per_region``, which names the true rooms
    after the matching (a proposed layout: the matched room's label)."""
    if first_room is None:
        return None, None
    label = next((r.label for r in truth if r.id == first_room), None)
    iou = None
    for pair in ev["layout"].get("pairs", []):
        if int(pair["true"]) == first_room:
            label, iou = pair["proposed_label"], pair["iou"]
    acc = ev["per_region"].get(label, {}).get("accuracy") if label is not None else None
    return acc, iou


def _text_spread(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The median text distance and the misses (:data:`TEXT_MISS_M`) of a scene's queries."""
    d = np.array([r["distance_m"] for r in rows], dtype=np.float64)
    if not len(d):
        return {"text m median": None, "text misses": None}
    return {
        "text m median": round(float(np.median(d)), 4),
        "text misses": f"{int((d > TEXT_MISS_M).sum())}/{len(d)}",
    }


def slowest_queries(
    log: list[tuple[str, str, float, float, float | None]], new_maps: list[float], per_op: int = 2
) -> list[list[Any]]:
    """The ``per_op`` slowest queries of each kind while the scene trained: (query, ms, the
    service's compute ms, s since the last new map revision seen before it began — None before
    the first): a tail in the service's compute is the query's own work; one outside it is
    waiting (the event loop, the GIL, the cores)."""
    out: list[list[Any]] = []
    for op in QUERY_KINDS:
        rows = sorted((r for r in log if r[0] == "training" and r[1] == op), key=lambda r: -r[3])
        for _, _, began, dt, compute in rows[:per_op]:
            seen = [t for t in new_maps if t <= began]
            out.append(
                [
                    op,
                    round(dt * 1e3, 1),
                    None if compute is None else round(compute * 1e3, 1),
                    round(began - seen[-1], 2) if seen else None,
                ]
            )
    return out


def pooled_row(kind: str, evs: list[dict[str, Any]]) -> list[Any]:
    """One row of the pooled table: ``evs`` are a scene kind's end figures, one per run (each
    with its ``first room acc``). Text: over every query of every run; image and the first
    room: the runs' mean (a run's image figure is already a mean over its views)."""

    def mean(key: str) -> float | None:
        v = [float(e[key]) for e in evs if e.get(key) is not None and np.isfinite(e[key])]
        return round(float(np.mean(v)), 4) if v else None

    rows = [r for e in evs for r in e.get("text_results", [])]
    d = np.array([r["distance_m"] for r in rows], dtype=np.float64)
    first = [float(e["first room acc"]) for e in evs if e.get("first room acc") is not None]
    return [
        kind,
        len(evs),
        len(rows),
        round(float(np.mean([bool(r["correct_region"]) for r in rows])), 4) if rows else None,
        round(float(d.mean()), 4) if len(d) else None,
        f"{int((d > TEXT_MISS_M).sum())}/{len(d)}",
        mean("image m"),
        mean("image room acc"),
        f"{np.mean(first):.4f} / {min(first):.4f}" if first else None,
        f"{sum(f >= 0.97 for f in first)}/{len(first)}",
    ]


def _text_differences(
    preset: str, seed: int, live: dict[str, Any], batch: dict[str, Any]
) -> list[list[Any]]:
    """The text queries whose distance differs by more than :data:`TEXT_GAP_M`."""
    theirs = {r["text"]: r for r in batch.get("text_results", [])}
    rows = []
    for r in live.get("text_results", []):
        b = theirs.get(r["text"])
        if b is not None and abs(r["distance_m"] - b["distance_m"]) > TEXT_GAP_M:
            rows.append(
                [
                    preset,
                    seed,
                    r["text"],
                    round(r["distance_m"], 3),
                    r["predicted_region"],
                    round(b["distance_m"], 3),
                    b["predicted_region"],
                ]
            )
    return rows


def _args(argv: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    it = iter(argv)
    for a in it:
        if a in ("--drawn",):
            out[a] = ""
        elif a.startswith("--"):
            out[a] = next(it, "")
    return out


def _subset(scan: Any, frames: list[int], drawn: bool) -> Any:
    """The scan of ``frames`` only, numbered 0.. (what the robot sent, as a batch build sees
    it), with its drawn layout when ``drawn``, else none (the build proposes rooms, as the live
    scene does)."""
    from topofield.scan.instances import InstanceInfo, InstanceTable

    poses = scan.poses[frames]
    # the labels of the instance masks, as the live scene gets them (no ground-truth boxes)
    labels = InstanceTable(
        {i.id: InstanceInfo(id=i.id, label=i.label) for i in scan.instance_table}
    )

    def load(i: int) -> Any:
        return dataclasses.replace(scan[frames[i]], index=i)

    return dataclasses.replace(
        scan,
        frame_names=[scan.frame_names[i] for i in frames],
        poses=poses,
        intrinsics=[scan.intrinsics[i] for i in frames],
        loader=load,
        regions=scan.regions if drawn else None,
        instance_table=labels,
    )


class _Monitor(threading.Thread):
    """Polls the served map: when each ground-truth room first holds a region vertex."""

    def __init__(self, base: str, scene: str, layout: Any) -> None:
        super().__init__(daemon=True)
        import httpx

        self.http = httpx.Client(base_url=base, timeout=30)
        self.scene, self.layout = scene, layout
        self.first_vertex: dict[int, float] = {}
        self.first_snapshot: float | None = None
        self.new_maps: list[float] = []  # when a new map revision was first seen (its ETag)
        self.rooms: list[tuple[str, list[float]]] = []  # the served map's rooms: (name, x-y)
        self._etag: str | None = None
        self.stop = threading.Event()

    def run(self) -> None:
        import httpx

        while not self.stop.is_set():
            try:
                r = self.http.get(f"/v1/scenes/{self.scene}/topomap")
            except httpx.HTTPError:  # the service is gone (the run ended or failed)
                return
            now = time.monotonic()
            if r.status_code == 200:
                if r.headers.get("etag") != self._etag:
                    self._etag = r.headers.get("etag")
                    self.new_maps.append(now)
                if self.first_snapshot is None:
                    self.first_snapshot = now
                verts = [v for v in r.json()["vertices"] if v["node_type"] == "region"]
                # a room's own name ("bedroom 2") where the map gives one, else its class
                self.rooms = [(v.get("name") or v["class"], v["bbox_center"][:2]) for v in verts]
                if verts:
                    xy = np.array([v["bbox_center"][:2] for v in verts])
                    for rid in set(self.layout.region_of(xy).tolist()) - {-1}:
                        self.first_vertex.setdefault(int(rid), now)
            self.stop.wait(0.25)


class _NoGoal(Exception):
    """A "plan mapped" query before the served map has a room."""


class _Queries(threading.Thread):
    """The :data:`QUERY_KINDS` one after another, each timed with its phase."""

    def __init__(self, base: str, scene: str, start: list[float], bounds: Any) -> None:
        super().__init__(daemon=True)
        import httpx

        self.http = httpx.Client(base_url=base, timeout=60)
        self.scene, self.start_xyz = scene, start
        self.lo, self.hi = bounds
        self.phase = "waiting"
        self.samples: dict[tuple[str, str], list[float]] = {}
        # every timed query: (phase, op, when it began (monotonic), seconds, the service's own
        # compute seconds from its Server-Timing header, None when it sent none)
        self.log: list[tuple[str, str, float, float, float | None]] = []
        self.errors = 0
        self.stop = threading.Event()
        self.rng = np.random.default_rng(0)
        self.monitor: _Monitor | None = None  # the map's rooms, for "plan mapped"

    def _one(self, op: str) -> float | None:
        url = f"/v1/scenes/{self.scene}"
        if op == "region":
            p = (self.lo + self.rng.random(3) * (self.hi - self.lo)).tolist()
            r = self.http.post(f"{url}/regions", json={"points": [p]})
        elif op == "localize":
            r = self.http.post(f"{url}/localize", json={"text": QUERY_TEXT})
        elif op == "plan":
            r = self.http.post(f"{url}/plan", json={"start": self.start_xyz, "goal": "kitchen"})
        else:  # "plan mapped": to the map's room farthest from the start, one it has already
            goal = self._mapped_goal()
            if goal is None:
                raise _NoGoal
            r = self.http.post(f"{url}/plan", json={"start": self.start_xyz, "goal": goal})
        if r.status_code >= 500:
            self.errors += 1
        timing = r.headers.get("server-timing", "")
        return float(timing.split("dur=")[1]) / 1e3 if "dur=" in timing else None

    def _mapped_goal(self) -> str | None:
        """The name of the served map's room whose centre is farthest from the start (a room
        the map has, at every revision: "kitchen" is none until the kitchen is mapped, and
        its plan then matches the text to objects through the field's localization)."""
        rooms = list(self.monitor.rooms) if self.monitor is not None else []
        if not rooms:
            return None
        xy = np.asarray(self.start_xyz[:2], dtype=np.float64)
        return max(rooms, key=lambda r: float(np.linalg.norm(np.asarray(r[1]) - xy)))[0]

    def run(self) -> None:
        import httpx

        ops = QUERY_KINDS
        i = 0
        while not self.stop.is_set():
            phase = self.phase
            if phase == "waiting":
                self.stop.wait(0.1)
                continue
            op = ops[i % len(ops)]
            i += 1
            t0, began = time.perf_counter(), time.monotonic()
            try:
                compute = self._one(op)
            except httpx.HTTPError:  # the service is gone (the run ended or failed)
                return
            except _NoGoal:  # no room in the served map yet: nothing timed
                self.stop.wait(0.05)
                continue
            dt = time.perf_counter() - t0
            if phase == self.phase:  # a query that straddled a phase change counts in neither
                self.samples.setdefault((phase, op), []).append(dt)
                self.log.append((phase, op, began, dt, compute))
            self.stop.wait(0.05)


def _evaluate(scene: Any, truth: Any, train: list[int], test: list[int]) -> dict[str, Any]:
    """The figures of a loaded scene on the held-out frames ``test`` of the full scan."""
    from topofield.evaluation.report import evaluate_scene
    from topofield.store.scene_bundle import read_regions

    regions = read_regions(scene.bundle)
    proposed = regions if regions is not None and regions.meta.get("proposed") else None
    ev = evaluate_scene(
        scene.query,
        truth,
        train,
        test,
        scene.topomap,
        scene.planner(),
        image=True,
        proposed=proposed,
        locator=scene.region_locator(),
    )
    fs = ev.get("free_space", {}).get("heights", {})
    tm = ev.get("topomap", {})
    return {
        "vertices/room": tm.get("one_vertex_per_room"),
        "doors": tm.get("entrance_recall"),
        "surface acc": ev.get("region_accuracy"),
        "free-space acc": float(np.mean([h["answer"] for h in fs.values()])) if fs else None,
        "per_region": ev.get("per_region", {}),
        "text acc": ev.get("text_accuracy"),
        "text_results": ev.get("text_results", []),
        "text m": ev.get("text_distance_m"),
        **_text_spread(ev.get("text_results", [])),
        "image m": ev.get("image_distance_m"),
        "image room acc": ev.get("image_region_accuracy"),
        "layout": ev.get("layout", {}),
    }


def _ros2_stream(
    scan: Any,
    endpoint: str,
    scene: str,
    frames: list[int],
    fps: float,
    on_frame: Any,
    received: Any,
) -> None:
    """``frames`` of ``scan`` published as a ROS 2 robot's camera on a zenoh session connected
    to ``endpoint``, frame ``k`` due ``k / fps`` s after the first; ``on_frame(k, t)`` with the
    monotonic time each went. Each frame is encoded before its wait (sent on time). The session
    stays open until ``received()`` (the live scene's frames) counts them all, at most 30 s: a
    session closed right after its last put may not deliver it."""
    import zenoh

    from topofield_client.ros2 import Ros2Camera
    from topofield_client.zenoh import make_config

    session = zenoh.open(make_config("peer", connect=[endpoint], multicast=False))
    try:
        camera = Ros2Camera(session, scene, "bench")
        probe = session.declare_publisher(
            camera.keys["depth"], allowed_destination=zenoh.Locality.REMOTE
        )
        deadline = time.monotonic() + 60
        while not probe.matching_status.matching:  # the node's subscribers are known
            if time.monotonic() > deadline:
                raise RuntimeError(f"no ROS 2 node subscribes to {camera.keys['depth']}")
            time.sleep(0.05)
        probe.undeclare()
        camera.publish_labels({i.id: i.label for i in scan.instance_table if i.id > 0})
        t0 = time.monotonic()
        for k, i in enumerate(frames):
            f = scan[i]
            h, w = f.depth.shape
            depth = np.clip(np.round(np.nan_to_num(f.depth) * 1000), 0, 65535).astype("<u2")
            ids = None
            if f.instances is not None and f.instances.min() >= 0 and f.instances.max() <= 65535:
                ids = f.instances.astype("<u2").tobytes()
            k_ = f.intrinsics
            args = (
                np.ascontiguousarray(f.rgb, dtype=np.uint8).tobytes(),
                depth.tobytes(),
                w,
                h,
                (k_.fx, k_.fy, k_.cx, k_.cy),
                np.asarray(f.pose, dtype=np.float64).reshape(16).tolist(),
            )
            delay = t0 + k / fps - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # the recorded pace, not a wait for a condition
            camera.publish_frame(*args, stamp=1000.0 + k / fps, instances=ids)
            on_frame(k, time.monotonic())
        deadline = time.monotonic() + 30
        while received() < len(frames) and time.monotonic() < deadline:
            time.sleep(0.2)
    finally:
        session.close()


def _live_run(
    seed: int, scan: Any, stream: list[int], work: Path, opts: dict[str, Any]
) -> dict[str, Any]:
    import httpx

    from topofield.scan.replay import replay_scan

    store = work / f"store{seed}"
    env = {
        "TOPOFIELD_PRELOAD_SCENES": "",
        "TOPOFIELD_LIVE_THREADS": str(opts["threads"]),
        "TOPOFIELD_LIVE_NICE": str(opts["nice"]),
        "TOPOFIELD_LIVE_TRAIN_SHARE": str(opts["train_share"]),
    }
    zenoh_at = None
    if opts["transport"] == "ros2":  # the service's ROS 2 node takes the robot's frames
        from benchmarks.common import free_port

        zenoh_at = f"tcp/127.0.0.1:{free_port()}"
        env |= {
            "TOPOFIELD_ROS2_ENABLED": "true",
            "TOPOFIELD_ROS2_FRAMES": "true",
            "TOPOFIELD_ROS2_FRAME_PERIOD_S": "0.01",
            "TOPOFIELD_ZENOH_LISTEN": zenoh_at,
            "TOPOFIELD_ZENOH_MULTICAST": "false",
        }
    proc, base = start_service(store, env)
    children = _ChildRss(proc.pid)
    children.start()
    http = httpx.Client(base_url=base, timeout=120)
    scene = f"live{seed}"
    settings = {
        "steps_per_round": opts["steps"],
        "snapshot_seconds": opts["snapshot"],
        "finish_steps": opts["finish_steps"],
        "min_steps": opts["min_steps"],
    }
    if opts["drawn"]:  # the apartment's drawn layout up front (else rooms are proposed)
        settings["regions"] = scan.regions.to_dict()
    try:
        r = http.post("/v1/scenes", json={"scene_id": scene, "live": settings})
        r.raise_for_status()
        t_load = time.monotonic()  # a robot starts once the scene is ready (encoders loaded)
        while http.get(f"/v1/scenes/{scene}/live").json()["state"] == "loading":
            time.sleep(0.2)
        load_s = time.monotonic() - t_load
        layout = scan.regions
        monitor = _Monitor(base, scene, layout)
        lo, hi = scan.bounds(stride=8, frame_step=10).lo, scan.bounds(stride=8, frame_step=10).hi
        queries = _Queries(base, scene, scan.poses[0][:3, 3].tolist(), (lo, hi))
        queries.monitor = monitor
        sent: dict[int, float] = {}  # stream position -> when its batch went

        def on_batch(a: Any) -> None:
            at = time.monotonic() - a.seconds
            for k in range(a.frames[0], a.frames[1] + 1):
                sent[k] = at
            if monitor.first_snapshot is not None and queries.phase == "waiting":
                queries.phase = "training"

        monitor.start()
        queries.start()
        t0 = time.monotonic()
        if zenoh_at is None:
            replay_scan(
                scan,
                base,
                scene,
                rate=opts["rate"],
                fps=opts["fps"] / 2,  # every second frame of the recording
                batch=opts["batch"],
                frames=stream,
                on_batch=on_batch,
            )
        else:

            def on_frame(k: int, at: float) -> None:
                sent[k] = at
                if monitor.first_snapshot is not None and queries.phase == "waiting":
                    queries.phase = "training"

            def received() -> int:
                return int(http.get(f"/v1/scenes/{scene}/live").json()["frames_received"])

            _ros2_stream(
                scan, zenoh_at, scene, stream, opts["fps"] / 2 * opts["rate"], on_frame, received
            )
        replay_s = time.monotonic() - t0
        queries.phase = "training"
        # the last frames trained and snapshotted (the stream has ended): wait for it
        # (every frame sent arrived, or none came for 5 s: ROS 2 frames may be dropped)
        deadline = time.monotonic() + 120
        last, since = -1, time.monotonic()
        while time.monotonic() < deadline:
            st = http.get(f"/v1/scenes/{scene}/live").json()
            if st["frames_received"] != last:
                last, since = st["frames_received"], time.monotonic()
            arrived = last == len(stream) or time.monotonic() - since > 5
            if arrived and st["frames_trained"] == last and st["snapshots"] >= 1:
                break
            time.sleep(0.5)
        if st["frames_received"] != len(stream):
            print(
                f"seed {seed}: the scene received {st['frames_received']} of {len(stream)} frames"
            )
        if zenoh_at is not None:  # inputs the ROS 2 node refused (their causes are logged)
            refused = [
                line.split()[-1]
                for line in http.get("/metrics").text.splitlines()
                if line.startswith('topofield_ros2_poses_total{outcome="refused"}')
            ]
            print(f"seed {seed}: ROS 2 inputs refused: {refused[0] if refused else '?'}")
        settle = time.monotonic() + 30  # the snapshots of them all (a room may need two)
        while time.monotonic() < settle and len(monitor.first_vertex) < len(layout):
            time.sleep(0.25)
        live_state = http.get(f"/v1/scenes/{scene}/live").json()
        print(
            f"seed {seed}: the trainer's loop so far, seconds per stage: {live_state['stage_seconds']}"
        )
        queries.phase = "finishing"
        t1 = time.monotonic()
        http.post(f"/v1/scenes/{scene}/finish", timeout=1800).raise_for_status()
        finish_s = time.monotonic() - t1
        monitor.stop.set()
        queries.phase = "idle"
        idle_until = time.monotonic() + opts["idle_seconds"]
        while time.monotonic() < idle_until:
            time.sleep(0.2)
        queries.stop.set()
        queries.join(60)
        monitor.join(60)
        _, peak = process_rss_mib(proc.pid)
    finally:
        children.stop.set()
        stop_process(proc)
    # each room's first frame: the first streamed frame whose camera stands in it
    cam_room = layout.region_of(scan.poses[stream][:, :2, 3])
    first_frame: dict[int, float] = {}
    for k, rid in enumerate(cam_room.tolist()):
        if rid >= 0 and rid not in first_frame and k in sent:
            first_frame[rid] = sent[k]
    delays = {
        rid: monitor.first_vertex[rid] - t
        for rid, t in first_frame.items()
        if rid in monitor.first_vertex
    }
    missing = sorted(set(first_frame) - set(delays))
    return {
        "store": store,
        "scene": scene,
        "delays": delays,
        "entered": len(first_frame),
        "missing": missing,
        "queries": queries.samples,
        "slowest": slowest_queries(queries.log, monitor.new_maps),
        "query_errors": queries.errors,
        "replay_s": replay_s,
        "finish_s": finish_s,
        "live": live_state,
        "peak_rss": peak,
        "trainer_rss": max(children.peak.values(), default=0.0),
        "load_s": load_s,
        "first_room": int(cam_room[cam_room >= 0][0]) if (cam_room >= 0).any() else None,
    }


class _ChildRss(threading.Thread):
    """Peak RSS (MiB) of a process's children (the service's live trainer processes), sampled
    every half second while they live (their VmHWM: the peak, read until they exit)."""

    def __init__(self, pid: int) -> None:
        super().__init__(daemon=True)
        self.pid = pid
        self.peak: dict[int, float] = {}
        self.stop = threading.Event()

    def _children(self) -> list[int]:
        out: list[int] = []
        try:
            for task in Path(f"/proc/{self.pid}/task").iterdir():
                out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
        return out

    def run(self) -> None:
        while not self.stop.wait(0.5):
            for child in self._children():
                try:
                    _, hwm = process_rss_mib(child)
                except (OSError, KeyError, ValueError):
                    continue
                self.peak[child] = max(self.peak.get(child, 0.0), hwm)


def run(argv: list[str]) -> None:
    from topofield.pipeline import BuildConfig, build_scene
    from topofield.scan.formats import read_native
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
    from topofield.scene import Scene
    from topofield.store import SceneStore

    a = _args(argv)
    seeds = [int(s) for s in a.get("--seeds", "7701").split(",")]
    presets = a.get("--presets", "default").split(",")
    for p in presets:
        if p not in PRESETS:
            raise SystemExit(f"unknown synthetic preset {p!r}; known: {', '.join(PRESETS)}")
    size = tuple(int(x) for x in a["--size"].split("x")) if "--size" in a else None
    opts = {
        "frames": int(a.get("--frames", "150")),
        "rate": float(a.get("--rate", "3")),
        "fps": float(a.get("--fps", "2.5")),
        "batch": int(a.get("--batch", "2")),
        "steps": int(a.get("--steps", "20")),
        "snapshot": float(a.get("--snapshot", "2")),
        "finish_steps": int(a.get("--finish-steps", "100")),
        "min_steps": int(a.get("--min-steps", "500")),
        "threads": int(a.get("--threads", "1")),
        "nice": int(a.get("--nice", "0")),
        "train_share": float(a.get("--train-share", "1")),
        "idle_seconds": float(a.get("--idle-seconds", "15")),
        "drawn": "--drawn" in argv,
        "transport": a.get("--transport", "http"),
    }
    if opts["transport"] not in ("http", "ros2"):
        raise SystemExit(f"--transport must be http or ros2, got {opts['transport']!r}")
    timeline, compare, latency, runs = [], [], [], []
    all_delays: list[float] = []
    text_rows: list[list[Any]] = []
    pooled: dict[str, list[dict[str, Any]]] = {"live": [], "batch": []}
    slow_rows: list[list[Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(a.get("--work") or tmp)  # --work: kept (scans, stores: live and batch)
        for preset, seed in ((p, s) for p in presets for s in seeds):
            t_run = time.perf_counter()
            width, height = run_size(preset, size)
            cfg = SyntheticConfig.preset(
                preset, seed=seed, frames=opts["frames"], width=width, height=height
            )
            name = f"{preset}-{seed}"
            scan = read_native(write_synthetic_scan(work / f"scan-{name}", cfg))
            stream = list(range(0, len(scan), 2))
            held_out = list(range(1, len(scan), 2))[::2]
            print(
                f"{name}: {len(scan)} frames at {width}x{height} (hfov {cfg.hfov_deg:g}, camera "
                f"{cfg.camera_height:g} m), streaming {len(stream)} at "
                f"{opts['fps'] / 2 * opts['rate']:g} frames/s over {opts['transport']}",
                flush=True,
            )
            (work / name).mkdir(parents=True)
            res = _live_run(seed, scan, stream, work / name, opts)
            d = np.array(list(res["delays"].values())) if res["delays"] else np.zeros(0)
            all_delays += d.tolist()
            live = res["live"]
            timeline.append(
                [
                    preset,
                    seed,
                    f"{len(res['delays'])}/{res['entered']}",
                    round(pct(d, 50), 1) if len(d) else None,
                    round(float(d.max()), 1) if len(d) else None,
                    round(res["replay_s"], 1),
                    live["steps"],
                    live["snapshots"],
                    round(live["training_seconds"], 1),
                    round(res["finish_s"], 1),
                    round(res["load_s"], 1),
                    round(res["peak_rss"]),
                    round(res["trainer_rss"]),
                ]
            )
            print(f"{name}: live done, room delays {res['delays']}", flush=True)
            slow_rows += [[preset, seed, *row] for row in res["slowest"]]
            for phase in ("training", "idle"):
                for op in QUERY_KINDS:
                    s = np.array(res["queries"].get((phase, op), []))
                    if len(s):
                        latency.append(
                            [
                                preset,
                                seed,
                                op,
                                phase,
                                len(s),
                                round(pct(s, 50) * 1e3, 1),
                                round(pct(s, 99) * 1e3, 1),
                            ]
                        )
            # the same frames, built once
            t0 = time.perf_counter()
            bstore = SceneStore(res["store"])
            config = dataclasses.replace(
                BuildConfig(evaluate=False),
                targets=dataclasses.replace(BuildConfig().targets, frame_step=1, holdout_every=0),
            )
            built = build_scene(
                _subset(scan, stream, opts["drawn"]), f"batch{seed}", bstore, config
            )
            batch_s = time.perf_counter() - t0
            batch_steps = built.metrics["train"]["steps"]
            live_scene = Scene.load(bstore, res["scene"])
            live_steps = live_scene.manifest.metrics["live"]["steps"]
            live_ev = _evaluate(live_scene, scan, stream, held_out)
            del live_scene
            batch_ev = _evaluate(Scene.load(bstore, f"batch{seed}"), scan, stream, held_out)
            for kind, ev in (("live", live_ev), ("batch", batch_ev)):
                pooled[kind].append(
                    {**ev, "first room acc": _first_room(ev, scan.regions, res["first_room"])[0]}
                )
                compare.append(
                    [
                        preset,
                        seed,
                        kind,
                        ev["vertices/room"],
                        ev["doors"],
                        ev["surface acc"],
                        ev["free-space acc"],
                        *_first_room(ev, scan.regions, res["first_room"]),
                        ev["text acc"],
                        ev["text m"],
                        ev["text m median"],
                        ev["text misses"],
                        ev["image m"],
                        ev["image room acc"],
                    ]
                )
            text_rows += _text_differences(preset, seed, live_ev, batch_ev)
            runs.append([preset, seed, width, height, live_steps, batch_steps, round(batch_s, 1)])
            runs[-1].append(round(time.perf_counter() - t_run, 1))
            print(f"{name}: batch build {batch_s:.1f} s", flush=True)
    print()
    print(
        "Runs: the scan's size, the steps the fields trained (the live scene's in all, the batch "
        "build's in its time budget), the batch build, the whole run (scan, live, batch, evaluation)"
    )
    headers = ["preset", "seed", "width", "height", "live steps", "batch steps", "batch build s"]
    print(table([*headers, "run s"], runs))
    print("\nTimeline: a room's first frame sent -> its region vertex in the served map")
    print(
        table(
            [
                "preset",
                "seed",
                "rooms with a vertex / entered",
                "p50 s",
                "max s",
                "stream s",
                "steps",
                "snapshots",
                "training s",
                "finish s",
                "ready after s",
                "service peak RSS MiB",
                "trainer process peak RSS MiB",
            ],
            timeline,
        )
    )
    if all_delays:
        ad = np.array(all_delays)
        print(f"\npooled: p50 {pct(ad, 50):.1f} s, max {ad.max():.1f} s over {len(ad)} rooms")
    print("\nAt the end, live vs a batch build of the same frames (held-out frames)")
    print(
        table(
            [
                "preset",
                "seed",
                "scene",
                "vertices/room",
                "doors",
                "surface acc",
                "free-space acc",
                "first room acc",
                "first room IoU",
                "text acc",
                "text m",
                "text m median",
                f"text > {TEXT_MISS_M} m",
                "image m",
                "image room acc",
            ],
            compare,
        )
    )
    if len(pooled["live"]) > 1:
        print(
            "\nPooled over the runs (every text query of every run; the image figures and the "
            "first room's accuracy averaged over the runs)"
        )
        print(
            table(
                [
                    "scene",
                    "runs",
                    "text queries",
                    "text acc",
                    "text m",
                    f"text > {TEXT_MISS_M} m",
                    "image m",
                    "image room acc",
                    "first room acc mean / min",
                    "first room >= 0.97",
                ],
                [pooled_row(kind, pooled[kind]) for kind in ("live", "batch")],
            )
        )
    if text_rows:
        print(f"\nText queries whose distance differs by more than {TEXT_GAP_M} m, live vs batch")
        print(
            table(
                ["preset", "seed", "query", "live m", "live region", "batch m", "batch region"],
                text_rows,
            )
        )
    if slow_rows:
        print(
            "\nThe slowest queries while training: all of it, the service's compute "
            "(Server-Timing), seconds since the last new map revision the monitor saw"
        )
        print(table(["preset", "seed", "query", "ms", "compute ms", "since new map s"], slow_rows))
    print("\nQuery latency (ms), one client, while the live scene trains and after it finished")
    print(table(["preset", "seed", "query", "phase", "n", "p50", "p99"], latency))
    print(f"\nbenchmark process peak RSS {peak_rss_mb():.0f} MiB")


if __name__ == "__main__":
    run(sys.argv[1:])
