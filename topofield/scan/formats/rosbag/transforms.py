"""Rigid transforms of ROS bags and live robots: quaternions (x, y, z, w) to and from
rotations, interpolation (slerp), and the TF buffer (:class:`TransformTree`) that looks a frame
up in another at a time.

REP 103 / 105: metres, z up; a frame name is compared without its leading ``/``.
"""

from __future__ import annotations

import itertools
from collections import defaultdict, deque
from typing import cast

import numpy as np

__all__ = [
    "BODY_TO_OPTICAL",
    "TransformTree",
    "frame_name",
    "inverse_rigid",
    "matrix_to_quat",
    "quat_to_matrix",
    "rigid",
    "slerp",
]

BODY_TO_OPTICAL = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
"""Optical axes (x right, y down, z forward) in REP 103 body axes (x forward, y left, z up):
``T_fixed_optical = T_fixed_body @ BODY_TO_OPTICAL``."""


def frame_name(name: str) -> str:
    return name.lstrip("/")


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(x, y, z, w) unit quaternion -> 3x3 rotation."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """3x3 rotation -> (x, y, z, w) unit quaternion."""
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(np.asarray(r, dtype=np.float64)).as_quat())


def slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
    else:
        th = np.arccos(d)
        q = (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)
    return cast(np.ndarray, q / np.linalg.norm(q))


def rigid(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(q)
    m[:3, 3] = t
    return m


def inverse_rigid(m: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


class TransformTree:
    """A TF buffer: static and time-stamped transforms ``parent -> child`` (the child frame's
    pose in the parent), looked up between any two connected frames at a time."""

    def __init__(self, tf_tolerance: float = 0.05, max_gap: float = 0.5) -> None:
        self.tolerance_ns = int(tf_tolerance * 1e9)
        self.max_gap_ns = int(max_gap * 1e9)
        self._static: dict[tuple[str, str], np.ndarray] = {}
        self._samples: dict[tuple[str, str], list[tuple[int, np.ndarray, np.ndarray]]] = (
            defaultdict(list)
        )
        self._dynamic: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._adjacent: dict[str, set[str]] = defaultdict(set)

    def add(
        self, parent: str, child: str, stamp_ns: int, t: np.ndarray, q: np.ndarray, static: bool
    ) -> None:
        parent, child = frame_name(parent), frame_name(child)
        key = (parent, child)
        if static:
            self._static[key] = rigid(t, q)
        else:
            self._samples[key].append((stamp_ns, np.asarray(t, float), np.asarray(q, float)))
            self._dynamic.pop(key, None)
        self._adjacent[parent].add(child)
        self._adjacent[child].add(parent)

    @property
    def frames(self) -> list[str]:
        return sorted(self._adjacent)

    def prune(self, before_ns: int) -> None:
        """Forget moving transforms stamped before ``before_ns`` (the horizon of a live buffer;
        the newest sample of each edge is kept)."""
        for key, samples in self._samples.items():
            newest = max(x[0] for x in samples) if samples else 0
            kept = [x for x in samples if x[0] >= min(before_ns, newest)]
            if len(kept) != len(samples):
                self._samples[key] = kept
                self._dynamic.pop(key, None)

    def _edge(self, key: tuple[str, str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if key not in self._dynamic:
            s = sorted(self._samples[key], key=lambda x: x[0])
            self._dynamic[key] = (
                np.array([x[0] for x in s], dtype=np.int64),
                np.array([x[1] for x in s]),
                np.array([x[2] for x in s]),
            )
        return self._dynamic[key]

    def _at(self, key: tuple[str, str], stamp_ns: int) -> np.ndarray | None:
        if key in self._static:
            return self._static[key]
        times, ts, qs = self._edge(key)
        if stamp_ns < times[0] - self.tolerance_ns or stamp_ns > times[-1] + self.tolerance_ns:
            return None
        k = int(np.searchsorted(times, stamp_ns))
        if k == 0:
            return rigid(ts[0], qs[0])
        if k >= len(times):
            return rigid(ts[-1], qs[-1])
        t0, t1 = times[k - 1], times[k]
        if t1 - t0 > self.max_gap_ns:
            return None
        a = (stamp_ns - t0) / (t1 - t0) if t1 > t0 else 0.0
        return rigid(ts[k - 1] + a * (ts[k] - ts[k - 1]), slerp(qs[k - 1], qs[k], a))

    def path(self, source: str, target: str) -> list[str] | None:
        """The frames from ``source`` to ``target`` (both included), None when unconnected."""
        source, target = frame_name(source), frame_name(target)
        if source not in self._adjacent or target not in self._adjacent:
            return None
        prev: dict[str, str | None] = {source: None}
        queue = deque([source])
        while queue:
            f = queue.popleft()
            if f == target:
                out = [f]
                while prev[out[-1]] is not None:
                    out.append(prev[out[-1]])  # type: ignore[arg-type]
                return out[::-1]
            for n in sorted(self._adjacent[f]):
                if n not in prev:
                    prev[n] = f
                    queue.append(n)
        return None

    def lookup(
        self, fixed: str, frame: str, stamp_ns: int, path: list[str] | None = None
    ) -> np.ndarray | None:
        """``frame``'s pose in ``fixed`` (4x4) at ``stamp_ns``; None when a moving edge on the
        way has no transform near that time (or the frames are unconnected)."""
        path = path if path is not None else self.path(fixed, frame)
        if path is None:
            return None
        out = np.eye(4)
        for a, b in itertools.pairwise(path):
            if (a, b) in self._static or (a, b) in self._samples:
                m = self._at((a, b), stamp_ns)
            else:
                m = self._at((b, a), stamp_ns)
                m = None if m is None else inverse_rigid(m)
            if m is None:
                return None
            out = out @ m
        return out
