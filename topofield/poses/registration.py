"""Depth clouds of frames and their registration with small_gicp (GICP)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from topofield.errors import TopoFieldError
from topofield.scan.scan import Scan

__all__ = [
    "Cloud",
    "MissingExtraError",
    "Registration",
    "camera_cloud",
    "register",
    "require_extra",
]

EXTRA_HINT = "pip install 'topofield[poses]' (small_gicp and gtsam; `make setup` installs them)"


class MissingExtraError(TopoFieldError, ImportError):
    """Pose refinement / the revisit check need the optional ``poses`` extra."""


def require_extra(*names: str) -> list[Any]:
    """Import the optional packages ``names`` (``small_gicp``, ``gtsam``) or raise one clear error."""
    import importlib

    mods = []
    for name in names:
        try:
            mods.append(importlib.import_module(name))
        except ImportError as exc:
            raise MissingExtraError(f"{name} is not installed: {EXTRA_HINT}") from exc
    return mods


def camera_cloud(scan: Scan, index: int, points: int = 4000) -> np.ndarray:
    """Frame ``index``'s valid depth as ~``points`` 3D points (N, 3) in its camera frame, metres."""
    frame = scan[index]
    stride = max(1, round(np.sqrt(frame.width * frame.height / max(points, 1))))
    pts, valid, _ = frame.points(stride, *scan.depth_range)
    world = pts[valid].astype(np.float64)
    pose = np.asarray(frame.pose, dtype=np.float64)
    out: np.ndarray = (world - pose[:3, 3]) @ pose[:3, :3]
    return out


class Cloud:
    """A point cloud (N, 3) metres, downsampled with covariances per resolution on first use."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self._levels: dict[float, tuple[Any, Any]] = {}

    def __len__(self) -> int:
        return len(self.points)

    def level(self, resolution: float) -> tuple[Any, Any]:
        """(small_gicp.PointCloud, small_gicp.KdTree) at ``resolution`` metres."""
        if resolution not in self._levels:
            (small_gicp,) = require_extra("small_gicp")
            self._levels[resolution] = small_gicp.preprocess_points(
                self.points, downsampling_resolution=resolution, num_neighbors=10
            )
        return self._levels[resolution]


@dataclass
class Registration:
    """Result of registering a source cloud to a target cloud."""

    T_target_source: np.ndarray
    """(4, 4) source -> target transform."""
    H: np.ndarray
    """(6, 6) Gauss-Newton Hessian at the solution (rotation, translation), small_gicp's."""
    inlier_share: float
    """Share of the downsampled source points with a correspondence within the last distance."""
    converged: bool


LOOP_SCHEDULE = ((0.12, 0.6), (0.06, 0.2), (0.04, 0.08))
"""Coarse to fine (resolution, max correspondence distance) for revisits: up to ~0.6 m apart."""
STEP_SCHEDULE = ((0.04, 0.12),)
"""For consecutive frames, whose recorded relative pose is off by millimetres to centimetres."""


def register(
    target: Cloud,
    source: Cloud,
    init: np.ndarray,
    schedule: tuple[tuple[float, float], ...] = LOOP_SCHEDULE,
) -> Registration:
    """GICP (small_gicp) of ``source`` onto ``target`` from ``init``, stage by stage.

    ``schedule``: (downsampling resolution, max correspondence distance) per stage, metres.
    """
    (small_gicp,) = require_extra("small_gicp")
    T = np.asarray(init, dtype=np.float64)
    res, size = None, 1
    for voxel, dist in schedule:
        tgt, tree = target.level(voxel)
        src, _ = source.level(voxel)
        res = small_gicp.align(
            tgt,
            src,
            tree,
            init_T_target_source=T,
            registration_type="GICP",
            max_correspondence_distance=dist,
            max_iterations=30,
        )
        T = np.asarray(res.T_target_source, dtype=np.float64)
        size = max(1, src.size())
    assert res is not None
    return Registration(
        T_target_source=T,
        H=np.asarray(res.H, dtype=np.float64),
        inlier_share=min(1.0, int(res.num_inliers) / size),
        converged=bool(res.converged),
    )


def relative_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(metres, degrees) between two (4, 4) transforms: |t| and angle of a^-1 b."""
    d = np.linalg.inv(a) @ b
    cos = np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(d[:3, 3])), float(np.degrees(np.arccos(cos)))
