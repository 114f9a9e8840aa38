"""Sensor and odometry errors for synthetic scans (issue 29): depth noise, dropout, pose drift.

The renderer gives exact depth from exact poses; a robot records neither. These functions turn
the exact scan into one as a robot records it, from their own random stream (``seed`` + a fixed
offset), so an unperturbed config stays byte-identical to before:

- depth noise: axial Gaussian with sigma = K * (1.2 mm + 1.9 mm * (z - 0.4 m)^2), the
  structured-light / stereo model of Nguyen, Izadi & Lovell, "Modeling Kinect sensor noise for
  improved 3D reconstruction and tracking" (3DIMPVT 2012), scaled by K (``depth_noise``);
- dropout: 5-10 % of the valid pixels (drawn per frame) read 0, half of them in small clumps
  (edges, dark or specular patches drop out together);
- pose drift: the recorded poses are the exact first pose composed with noisy relative motions,
  as odometry integrates them: per metre travelled, a heading error (a per-scan bias plus a
  random walk) and a translation error proportional to the step. ``pose_drift`` F scales both;
  F = 0.01 drifts ~1 % of the distance travelled (mean ~0.3 m over a ~40 m tour).
"""

from __future__ import annotations

from typing import cast

import numpy as np
from scipy.ndimage import binary_dilation
from scipy.spatial.transform import Rotation

__all__ = ["DRIFT_STREAM", "depth_sigma", "drift_poses", "perturb_depth"]

DRIFT_STREAM = 0x29D1F7
"""Offset added to the scan seed for the perturbation's random stream."""


def depth_sigma(z: np.ndarray, scale: float) -> np.ndarray:
    """Axial noise standard deviation (metres) at depth ``z`` (metres), times ``scale``."""
    return cast(np.ndarray, scale * (0.0012 + 0.0019 * (z - 0.4) ** 2))


def perturb_depth(depth: np.ndarray, scale: float, rng: np.random.Generator) -> np.ndarray:
    """``depth`` (H, W) metres with range-dependent noise and 5-10 % dropout (0 = missing)."""
    out = depth.astype(np.float32, copy=True)
    valid = out > 0
    if scale <= 0 or not valid.any():
        return out
    noise = rng.standard_normal(out.shape).astype(np.float32)
    out[valid] += (depth_sigma(out[valid], scale) * noise[valid]).astype(np.float32)
    rate = rng.uniform(0.05, 0.10)
    single = rng.random(out.shape) < rate / 2
    seeds = rng.random(out.shape) < rate / 2 / 9  # 3x3 clumps: ~9 pixels each
    drop = single | binary_dilation(seeds, structure=np.ones((3, 3), bool))
    out[drop | (out <= 0)] = 0.0
    return out


HEADING_BIAS = 0.45
"""Heading error per metre travelled, radians per metre per unit of drift (a per-scan bias,
its size drawn in [0.5, 1.5] times this, its sign at random)."""
HEADING_WALK = 0.03
"""Random walk of the heading rate, radians per metre per sqrt(metre) per unit of drift."""
SCALE_ERROR = 1.0
"""Standard deviation of the per-scan scale error of the travelled distance per unit of drift
(drift 0.01: 1 % of the distance; it was 8, an 8 % scale error that alone drifted a tour by up
to 1.3 m, seed 9602 at -2 sigma)."""
STEP_NOISE = 1.0
"""Standard deviation of the translation noise per axis, metres per metre per unit of drift."""


def drift_poses(poses: np.ndarray, drift: float, rng: np.random.Generator) -> np.ndarray:
    """The poses (F, 4, 4) as odometry with drift ``drift`` (fraction of the distance) records them.

    Frame 0 stays exact (odometry starts where the robot starts). Each relative motion
    T_k = P_{k-1}^-1 P_k is integrated with a heading error (b + w_k) * d_k about the world
    vertical (d_k the step in metres, b a per-scan bias, w_k a random walk), a scale error of
    the step and per-axis translation noise. Measured over the default tour (seeds 1000-1039,
    31 m walks on average), drift 0.01 gives a mean position error of 0.22 m (0.14-0.31 m for
    80 % of them; ~0.7 % of the distance walked, ~1.8 % at the end of the walk) and a max of
    0.6 m; seeds 21, 9103, 9601-9604 (38 m walks): mean 0.27 m, max 0.68 m.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if drift <= 0 or len(poses) < 2:
        return poses.copy()
    bias = rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.5) * HEADING_BIAS * drift
    scale_err = rng.normal() * SCALE_ERROR * drift
    out = [poses[0].copy()]
    walk = 0.0
    for k in range(1, len(poses)):
        rel = np.linalg.inv(poses[k - 1]) @ poses[k]
        d = float(np.linalg.norm(rel[:3, 3]))
        walk += rng.normal(0.0, HEADING_WALK * drift) * np.sqrt(max(d, 1e-6))
        # the heading error turns about the world's up axis (z), in the previous camera frame
        up_cam = poses[k - 1][:3, :3].T @ np.array([0.0, 0.0, 1.0])
        err_r = Rotation.from_rotvec(up_cam * (bias + walk) * d).as_matrix()
        noisy = np.eye(4)
        noisy[:3, :3] = err_r @ rel[:3, :3]
        noisy[:3, 3] = rel[:3, 3] * (1.0 + scale_err) + rng.normal(0.0, STEP_NOISE * drift, 3) * d
        out.append(out[-1] @ noisy)
    res = np.stack(out)
    for p in res:  # keep the rotations orthonormal after long products
        u, _, vt = np.linalg.svd(p[:3, :3])
        p[:3, :3] = u @ vt
    return res
