"""Maps from poses with odometry drift, with and without pose refinement (issue 29).

``python -m benchmarks drift --perturb drift=0.01,noise=2 [--seeds 9601,9602] [--exact]``, also
as ``python -m benchmarks build --perturb ...``. For each seed: the default apartment rendered
twice, exact and perturbed (``SyntheticConfig(depth_noise=noise, pose_drift=drift)``: depth
noise sigma = noise * (1.2 mm + 1.9 mm (z - 0.4)^2), 5-10 % dropout, odometry drift of ~drift of
the distance travelled). Prints per seed and pooled:

- ``scan check``'s revisit consistency of both scans (median / worst disagreement, flagged);
- the drift of the recorded poses against the exact ones (``poses_exact.txt``): mean, max;
- the pose refinement (``topofield.poses.refine_poses``, what ``build --refine-poses`` runs):
  pose error after it (median, max), seconds per 100 frames;
- the map built from the perturbed scan as recorded and from the refined one: one region vertex
  per room, door recall, planning success, region accuracy (``--exact`` also builds the exact
  scan, the baseline);
- peak RSS of the process.

Measured 2026-12-22 (2-core AMD EPYC, load ~12 from other helpers), ``--perturb
drift=0.01,noise=2 --seeds 9603,9604`` (never used while developing), after the generator's
scale error was fixed (1 % of the distance, was 8 %) and refinement gained skip edges (k -> k+2,
k+3), the odometry gate and the growing revisit search: recorded drift mean 0.27 / 0.26 m (max
0.58 / 0.65 m over 39 / 37 m walks); scan check flags both perturbed scans (worst revisit 0.20 /
0.58 m) and neither exact one (worst 0 mm); after refinement pose error median 0.011 / 0.049 m
(pooled 0.018 m; 4 / 4 loop closures); maps pooled, recorded -> refined: one vertex per room
0.917 -> 1.0, doors 1.0 -> 1.0, plans 0.833 -> 1.0, region acc 0.984 -> 0.981; refinement
65.7 s wall (23.8 s CPU) per 100 frames; peak RSS 1.86 GB (the whole benchmark process, builds
included). Before (seeds 9601, 9602, old generator and refinement): pose error median 0.073 /
0.273 m, refined one vertex per room 0.917, plans 0.7.

The refined build is the ``build --refine-poses`` path with its refine stage run beforehand so
it can be timed and compared with the exact poses: ``build_scene(with_poses(scan, refined))``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import peak_rss_mb, table

MAP_KEYS = [
    ("one vertex/room", "one_vertex_per_room"),
    ("doors", "entrance_recall"),
    ("plans", "plan_success_rate"),
]


def _perturb(spec: str) -> dict[str, float]:
    out = {"drift": 0.01, "noise": 2.0}
    for part in filter(None, spec.split(",")):
        k, _, v = part.partition("=")
        if k not in out:
            raise SystemExit(f"--perturb takes drift=F,noise=K; got {part!r}")
        out[k] = float(v)
    return out


def _args(argv: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    it = iter(argv)
    for a in it:
        if "=" in a:
            k, v = a.split("=", 1)
            out[k] = v
        elif a in ("--perturb", "--seeds"):
            out[a] = next(it, "")
        else:
            out[a] = ""
    return out


def _map(res) -> dict:  # type: ignore[no-untyped-def]
    ev = res.metrics.get("evaluation", {})
    tm = dict(ev.get("topomap", {}))
    tm["region_accuracy"] = ev.get("region_accuracy")
    return tm


def _pool(maps: list[dict], key: str, weight: str) -> float | None:
    n = sum(m["counts"][weight] for m in maps)
    return round(sum(m[key] * m["counts"][weight] for m in maps) / n, 3) if n else None


def run(argv: list[str]) -> None:
    from topofield.pipeline import BuildConfig, build_scene
    from topofield.poses import refine_poses, with_poses
    from topofield.scan.check import check_scan
    from topofield.scan.formats import read_native
    from topofield.scan.ground_truth import load_exact_poses
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
    from topofield.store import SceneStore

    args = _args(argv)
    pert = _perturb(args.get("--perturb", ""))
    seeds = [int(s) for s in args.get("--seeds", "9601,9602").split(",")]
    exact_build = "--exact" in args
    rows, checks, maps = [], [], {"recorded": [], "refined": [], "exact": []}
    errs_after: list[np.ndarray] = []
    refine_s, refine_cpu, refine_frames = 0.0, 0.0, 0
    with tempfile.TemporaryDirectory() as tmp:
        store = SceneStore(Path(tmp) / "store")
        for seed in seeds:
            t0 = time.perf_counter()
            exact_dir = write_synthetic_scan(Path(tmp) / f"x{seed}", SyntheticConfig(seed=seed))
            pert_dir = write_synthetic_scan(
                Path(tmp) / f"p{seed}",
                SyntheticConfig(seed=seed, depth_noise=pert["noise"], pose_drift=pert["drift"]),
            )
            exact, scan = read_native(exact_dir), read_native(pert_dir)
            truth = load_exact_poses(pert_dir)
            assert truth is not None
            drift = np.linalg.norm(scan.poses[:, :3, 3] - truth[:, :3, 3], axis=1)
            walk = float(np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1).sum())
            for kind, s in (("exact", exact), ("perturbed", scan)):
                c = check_scan(s, max_frames=30).consistency or {}
                checks.append(
                    [
                        seed,
                        kind,
                        c.get("revisits_measured"),
                        round(c.get("median_m", float("nan")), 3),
                        round(c.get("worst_m", float("nan")), 3),
                        c.get("drifting"),
                    ]
                )
                print(f"seed {seed} {kind}: {c.get('text', '').strip()}", flush=True)
            t1, c1 = time.perf_counter(), time.process_time()
            poses, rep = refine_poses(scan)
            dt = time.perf_counter() - t1
            refine_s += dt
            refine_cpu += time.process_time() - c1
            refine_frames += len(scan)
            after = np.linalg.norm(poses[:, :3, 3] - truth[:, :3, 3], axis=1)
            errs_after.append(after)
            print(f"seed {seed}: {rep.to_text()}", flush=True)
            builds = [("recorded", scan), ("refined", with_poses(scan, poses))]
            if exact_build:
                builds.append(("exact", exact))
            row = [
                seed,
                round(walk, 1),
                round(float(drift.mean()), 3),
                round(float(drift.max()), 3),
                round(float(np.median(after)), 3),
                round(float(after.max()), 3),
                rep.loop_closures,
                round(dt * 100 / len(scan), 1),
            ]
            for kind, s in builds:
                res = build_scene(s, f"{kind}{seed}", store, BuildConfig())
                m = _map(res)
                maps[kind].append(m)
                row += [m.get(k) for _, k in MAP_KEYS]
            rows.append(row)
            print(f"seed {seed}: {time.perf_counter() - t0:.0f} s {row}", flush=True)
    kinds = ["recorded", "refined"] + (["exact"] if exact_build else [])
    heads = ["seed", "walk m", "drift mean m", "drift max m", "refined err median m"]
    heads += ["refined err max m", "loops", "refine wall s/100 frames"]
    heads += [f"{k}: {h}" for k in kinds for h, _ in MAP_KEYS]
    print()
    print(table(heads, rows))
    print()
    print(table(["seed", "scan", "revisits", "median m", "worst m", "flagged"], checks))
    pooled = []
    for k in kinds:
        ms = maps[k]
        pooled.append(
            [
                k,
                _pool(ms, "one_vertex_per_room", "gt_regions"),
                _pool(ms, "entrance_recall", "gt_entrances"),
                _pool(ms, "plan_success_rate", "plan_pairs"),
                round(float(np.mean([m["region_accuracy"] for m in ms])), 3),
            ]
        )
    print()
    print(table(["poses", "one vertex/room", "doors", "plans", "region acc"], pooled))
    allerr = np.concatenate(errs_after) if errs_after else np.zeros(0)
    print(
        f"\nperturb {pert}; seeds {seeds}; pose error after refinement median "
        f"{np.median(allerr):.3f} m (all frames pooled); refinement "
        f"{refine_s * 100 / max(1, refine_frames):.1f} s per 100 frames (wall; CPU time "
        f"{refine_cpu * 100 / max(1, refine_frames):.1f} s); "
        f"peak RSS {peak_rss_mb():.0f} MB"
    )


if __name__ == "__main__":
    run(sys.argv[1:])
