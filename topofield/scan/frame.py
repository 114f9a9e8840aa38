"""One posed RGB-D frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from topofield.scan.camera import Intrinsics, backproject, pixel_grid

__all__ = ["Frame"]


@dataclass
class Frame:
    """A posed RGB-D frame in the world frame.

    ``rgb`` and ``depth`` share one pixel grid (readers resize colour to depth when a dataset
    stores them at different resolutions).
    """

    index: int
    """Position of the frame in its scan."""
    name: str
    """The frame's name on disk (e.g. ``"000042"``)."""
    rgb: np.ndarray
    """(H, W, 3) uint8 colour."""
    depth: np.ndarray
    """(H, W) float32 depth in metres along the optical axis, 0 = missing."""
    pose: np.ndarray
    """(4, 4) float64 camera-to-world, OpenCV camera axes (x right, y down, z forward)."""
    intrinsics: Intrinsics
    """The camera of this frame."""
    instances: np.ndarray | None = None
    """Optional (H, W) int32 instance id per pixel, 0 = no instance."""

    def __post_init__(self) -> None:
        h, w = self.depth.shape[:2]
        if self.rgb.shape != (h, w, 3) or self.rgb.dtype != np.uint8:
            raise ValueError(
                f"frame {self.name}: rgb must be ({h}, {w}, 3) uint8 to match depth, "
                f"got {self.rgb.shape} {self.rgb.dtype}"
            )
        if self.depth.dtype != np.float32:
            raise ValueError(
                f"frame {self.name}: depth must be float32 metres, got {self.depth.dtype}"
            )
        if (w, h) != (self.intrinsics.width, self.intrinsics.height):
            raise ValueError(
                f"frame {self.name}: image is {w}x{h} but intrinsics are for "
                f"{self.intrinsics.width}x{self.intrinsics.height}"
            )
        if self.instances is not None and self.instances.shape != (h, w):
            raise ValueError(
                f"frame {self.name}: instance map must be ({h}, {w}), got {self.instances.shape}"
            )

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])

    @property
    def camera_center(self) -> np.ndarray:
        """(3,) camera position in the world, metres."""
        return self.pose[:3, 3].copy()

    def points(
        self, stride: int = 1, min_depth: float = 1e-3, max_depth: float = np.inf
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Back-project every ``stride``-th pixel.

        Returns ``(points (N, 3) float32 world, valid (N,) bool, pixels (N, 2) int (u, v))``.
        """
        pixels = pixel_grid(self.width, self.height, stride)
        pts, valid = backproject(
            self.depth, self.intrinsics, self.pose, pixels, min_depth, max_depth
        )
        return pts, valid, pixels
