from __future__ import annotations

import numpy as np
import pytest

from topofield.errors import ScanFormatError
from topofield.scan.camera import Intrinsics, backproject, check_pose, is_rigid, project


def _pose(yaw: float, t: tuple[float, float, float]) -> np.ndarray:
    """Camera looking along world +x rotated by yaw about z (OpenCV axes: z forward, y down)."""
    c, s = np.cos(yaw), np.sin(yaw)
    fwd = np.array([c, s, 0.0])
    right = np.array([s, -c, 0.0])
    down = np.array([0.0, 0.0, -1.0])
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, fwd, t
    return pose


def test_backproject_then_project_round_trips() -> None:
    k = Intrinsics(80.0, 82.0, 31.5, 23.0, 64, 48)
    pose = _pose(0.3, (1.0, 2.0, 1.3))
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 4.0, size=(48, 64)).astype(np.float32)
    pts, valid = backproject(depth, k, pose)
    assert valid.all()
    uv, z, inview = project(pts, k, pose)
    assert inview.all()
    vs, us = np.mgrid[0:48, 0:64]
    np.testing.assert_allclose(uv[:, 0], us.ravel(), atol=1e-3)
    np.testing.assert_allclose(uv[:, 1], vs.ravel(), atol=1e-3)
    np.testing.assert_allclose(z, depth.ravel(), rtol=1e-5)


def test_backproject_axes_follow_opencv() -> None:
    # camera at origin looking along +x: pixel right of centre -> world -y; below centre -> lower z
    k = Intrinsics(100.0, 100.0, 50.0, 50.0, 101, 101)
    pose = _pose(0.0, (0.0, 0.0, 1.0))
    depth = np.full((101, 101), 2.0, np.float32)
    pts, _ = backproject(depth, k, pose, np.array([[50, 50], [100, 50], [50, 100]]))
    np.testing.assert_allclose(pts[0], [2.0, 0.0, 1.0], atol=1e-6)
    assert pts[1, 1] < -0.9  # right of the image = to the camera's right = world -y here
    assert pts[2, 2] < 0.1  # bottom of the image = down


def test_invalid_depth_is_masked() -> None:
    k = Intrinsics(50.0, 50.0, 4.0, 4.0, 8, 8)
    depth = np.ones((8, 8), np.float32)
    depth[0, 0] = 0.0
    depth[0, 1] = np.nan
    depth[0, 2] = 50.0
    _, valid = backproject(depth, k, np.eye(4), max_depth=10.0)
    assert not valid[0] and not valid[1] and not valid[2] and valid[3:].all()


def test_rigid_pose_checks() -> None:
    good = _pose(1.0, (3.0, -1.0, 1.2))
    assert is_rigid(good)
    check_pose(good, "x")
    scaled = good.copy()
    scaled[:3, :3] *= 1.5
    with pytest.raises(ScanFormatError, match="not a rigid"):
        check_pose(scaled, "poses.txt")
    reflected = good.copy()
    reflected[:3, 0] *= -1
    assert not is_rigid(reflected)
    bad = good.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ScanFormatError, match="NaN"):
        check_pose(bad, "p")


def test_intrinsics_validation_and_scaling() -> None:
    with pytest.raises(ValueError, match="focal lengths must be positive"):
        Intrinsics(0.0, 1.0, 0.0, 0.0, 10, 10)
    k = Intrinsics(100.0, 100.0, 49.5, 39.5, 100, 80)
    half = k.scaled(50, 40)
    assert half.fx == 50.0 and half.cx == pytest.approx(24.5) and half.cy == pytest.approx(19.5)
    assert Intrinsics.from_dict(k.to_dict()) == k
