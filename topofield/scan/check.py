"""Validate a scan and draw it top-down (``topofield scan check``).

Checks what users get wrong most often: missing or mismatched files (the readers raise), depth
units and range, rigid poses, the pose convention (reprojection consistency between neighbouring
frames: a point seen in frame i must land where frame i+1 sees the same depth), global pose
consistency where the walk revisits a place (:mod:`topofield.poses.consistency`: neighbours agree
under odometry drift, revisits do not), and how much of the scan the region layout covers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from topofield.scan.camera import is_rigid, project
from topofield.scan.scan import Scan

__all__ = ["ScanReport", "check_scan", "reprojection_consistency", "render_topdown"]


@dataclass
class ScanReport:
    """What :func:`check_scan` found."""

    name: str
    format: str
    frames: int
    resolution: tuple[int, int]
    frames_checked: int
    depth_valid_share: float
    """Mean share of pixels with a valid depth reading."""
    depth_median_m: float
    depth_p99_m: float
    trajectory_length_m: float
    reprojection_pairs: int
    reprojection_median_error_m: float
    reprojection_consistent_share: float
    """Share of co-visible points whose depth agrees in the next frame (occlusions lower it)."""
    region_count: int
    region_labels: list[str]
    inside_layout_share: float | None
    """Share of back-projected points inside some region (None without a layout)."""
    points_per_region: dict[str, int] = field(default_factory=dict)
    instance_labels: int = 0
    problems: list[str] = field(default_factory=list)
    png: str | None = None
    consistency: dict[str, Any] | None = None
    """Global pose consistency at revisits (:mod:`topofield.poses.consistency`); None when not
    measured (``consistency=False`` or the ``poses`` extra missing: ``consistency_note``)."""
    consistency_note: str | None = None
    warnings: list[str] = field(default_factory=list)
    """Findings that do not make the scan unusable (``ok`` stays True): drifting poses, which
    ``--refine-poses`` fixes; several storeys, which the top-down view draws on one plane."""
    storeys: dict[str, Any] | None = None
    """The storeys and stairs found from the geometry (:func:`topofield.floors.find_floors`):
    ``{"floors": [...], "stairs": [...]}``; None when not looked for."""

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["ok"] = self.ok
        return d

    def to_text(self) -> str:
        lines = [
            f"scan {self.name} ({self.format}): {self.frames} frames at {self.resolution[0]}x{self.resolution[1]}",
            f"  depth: {self.depth_valid_share:.1%} valid, median {self.depth_median_m:.2f} m, "
            f"p99 {self.depth_p99_m:.2f} m (over {self.frames_checked} frames)",
            f"  trajectory: {self.trajectory_length_m:.1f} m, poses rigid",
            f"  reprojection between neighbours: {self.reprojection_consistent_share:.1%} consistent, "
            f"median error {self.reprojection_median_error_m * 100:.1f} cm ({self.reprojection_pairs} pairs)",
        ]
        if self.inside_layout_share is None:
            lines.append("  regions: none (pass a regions.json to train Topo-Field)")
        else:
            per = ", ".join(f"{k} {v}" for k, v in self.points_per_region.items())
            lines.append(
                f"  regions: {self.region_count} ({', '.join(self.region_labels)}); "
                f"{self.inside_layout_share:.1%} of points inside the layout"
            )
            lines.append(f"  sampled points per region: {per}")
        if self.consistency is not None:
            lines.append(self.consistency["text"])
        elif self.consistency_note:
            lines.append(f"  global consistency: not measured ({self.consistency_note})")
        if self.storeys is not None and len(self.storeys["floors"]) > 1:
            heights = ", ".join(f"{f['floor_z']:.2f}" for f in self.storeys["floors"])
            flights = ", ".join(
                f"{s['floors'][0]}-{s['floors'][1]}" for s in self.storeys["stairs"]
            )
            lines.append(
                f"  storeys: {len(self.storeys['floors'])}, floors at {heights} m; "
                f"stairs: {len(self.storeys['stairs'])} ({flights or 'none seen'})"
            )
        lines.append(f"  instance labels: {self.instance_labels}")
        if self.png:
            lines.append(f"  top-down view: {self.png}")
        if self.warnings:
            lines.append("  WARNINGS:\n" + "\n".join(f"    - {w}" for w in self.warnings))
        lines.append(
            "  OK" if self.ok else "  PROBLEMS:\n" + "\n".join(f"    - {p}" for p in self.problems)
        )
        return "\n".join(lines)


def reprojection_consistency(
    scan: Scan, i: int, j: int, stride: int = 8
) -> tuple[int, float, float]:
    """Compare frame i's back-projected points with frame j's depth.

    Returns (co-visible points, median |dz| metres, share with |dz| < max(5 cm, 3% of z)).
    """
    a, b = scan[i], scan[j]
    pts, valid, _ = a.points(stride, *scan.depth_range)
    pts = pts[valid]
    if len(pts) == 0:
        return 0, float("nan"), float("nan")
    uv, z, inview = project(pts, b.intrinsics, b.pose)
    if not inview.any():
        return 0, float("nan"), float("nan")
    px = np.round(uv[inview]).astype(int)
    px[:, 0] = np.clip(px[:, 0], 0, b.width - 1)
    px[:, 1] = np.clip(px[:, 1], 0, b.height - 1)
    db = b.depth[px[:, 1], px[:, 0]]
    zz = z[inview]
    ok = db > 0
    if not ok.any():
        return 0, float("nan"), float("nan")
    err = np.abs(db[ok] - zz[ok])
    tol = np.maximum(0.05, 0.03 * zz[ok])
    return int(ok.sum()), float(np.median(err)), float(np.mean(err < tol))


def check_scan(
    scan: Scan,
    max_frames: int = 60,
    stride: int = 8,
    png: str | Path | None = None,
    consistency: bool = True,
    drift_threshold_m: float | None = None,
) -> ScanReport:
    """Validate ``scan`` (reading at most ``max_frames`` frames) and optionally draw it to ``png``.

    ``consistency``: also measure global pose consistency where the walk revisits a place
    (:func:`topofield.poses.measure_consistency`, reads the revisiting frames too) and warn of
    drift above ``drift_threshold_m`` (default 0.15 m) in ``warnings``."""
    n = len(scan)
    idx = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int))
    problems: list[str] = []
    valid_shares, depths, all_pts = [], [], []
    for frame in scan.frames([int(i) for i in idx]):
        pts, valid, _ = frame.points(stride, *scan.depth_range)
        raw = frame.depth[::stride, ::stride].ravel()
        valid_shares.append(float(valid.mean()))
        if valid.any():
            depths.append(raw[valid])
            all_pts.append(pts[valid])
    depth_all = np.concatenate(depths) if depths else np.zeros(0)
    pts_all = np.concatenate(all_pts) if all_pts else np.zeros((0, 3), np.float32)
    valid_share = float(np.mean(valid_shares)) if valid_shares else 0.0
    if valid_share < 0.2:
        problems.append(
            f"only {valid_share:.0%} of pixels have valid depth: check depth_scale / units"
        )
    if len(depth_all) and np.median(depth_all) > 0.8 * scan.depth_range[1]:
        problems.append("median depth is near the maximum range: depth units may be wrong")
    for k, pose in enumerate(scan.poses):
        if not is_rigid(pose):
            problems.append(f"pose {k} is not rigid")
            break
    centers = scan.camera_centers
    traj_len = float(np.linalg.norm(np.diff(centers, axis=0), axis=1).sum()) if n > 1 else 0.0

    pairs, errs, shares = 0, [], []
    step = max(1, n // max(1, min(n - 1, 20)))
    intr = scan.intrinsics[0]
    rstride = max(1, round(np.sqrt(intr.width * intr.height / 3000)))  # ~3000 pixels per frame
    for i in range(0, n - 1, step):
        j = i + 1
        cnt, med, share = reprojection_consistency(scan, i, j, rstride)
        if cnt >= 20:
            pairs += 1
            errs.append(med)
            shares.append(share)
    consistent = float(np.mean(shares)) if shares else float("nan")
    med_err = float(np.median(errs)) if errs else float("nan")
    if pairs and consistent < 0.6:
        problems.append(
            f"neighbouring frames disagree ({consistent:.0%} consistent): poses may be "
            "world-to-camera instead of camera-to-world, or in another camera convention"
        )

    cons, note, warnings = None, None, []
    if consistency and n > 2 and all(is_rigid(p) for p in scan.poses):
        cons, note = _consistency(scan, drift_threshold_m)
        if cons is not None and cons["problem"]:
            warnings.append(cons["problem"])

    from topofield.floors import FloorConfig, find_floors

    layout = find_floors(scan, FloorConfig(max_frames=max_frames))
    if len(layout.floors) > 1:
        warnings.append(
            f"{len(layout.floors)} storeys: the top-down view draws them on one plane (a build "
            "maps each storey on its own: occupancy, rooms, entrances)"
        )
        if len(layout.stairs) < len(layout.floors) - 1:
            warnings.append("no stairs seen between some storeys: the walk may have gaps")

    inside, per_region = None, {}
    labels: list[str] = []
    if scan.regions is not None:
        labels = scan.regions.labels
        if len(pts_all):
            rid = scan.regions.region_of(pts_all)
            inside = float(np.mean(rid >= 0))
            for r in scan.regions:
                per_region[f"{r.label}#{r.id}"] = int(np.sum(rid == r.id))
            if inside < 0.5:
                problems.append(f"only {inside:.0%} of points fall inside the region layout")
            empty = [k for k, v in per_region.items() if v == 0]
            if empty:
                problems.append(f"no sampled point falls in region(s) {', '.join(empty)}")
    report = ScanReport(
        name=scan.name,
        format=scan.format,
        frames=n,
        resolution=(scan.intrinsics[0].width, scan.intrinsics[0].height),
        frames_checked=len(idx),
        depth_valid_share=valid_share,
        depth_median_m=float(np.median(depth_all)) if len(depth_all) else float("nan"),
        depth_p99_m=float(np.percentile(depth_all, 99)) if len(depth_all) else float("nan"),
        trajectory_length_m=traj_len,
        reprojection_pairs=pairs,
        reprojection_median_error_m=med_err,
        reprojection_consistent_share=consistent,
        region_count=len(scan.regions) if scan.regions is not None else 0,
        region_labels=labels,
        inside_layout_share=inside,
        points_per_region=per_region,
        instance_labels=len(scan.instance_table),
        problems=problems,
        consistency=cons,
        consistency_note=note,
        warnings=warnings,
        storeys=layout.to_dict(),
    )
    if png is not None:
        render_topdown(scan, pts_all, Path(png))
        report.png = str(png)
    return report


def _consistency(scan: Scan, threshold_m: float | None) -> tuple[dict[str, Any] | None, str | None]:
    from topofield.poses import DRIFT_THRESHOLD_M, MissingExtraError, measure_consistency

    try:
        rep = measure_consistency(
            scan, threshold_m=DRIFT_THRESHOLD_M if threshold_m is None else threshold_m
        )
    except MissingExtraError as exc:
        return None, str(exc)
    d = rep.to_dict()
    d["text"] = rep.to_text()
    d["problem"] = rep.problem()
    return d, None


def render_topdown(scan: Scan, points: np.ndarray, path: Path, max_points: int = 200_000) -> Path:
    """Top-down PNG: floor points coloured by region, walls/furniture dark, region outlines and
    labels, and the camera trajectory (start marked) with view directions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(0)
    pts = points
    if len(pts) > max_points:
        pts = pts[rng.choice(len(pts), max_points, replace=False)]
    floor_z = float(np.percentile(pts[:, 2], 2)) if len(pts) else 0.0
    fig, ax = plt.subplots(figsize=(9, 9), dpi=110)
    cmap = plt.get_cmap("tab10")
    if len(pts):
        low = pts[:, 2] < floor_z + 0.15
        high = (pts[:, 2] > floor_z + 0.3) & (pts[:, 2] < floor_z + 2.0)
        if scan.regions is not None:
            rid = scan.regions.region_of(pts)
            order = {r.id: k for k, r in enumerate(scan.regions)}
            colors = np.array(
                [cmap(order[r] % 10) if r >= 0 else (0.6, 0.6, 0.6, 1.0) for r in rid]
            )
        else:
            colors = np.tile(np.array([[0.4, 0.6, 0.9, 1.0]]), (len(pts), 1))
        ax.scatter(
            pts[low, 0], pts[low, 1], s=2.0, c=colors[low], alpha=0.35, linewidths=0, zorder=1
        )
        ax.scatter(
            pts[high, 0], pts[high, 1], s=0.6, c="#222222", alpha=0.7, linewidths=0, zorder=2
        )
    if scan.regions is not None:
        for k, r in enumerate(scan.regions):
            poly = np.vstack([r.polygon, r.polygon[:1]])
            ax.plot(poly[:, 0], poly[:, 1], color=cmap(k % 10), lw=1.5)
            c = r.polygon.mean(axis=0)
            ax.text(
                c[0],
                c[1],
                r.label,
                ha="center",
                va="center",
                fontsize=10,
                weight="bold",
                bbox={"facecolor": "white", "alpha": 0.7, "edgecolor": "none", "pad": 1},
            )
    c = scan.camera_centers
    ax.plot(c[:, 0], c[:, 1], "-", color="#d62728", lw=1.2, label="camera trajectory", zorder=4)
    fwd = scan.poses[:, :3, 2]
    step = max(1, len(c) // 40)
    ax.quiver(
        c[::step, 0],
        c[::step, 1],
        fwd[::step, 0],
        fwd[::step, 1],
        color="#d62728",
        scale=30,
        width=0.003,
        alpha=0.8,
    )
    ax.plot(c[0, 0], c[0, 1], "o", color="#2ca02c", ms=9, label="start", zorder=5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{scan.name}: {len(scan)} frames, top-down (dark = walls and furniture)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)
    return path
