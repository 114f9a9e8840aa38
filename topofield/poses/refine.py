"""Pose refinement: a pose graph of frame-to-frame GICP and revisit loop closures, optimised.

Nodes are the frames' camera-to-world poses, initialised with the recorded ones. Edges:

- the recorded relative motion of consecutive frames (the robot's odometry), weak: its sigma
  grows with the step (``odometry_sigma`` per metre), as drift does;
- GICP between consecutive frames and between frames 2 and 3 apart (``skips``: the chain of
  registrations then drifts less), weighted by its Hessian (scaled so the best constrained
  direction has ``icp_sigma_m``): directions a flat wall leaves free stay free. A registration
  that moves the recorded step by more than twice the odometry's sigma is dropped (it slid);
- loop closures: GICP of each accepted revisit (``consistency.py``), the same weight, under a
  Cauchy kernel so a wrong closure cannot pull the map apart.

GTSAM's Levenberg-Marquardt optimises the graph (``BetweenFactorPose3``; Dellaert & Kaess,
"Factor Graphs for Robot Perception", 2017), frame 0 held where it is. Revisits are searched
again from the improved poses and the graph optimised again (``rounds``); the first search's
radius grows with the walk between the two frames (``drift_per_m``), as the drift does.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from topofield.poses.consistency import CloudCache, find_revisits, measure_revisits
from topofield.poses.registration import STEP_SCHEDULE, register, relative_error, require_extra
from topofield.scan.scan import Scan

__all__ = ["RefineConfig", "RefineReport", "refine_poses", "with_poses"]


@dataclass
class RefineConfig:
    """Settings of :func:`refine_poses`."""

    points: int = 4000
    """Depth points per frame used for registration."""
    icp_sigma_m: float = 0.01
    """Standard deviation (metres) of a registration along its best constrained direction."""
    odometry_sigma: float = 0.05
    """Standard deviation of the recorded relative motion per metre travelled (m/m, rad/m)."""
    odometry_floor: float = 0.005
    """Least standard deviation of the recorded relative motion (metres, radians)."""
    min_inliers: float = 0.5
    """Least share of a registration's points with a correspondence for it to count."""
    loop_pairs: int = 60
    """Most revisits used as loop closures per round."""
    rounds: int = 3
    """Optimisations, each with revisits searched from the poses the last one gave."""
    drift_per_m: float = 0.03
    """How far apart (metres per metre walked between them) the recorded poses of a revisit may
    have drifted: the first round's revisit search radius grows by this (odometry drifts ~1-2 %
    of the distance); later rounds, from optimised poses, use a third of it."""
    loop_inliers: float = 0.6
    """Least inlier share of a loop closure's registration (wide-baseline pairs that register
    with fewer are off by decimetres)."""
    loop_centre_m: float = 1.5
    """Revisit search: camera centres at most this far apart (plus the drift growth), metres."""
    loop_angle_deg: float = 50.0
    """Revisit search: optical axes at most this far apart (plus the drift growth), degrees."""
    loop_window: int = 2
    """Frames either side of each revisit frame joined into the clouds registered."""
    loop_gap: int | None = None
    """Frame pairs at least this many frames apart are revisit candidates however short the walk
    between them (the ends of a look-around turn); None: only the walk counts."""
    skips: tuple[int, ...] = (2, 3)
    """Besides consecutive frames, register frame k with k + each of these (overlapping views
    a few frames apart: the chain of registrations then drifts less)."""
    step_inliers: float = 0.4
    """Least inlier share of a frame-to-frame registration (consecutive frames overlap less
    during fast turns; their GICP is still millimetre-accurate there)."""
    cauchy: float = 1.0
    """Cauchy kernel width of the loop closures (whitened units)."""


@dataclass
class RefineReport:
    """What :func:`refine_poses` did."""

    frames: int
    odometry_edges: int
    """Consecutive pairs whose GICP was accepted (the others keep only the recorded motion)."""
    loop_closures: int
    """Accepted revisits in the last round."""
    correction_median_m: float
    """Median distance each camera moved, metres."""
    correction_max_m: float
    correction_max_deg: float
    seconds: float
    loops: list[tuple[int, int]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_text(self) -> str:
        return (
            f"refined {self.frames} poses in {self.seconds:.1f} s: {self.odometry_edges} "
            f"frame-to-frame registrations, {self.loop_closures} loop closures; cameras moved "
            f"median {self.correction_median_m * 100:.1f} cm, at most "
            f"{self.correction_max_m * 100:.1f} cm / {self.correction_max_deg:.1f} deg"
        )


def with_poses(scan: Scan, poses: np.ndarray) -> Scan:
    """``scan`` with its camera-to-world poses replaced by ``poses`` (F, 4, 4)."""
    poses = np.asarray(poses, dtype=np.float64).copy()
    load = scan.loader

    def loader(i: int):  # type: ignore[no-untyped-def]
        return replace(load(i), pose=poses[i])

    return replace(scan, poses=poses, loader=loader)


def _information(H: np.ndarray, sigma: float) -> np.ndarray:
    """GICP Hessian (rotation, translation) scaled so its stiffest translation has ``sigma``."""
    H = 0.5 * (H + H.T)
    top = float(np.linalg.eigvalsh(H[3:, 3:]).max())
    if not np.isfinite(top) or top <= 0:
        return np.eye(6) * 1e-6
    info: np.ndarray = H * (1.0 / sigma**2) / top + np.eye(6) * 1e-6
    return info


def _odometry_sigma(gtsam: Any, rel: np.ndarray, cfg: RefineConfig) -> float:
    """Standard deviation (m, rad) of the recorded relative motion ``rel`` (4, 4)."""
    step = float(np.linalg.norm(rel[:3, 3]))
    turn = float(np.linalg.norm(gtsam.Rot3.Logmap(gtsam.Rot3(rel[:3, :3]))))
    return cfg.odometry_floor + cfg.odometry_sigma * (step + 0.3 * turn)


def _step_edge(
    gtsam: Any, cache: CloudCache, recorded: np.ndarray, a: int, b: int, cfg: RefineConfig
) -> Any:
    """The GICP factor between frames ``a`` < ``b`` a few frames apart, or None when their
    registration is not to be trusted."""
    ca, cb = cache(a), cache(b)
    if len(ca) < 50 or len(cb) < 50:
        return None
    rel = np.linalg.inv(recorded[a]) @ recorded[b]
    reg = register(ca, cb, rel, schedule=STEP_SCHEDULE)
    # a registration that moves the step by more than twice the odometry's own sigma has
    # slid along a wall or into the wrong surface (measured: 9 cm off at 0.48 inliers)
    sig = _odometry_sigma(gtsam, rel, cfg)
    moved_m, moved_deg = relative_error(rel, reg.T_target_source)
    agrees = moved_m <= 2 * sig and np.radians(moved_deg) <= 2 * sig
    if not (reg.converged and reg.inlier_share >= cfg.step_inliers and agrees):
        return None
    return gtsam.BetweenFactorPose3(
        a,
        b,
        gtsam.Pose3(reg.T_target_source),
        gtsam.noiseModel.Gaussian.Information(_information(reg.H, cfg.icp_sigma_m)),
    )


def refine_poses(
    scan: Scan,
    config: RefineConfig | None = None,
    progress: Callable[[float], None] | None = None,
) -> tuple[np.ndarray, RefineReport]:
    """Refined camera-to-world poses (F, 4, 4) of ``scan`` and what changed (needs ``[poses]``)."""
    gtsam, _ = require_extra("gtsam", "small_gicp")
    cfg = config or RefineConfig()
    report = progress or (lambda _f: None)
    t0 = time.perf_counter()
    recorded = np.asarray(scan.poses, dtype=np.float64)
    n = len(recorded)
    cache = CloudCache(scan, cfg.points)

    graph = gtsam.NonlinearFactorGraph()
    graph.add(
        gtsam.PriorFactorPose3(
            0, gtsam.Pose3(recorded[0]), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
        )
    )
    odo_ok = 0
    for k in range(n - 1):
        rel = np.linalg.inv(recorded[k]) @ recorded[k + 1]
        sig = _odometry_sigma(gtsam, rel, cfg)
        graph.add(
            gtsam.BetweenFactorPose3(
                k, k + 1, gtsam.Pose3(rel), gtsam.noiseModel.Isotropic.Sigma(6, sig)
            )
        )
        for gap in (1, *cfg.skips):
            if k + gap >= n:
                continue
            edge = _step_edge(gtsam, cache, recorded, k, k + gap, cfg)
            if edge is not None:
                graph.add(edge)
                odo_ok += gap == 1
        report(0.5 * (k + 1) / max(1, n - 1))

    poses = recorded.copy()
    loops: list[tuple[int, int]] = []
    base = graph.clone()
    for rnd in range(cfg.rounds):
        cache.version = rnd  # submaps are joined anew with this round's poses
        revisits = measure_revisits(
            cache,
            poses,
            find_revisits(
                scan,
                poses,
                cache,
                max_pairs=cfg.loop_pairs,
                drift_per_m=cfg.drift_per_m / (1 if rnd == 0 else 3),
                max_tries=12 * cfg.loop_pairs,
                max_centre_m=cfg.loop_centre_m,
                max_angle_deg=cfg.loop_angle_deg,
                min_gap=cfg.loop_gap,
            ),
            min_inliers=cfg.loop_inliers,
            window=cfg.loop_window,
        )
        g = base.clone()
        loops = []
        for r in revisits:
            if not r.accepted or r.T_ij is None or r.H is None:
                continue
            noise = gtsam.noiseModel.Robust.Create(
                gtsam.noiseModel.mEstimator.Cauchy.Create(cfg.cauchy),
                gtsam.noiseModel.Gaussian.Information(_information(r.H, cfg.icp_sigma_m)),
            )
            g.add(gtsam.BetweenFactorPose3(r.i, r.j, gtsam.Pose3(r.T_ij), noise))
            loops.append((r.i, r.j))
        values = gtsam.Values()
        for k in range(n):
            values.insert(k, gtsam.Pose3(poses[k]))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(100)
        result = gtsam.LevenbergMarquardtOptimizer(g, values, params).optimize()
        poses = np.stack([result.atPose3(k).matrix() for k in range(n)])
        report(0.5 + 0.5 * (rnd + 1) / cfg.rounds)

    moved = np.linalg.norm(poses[:, :3, 3] - recorded[:, :3, 3], axis=1)
    deg = [
        float(
            np.degrees(
                np.arccos(
                    np.clip((np.trace(recorded[k, :3, :3].T @ poses[k, :3, :3]) - 1) / 2, -1, 1)
                )
            )
        )
        for k in range(n)
    ]
    return poses, RefineReport(
        frames=n,
        odometry_edges=odo_ok,
        loop_closures=len(loops),
        correction_median_m=float(np.median(moved)),
        correction_max_m=float(moved.max()),
        correction_max_deg=float(max(deg)),
        seconds=time.perf_counter() - t0,
        loops=loops,
    )
