"""Global pose consistency: where the walk revisits a place, do the two views agree?

Neighbouring frames agree even under odometry drift (the error between them is tiny); drift shows
where the trajectory comes back to a place it saw long before. Revisits are frame pairs whose
recorded views overlap (frame i's depth, projected with the recorded poses, lands on valid depth
in frame j) but that lie far apart along the walk. The depth of each pair (a few neighbouring
frames each, joined by their recorded relative poses) is registered with GICP from the recorded
relative pose; the correction GICP makes is the disagreement, in metres and degrees.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from topofield.poses.registration import (
    Cloud,
    Registration,
    register,
    relative_error,
)
from topofield.scan.camera import project
from topofield.scan.scan import Scan

__all__ = [
    "DRIFT_THRESHOLD_M",
    "ConsistencyReport",
    "Revisit",
    "find_revisits",
    "measure_consistency",
]

DRIFT_THRESHOLD_M = 0.15
"""Revisit disagreement (metres) above which ``scan check`` and the build warn."""

ADVICE = (
    "the poses drift: build with --refine-poses (or `topofield scan refine SCAN OUT`), "
    "or record the poses in the `map` frame of a SLAM system with loop closure"
)


@dataclass
class Revisit:
    """One revisit: frames ``i`` < ``j`` far apart in time that see the same place."""

    i: int
    j: int
    overlap: float
    """Share of frame i's points that land on valid depth in frame j (recorded poses)."""
    error_m: float = float("nan")
    """Disagreement: translation of the GICP correction of j relative to i, metres."""
    error_deg: float = float("nan")
    """Rotation of the correction, degrees."""
    inlier_share: float = float("nan")
    accepted: bool = False
    """The registration converged with enough inliers to be trusted."""
    T_ij: np.ndarray | None = field(default=None, repr=False)
    """(4, 4) registered pose of frame j in frame i's camera frame."""
    H: np.ndarray | None = field(default=None, repr=False)
    """(6, 6) GICP Hessian of the registration."""


@dataclass
class ConsistencyReport:
    """What :func:`measure_consistency` found."""

    revisits_found: int
    revisits_measured: int
    median_m: float
    worst_m: float
    median_deg: float
    worst_deg: float
    threshold_m: float
    seconds: float
    pairs: list[tuple[int, int, float, float]] = field(default_factory=list)
    """(i, j, metres, degrees) per accepted revisit."""

    @property
    def drifting(self) -> bool:
        """Worst disagreement above the threshold."""
        return bool(self.revisits_measured and self.worst_m > self.threshold_m)

    def problem(self) -> str | None:
        """The warning line, or None when the poses agree (or nothing could be measured)."""
        if not self.revisits_measured and self.revisits_found >= 4:
            # views that overlap by the recorded poses but whose depth no registration can
            # match: the poses are off by more than the coarsest stage reaches (~0.6 m)
            return (
                f"{self.revisits_found} revisits found but none of them registers: the poses "
                f"may drift by more than half a metre: {ADVICE}"
            )
        if not self.drifting:
            return None
        return (
            f"revisits disagree by up to {self.worst_m:.2f} m / {self.worst_deg:.1f} deg "
            f"(median {self.median_m:.2f} m over {self.revisits_measured}): {ADVICE}"
        )

    def to_text(self) -> str:
        if not self.revisits_measured:
            return (
                f"  global consistency: no revisit could be measured ({self.revisits_found} "
                "found): the walk never comes back to a place it saw"
            )
        return (
            f"  global consistency: {self.revisits_measured} revisits, disagreement median "
            f"{self.median_m * 100:.1f} cm / {self.median_deg:.2f} deg, worst "
            f"{self.worst_m * 100:.1f} cm / {self.worst_deg:.2f} deg "
            f"(warns above {self.threshold_m * 100:.0f} cm)"
        )

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["drifting"] = self.drifting
        return d


class CloudCache:
    """Camera-frame clouds and validity masks of frames, each frame read once."""

    MASK_STEP = 4
    """Pixels per mask cell (each way) of the validity masks the overlap test reads."""

    def __init__(self, scan: Scan, points: int = 4000) -> None:
        self.scan = scan
        self.points = points
        self._clouds: dict[int, Cloud] = {}
        self._masks: dict[int, np.ndarray] = {}
        self._submaps: dict[tuple[int, int, int], Cloud] = {}
        self.version = 0
        """Bumped when the poses the submaps were joined with change."""

    def _read(self, i: int) -> None:
        frame = self.scan[i]
        stride = max(1, round(np.sqrt(frame.width * frame.height / max(self.points, 1))))
        pts, valid, _ = frame.points(stride, *self.scan.depth_range)
        pose = np.asarray(frame.pose, dtype=np.float64)
        self._clouds[i] = Cloud((pts[valid].astype(np.float64) - pose[:3, 3]) @ pose[:3, :3])
        lo, hi = self.scan.depth_range
        m: np.ndarray = np.asarray((frame.depth > lo) & (frame.depth <= hi))
        s = self.MASK_STEP
        h, w = (m.shape[0] // s) * s, (m.shape[1] // s) * s
        self._masks[i] = np.asarray(m[:h, :w].reshape(h // s, s, w // s, s).any(axis=(1, 3)))

    def __call__(self, i: int) -> Cloud:
        if i not in self._clouds:
            self._read(i)
        return self._clouds[i]

    def mask(self, i: int) -> np.ndarray:
        """(H / 4, W / 4) bool: some valid depth in the cell."""
        if i not in self._masks:
            self._read(i)
        return self._masks[i]

    def submap(self, poses: np.ndarray, i: int, window: int) -> Cloud:
        """Frames i-window..i+window joined in frame i's camera frame by ``poses``."""
        key = (i, window, self.version)
        if key in self._submaps:
            return self._submaps[key]
        parts = []
        inv = np.linalg.inv(poses[i])
        for k in range(max(0, i - window), min(len(poses), i + window + 1)):
            rel = inv @ poses[k]
            parts.append(self(k).points @ rel[:3, :3].T + rel[:3, 3])
        cloud = Cloud(np.concatenate(parts) if parts else np.zeros((0, 3)))
        self._submaps[key] = cloud
        return cloud


def _path_length(poses: np.ndarray) -> np.ndarray:
    c = poses[:, :3, 3]
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])


def _overlap(scan: Scan, cache: CloudCache, poses: np.ndarray, i: int, j: int) -> float:
    pts = cache(i).points
    if len(pts) == 0:
        return 0.0
    world = pts @ poses[i][:3, :3].T + poses[i][:3, 3]
    intr = scan.intrinsics[j]
    uv, _z, inview = project(world, intr, poses[j])
    if not inview.any():
        return 0.0
    mask = cache.mask(j)
    cell = (uv[inview] / cache.MASK_STEP).astype(int)
    cell[:, 0] = np.clip(cell[:, 0], 0, mask.shape[1] - 1)
    cell[:, 1] = np.clip(cell[:, 1], 0, mask.shape[0] - 1)
    return float(np.sum(mask[cell[:, 1], cell[:, 0]]) / len(pts))


def find_revisits(
    scan: Scan,
    poses: np.ndarray,
    cache: CloudCache,
    max_pairs: int = 24,
    min_path_m: float = 4.0,
    max_centre_m: float = 1.5,
    max_angle_deg: float = 50.0,
    min_overlap: float = 0.35,
    separation: int = 6,
    drift_per_m: float = 0.0,
    max_tries: int | None = None,
    min_gap: int | None = None,
) -> list[Revisit]:
    """Frame pairs whose views overlap but lie >= ``min_path_m`` apart along the walk.

    Candidates: centres within ``max_centre_m`` plus ``drift_per_m`` (m per metre walked) times
    the walk between the two (the poses ``poses`` may have drifted apart by about that much,
    so the search radius grows with it), optical axes within ``max_angle_deg`` (plus the same
    growth in radians per metre). They are tried nearest first, relative to their radius, and
    kept when frame i's depth projected with ``poses`` lands on valid depth in frame j
    (``min_overlap``); of pairs within ``separation`` frames of a kept one only the first is
    kept. ``max_tries`` overlap tests at most (default ``8 * max_pairs``). ``min_gap``: pairs
    at least this many frames apart count too, however short the walk between them (the two
    ends of a look-around turn: no odometry drift to see there, but the frame-to-frame chain
    of registrations that refinement follows does drift).
    """
    n = len(poses)
    if n < 3:
        return []
    s = _path_length(poses)
    c = poses[:, :3, 3]
    fwd = poses[:, :3, 2]
    idx = np.arange(n)
    cand = []
    for i in range(n):
        walked = s - s[i]
        far = (walked >= min_path_m) & (idx > i)
        if min_gap is not None:
            far |= idx - i >= min_gap
        radius = max_centre_m + drift_per_m * walked
        dist = np.linalg.norm(c - c[i], axis=1)
        angle = np.radians(max_angle_deg) + drift_per_m * walked
        facing = np.arccos(np.clip(fwd @ fwd[i], -1.0, 1.0)) <= np.minimum(angle, np.pi / 2)
        for j in np.flatnonzero(far & (dist <= radius) & facing):
            cand.append((float(dist[j] / radius[j]), i, int(j)))
    cand.sort()
    chosen: list[Revisit] = []
    tried = 0
    limit = 8 * max_pairs if max_tries is None else max_tries
    for _d, a, b in cand:
        if len(chosen) >= max_pairs or tried >= limit:
            break
        if any(abs(r.i - a) < separation and abs(r.j - b) < separation for r in chosen):
            continue
        tried += 1
        ov = _overlap(scan, cache, poses, a, b)
        if ov >= min_overlap:
            chosen.append(Revisit(a, b, ov))
    return chosen


def register_pair(
    cache: CloudCache, poses: np.ndarray, i: int, j: int, window: int = 2
) -> Registration:
    """GICP of frame j's submap onto frame i's, from their relative pose in ``poses``."""
    init = np.linalg.inv(poses[i]) @ poses[j]
    return register(cache.submap(poses, i, window), cache.submap(poses, j, window), init)


def measure_revisits(
    cache: CloudCache,
    poses: np.ndarray,
    revisits: list[Revisit],
    min_inliers: float = 0.5,
    window: int = 2,
) -> list[Revisit]:
    """Register every revisit (in place) and mark the trustworthy ones ``accepted``."""
    for r in revisits:
        reg = register_pair(cache, poses, r.i, r.j, window)
        init = np.linalg.inv(poses[r.i]) @ poses[r.j]
        r.error_m, r.error_deg = relative_error(init, reg.T_target_source)
        r.inlier_share = reg.inlier_share
        r.T_ij, r.H = reg.T_target_source, reg.H
        r.accepted = reg.converged and reg.inlier_share >= min_inliers
    return revisits


def measure_consistency(
    scan: Scan,
    max_pairs: int = 24,
    threshold_m: float = DRIFT_THRESHOLD_M,
    progress: Callable[[float], None] | None = None,
) -> ConsistencyReport:
    """Find the scan's revisits, register each, report the disagreement (needs ``[poses]``)."""
    import time

    from topofield.poses.registration import require_extra

    require_extra("small_gicp")
    t0 = time.perf_counter()
    cache = CloudCache(scan)
    poses = np.asarray(scan.poses, dtype=np.float64)
    found = find_revisits(scan, poses, cache, max_pairs=max_pairs)
    if progress:
        progress(0.3)
    measure_revisits(cache, poses, found)
    ok = [r for r in found if r.accepted]
    em = np.array([r.error_m for r in ok])
    ed = np.array([r.error_deg for r in ok])
    nan = float("nan")
    return ConsistencyReport(
        revisits_found=len(found),
        revisits_measured=len(ok),
        median_m=float(np.median(em)) if len(ok) else nan,
        worst_m=float(em.max()) if len(ok) else nan,
        median_deg=float(np.median(ed)) if len(ok) else nan,
        worst_deg=float(ed.max()) if len(ok) else nan,
        threshold_m=threshold_m,
        seconds=time.perf_counter() - t0,
        pairs=[(r.i, r.j, r.error_m, r.error_deg) for r in ok],
    )
