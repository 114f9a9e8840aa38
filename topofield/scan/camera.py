"""Pinhole cameras, rigid poses, back-projection and projection.

Conventions (docs/architecture.md, "Data flow"; the README, "Your own scan"): world frame in
metres with z up; poses are 4x4 camera-to-world matrices; camera axes follow OpenCV (x right,
y down, z forward); depth is the z distance along the optical axis in metres, 0 where missing.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from topofield.errors import ScanFormatError

__all__ = [
    "Intrinsics",
    "backproject",
    "check_pose",
    "is_rigid",
    "pixel_grid",
    "project",
]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for an image of ``width`` x ``height``."""

    fx: float
    """Focal length along x, pixels."""
    fy: float
    """Focal length along y, pixels."""
    cx: float
    """Principal point x, pixels from the left edge (pixel centres at integer + 0.5 is NOT assumed:
    pixel (u, v) has its centre at (u, v))."""
    cy: float
    """Principal point y, pixels from the top edge."""
    width: int
    """Image width in pixels."""
    height: int
    """Image height in pixels."""

    def __post_init__(self) -> None:
        values = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(v) for v in values):
            raise ValueError(f"intrinsics must be finite, got {values}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera for an image resized to ``width`` x ``height``."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=int(width),
            height=int(height),
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Intrinsics:
        missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in data]
        if missing:
            raise ValueError(f"intrinsics lack {missing}")
        return cls(
            fx=float(data["fx"]),
            fy=float(data["fy"]),
            cx=float(data["cx"]),
            cy=float(data["cy"]),
            width=int(data["width"]),
            height=int(data["height"]),
        )

    @classmethod
    def from_matrix(cls, k: np.ndarray, width: int, height: int) -> Intrinsics:
        """From a 3x3 (or 4x4, upper-left used) camera matrix."""
        k = np.asarray(k, dtype=np.float64)
        return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), width, height)


def is_rigid(pose: np.ndarray, tol: float = 1e-3) -> bool:
    """True when ``pose`` is a finite 4x4 rigid transform (orthonormal rotation, det +1)."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        return False
    r = pose[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=tol):
        return False
    if abs(np.linalg.det(r) - 1.0) > tol:
        return False
    return bool(np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0], atol=tol))


def check_pose(pose: np.ndarray, where: str, tol: float = 1e-3) -> np.ndarray:
    """Return ``pose`` as float64 (4, 4) or raise :class:`ScanFormatError` saying what is wrong."""
    arr = np.asarray(pose, dtype=np.float64)
    if arr.shape != (4, 4):
        raise ScanFormatError(f"pose must be 4x4, got shape {arr.shape}", where)
    if not np.all(np.isfinite(arr)):
        raise ScanFormatError("pose holds NaN or infinite values", where)
    if not is_rigid(arr, tol):
        r = arr[:3, :3]
        err = float(np.abs(r @ r.T - np.eye(3)).max())
        raise ScanFormatError(
            "pose is not a rigid camera-to-world transform "
            f"(rotation orthonormality error {err:.3g}, det {np.linalg.det(r):.4f}, "
            f"last row {arr[3].tolist()})",
            where,
        )
    return arr


def pixel_grid(width: int, height: int, stride: int = 1) -> np.ndarray:
    """Integer pixel coordinates (N, 2) as (u, v) = (column, row), row-major order."""
    vs, us = np.mgrid[0:height:stride, 0:width:stride]
    return np.stack([us.ravel(), vs.ravel()], axis=1)


def backproject(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    pose: np.ndarray,
    pixels: np.ndarray | None = None,
    min_depth: float = 1e-3,
    max_depth: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project pixels of a depth image to world points.

    Args:
        depth: (H, W) float depth in metres (z along the optical axis), 0 = missing.
        intrinsics: the camera of the depth image.
        pose: (4, 4) camera-to-world, OpenCV camera axes.
        pixels: optional (N, 2) integer (u, v); default every pixel in row-major order.
        min_depth, max_depth: readings outside (min_depth, max_depth] are invalid.

    Returns:
        points: (N, 3) float32 world coordinates (garbage where invalid).
        valid: (N,) bool, False where depth is missing, non-finite or out of range.
    """
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {depth.shape}")
    if pixels is None:
        pixels = pixel_grid(depth.shape[1], depth.shape[0])
    u = pixels[:, 0].astype(np.int64)
    v = pixels[:, 1].astype(np.int64)
    z = depth[v, u].astype(np.float64)
    valid = np.isfinite(z) & (z > min_depth) & (z <= max_depth)
    z = np.where(valid, z, 0.0)
    x = (u - intrinsics.cx) / intrinsics.fx * z
    y = (v - intrinsics.cy) / intrinsics.fy * z
    cam = np.stack([x, y, z], axis=1)  # (N, 3) camera frame
    pose = np.asarray(pose, dtype=np.float64)
    world = cam @ pose[:3, :3].T + pose[:3, 3]
    return world.astype(np.float32), valid


def project(
    points: np.ndarray, intrinsics: Intrinsics, pose: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project world points into a camera.

    Args:
        points: (N, 3) world coordinates, metres.
        intrinsics: the camera.
        pose: (4, 4) camera-to-world.

    Returns:
        uv: (N, 2) float pixel coordinates (u = column, v = row).
        z: (N,) depth along the optical axis (metres; <= 0 behind the camera).
        in_view: (N,) bool, in front of the camera and inside the image.
    """
    pose = np.asarray(pose, dtype=np.float64)
    r, t = pose[:3, :3], pose[:3, 3]
    cam = (np.asarray(points, dtype=np.float64) - t) @ r  # world -> camera: R^T (p - t)
    z = cam[:, 2]
    safe = np.where(z > 1e-9, z, 1.0)
    u = intrinsics.fx * cam[:, 0] / safe + intrinsics.cx
    v = intrinsics.fy * cam[:, 1] / safe + intrinsics.cy
    uv = np.stack([u, v], axis=1)
    in_view = (
        (z > 1e-9)
        & (u >= -0.5)
        & (u < intrinsics.width - 0.5)
        & (v >= -0.5)
        & (v < intrinsics.height - 0.5)
    )
    return uv, z, in_view
