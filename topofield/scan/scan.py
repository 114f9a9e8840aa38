"""A posed RGB-D scan: metadata in memory, frames loaded lazily on access."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from topofield.scan.camera import Intrinsics
from topofield.scan.frame import Frame
from topofield.scan.instances import InstanceTable
from topofield.scan.regions import RegionLayout

__all__ = ["Scan", "ScanBounds"]


@dataclass(frozen=True)
class ScanBounds:
    """Axis-aligned world bounds of a scan's points, metres."""

    lo: np.ndarray
    """(3,) minimum corner."""
    hi: np.ndarray
    """(3,) maximum corner."""


@dataclass
class Scan:
    """Metadata of a scan plus a loader that reads one frame at a time.

    A 2,000-frame scan costs only its poses in memory; ``scan[i]`` reads frame ``i`` from disk.
    Readers in :mod:`topofield.scan.formats` build these.
    """

    name: str
    """Human-readable name (usually the directory name)."""
    frame_names: list[str]
    """Frame names in order."""
    poses: np.ndarray
    """(F, 4, 4) float64 camera-to-world, OpenCV axes."""
    intrinsics: list[Intrinsics]
    """One camera per frame (often all the same object)."""
    loader: Callable[[int], Frame] = field(repr=False)
    """Reads frame ``i`` (rgb, depth, instances) from disk."""
    regions: RegionLayout | None = None
    """The region layout, when the scan has one."""
    instance_table: InstanceTable = field(default_factory=InstanceTable)
    """Instance id -> label (and optional 3D box) for the scan's instance masks."""
    depth_range: tuple[float, float] = (0.1, 10.0)
    """Depth readings outside (min, max] metres are treated as missing."""
    source: Path | None = None
    """Where the scan was read from."""
    format: str = "native"
    """Name of the format it was read from."""

    def __post_init__(self) -> None:
        n = len(self.frame_names)
        if self.poses.shape != (n, 4, 4):
            raise ValueError(f"poses must be ({n}, 4, 4), got {self.poses.shape}")
        if len(self.intrinsics) != n:
            raise ValueError(f"need one intrinsics per frame ({n}), got {len(self.intrinsics)}")

    def __len__(self) -> int:
        return len(self.frame_names)

    def __getitem__(self, index: int) -> Frame:
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"frame index {index} out of range for {n} frames")
        return self.loader(index % n)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self.loader(i)

    def frames(self, indices: Sequence[int]) -> Iterator[Frame]:
        """Iterate the frames at ``indices`` (loaded one at a time)."""
        for i in indices:
            yield self[int(i)]

    @property
    def camera_centers(self) -> np.ndarray:
        """(F, 3) camera positions, metres."""
        return self.poses[:, :3, 3].copy()

    def split(self, every: int = 1, holdout: int = 0) -> tuple[list[int], list[int]]:
        """Train / held-out frame indices: every ``every``-th frame trains; when ``holdout`` > 0,
        every ``holdout``-th of the remaining frames is held out for evaluation."""
        if every < 1:
            raise ValueError("every must be >= 1")
        train = list(range(0, len(self), every))
        rest = [i for i in range(len(self)) if i % every != 0]
        test = rest[::holdout] if holdout > 0 else []
        return train, test

    def bounds(self, stride: int = 8, frame_step: int = 1) -> ScanBounds:
        """World bounds of the back-projected points (sparsely sampled)."""
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for frame in self.frames(range(0, len(self), frame_step)):
            pts, valid, _ = frame.points(stride, *self.depth_range)
            if valid.any():
                lo = np.minimum(lo, pts[valid].min(axis=0))
                hi = np.maximum(hi, pts[valid].max(axis=0))
        if not np.all(np.isfinite(lo)):
            raise ValueError(f"scan {self.name} has no valid depth")
        return ScanBounds(lo, hi)
