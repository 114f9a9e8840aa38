"""2D occupancy grids at robot height (world x-y, metres).

Cell ``[iy, ix]`` covers ``origin + ([ix, ix+1), [iy, iy+1)) * resolution``. Values: FREE,
OCCUPIED, UNKNOWN. Used for the topometric map's metric layer (waypoint planning, entrances)
and, for synthetic scans, as ground truth.
"""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
from PIL import Image
from scipy import ndimage

from topofield.errors import ScanFormatError

__all__ = ["FREE", "OCCUPIED", "UNKNOWN", "OccupancyGrid"]

FREE = 0
OCCUPIED = 1
UNKNOWN = 2
_PNG_VALUE = {FREE: 255, OCCUPIED: 0, UNKNOWN: 128}
_CHUNK = 1 << 20
"""Points :meth:`OccupancyGrid.from_points` converts and counts at a time."""


@dataclass
class OccupancyGrid:
    """A top-down occupancy grid."""

    cells: np.ndarray
    """(H, W) uint8 of FREE / OCCUPIED / UNKNOWN, indexed [iy, ix]."""
    resolution: float
    """Cell size in metres."""
    origin: tuple[float, float]
    """World (x, y) of the lower corner of cell [0, 0]."""

    def __post_init__(self) -> None:
        if self.cells.ndim != 2:
            raise ValueError(f"occupancy cells must be 2D, got {self.cells.shape}")
        if not self.resolution > 0:
            raise ValueError("resolution must be positive")
        self.cells = np.asarray(self.cells, dtype=np.uint8)
        self.origin = (float(self.origin[0]), float(self.origin[1]))

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.cells.shape[0]), int(self.cells.shape[1]))

    @property
    def free(self) -> np.ndarray:
        """(H, W) bool, True where the robot may stand."""
        return cast(np.ndarray, self.cells == FREE)

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) world x, y -> (N, 2) int (ix, iy) (may lie outside the grid)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))[:, :2]
        cells = np.floor((xy - np.asarray(self.origin)) / self.resolution)
        return cast(np.ndarray, cells.astype(np.int64))

    def cell_to_world(self, cells: np.ndarray) -> np.ndarray:
        """(N, 2) int (ix, iy) -> (N, 2) world x, y of the cell centres."""
        cells = np.atleast_2d(np.asarray(cells, dtype=np.float64))
        return cast(np.ndarray, np.asarray(self.origin) + (cells + 0.5) * self.resolution)

    def inside(self, cells: np.ndarray) -> np.ndarray:
        cells = np.atleast_2d(cells)
        h, w = self.shape
        return (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)

    def is_free(self, xy: np.ndarray) -> np.ndarray:
        """(N,) bool: the cell of each world point is free."""
        c = self.world_to_cell(xy)
        ok = self.inside(c)
        out = np.zeros(len(c), dtype=bool)
        out[ok] = self.cells[c[ok, 1], c[ok, 0]] == FREE
        return out

    def nearest_free(self, xy: np.ndarray, max_distance: float = 1.0) -> np.ndarray | None:
        """World position of the free cell nearest to ``xy`` within ``max_distance`` metres."""
        free = self.free
        if not free.any():
            return None
        c = self.world_to_cell(np.asarray(xy))[0]
        h, w = self.shape
        r = max(1, int(np.ceil(max_distance / self.resolution)))
        x0, x1 = max(0, c[0] - r), min(w, c[0] + r + 1)
        y0, y1 = max(0, c[1] - r), min(h, c[1] + r + 1)
        if x0 >= x1 or y0 >= y1:
            return None
        ys, xs = np.nonzero(free[y0:y1, x0:x1])
        if len(xs) == 0:
            return None
        d = (xs + x0 - c[0]) ** 2 + (ys + y0 - c[1]) ** 2
        k = int(np.argmin(d))
        return cast(np.ndarray, self.cell_to_world(np.array([[xs[k] + x0, ys[k] + y0]]))[0])

    def inflated(self, radius: float) -> OccupancyGrid:
        """A copy whose occupied cells grow by ``radius`` metres (robot footprint)."""
        if radius <= 0:
            return OccupancyGrid(self.cells.copy(), self.resolution, self.origin)
        r = int(np.ceil(radius / self.resolution))
        yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
        disk = (xx**2 + yy**2) <= r * r
        grown = ndimage.binary_dilation(self.cells == OCCUPIED, structure=disk)
        cells = self.cells.copy()
        cells[grown] = OCCUPIED
        return OccupancyGrid(cells, self.resolution, self.origin)

    def traversed(self, path_xy: np.ndarray, radius: float = 0.3) -> OccupancyGrid:
        """A copy in which the unknown cells within ``radius`` metres of a camera path become
        free: the camera (carried by a robot or a person) passed there, also where it saw the
        floor only briefly (a doorway it walked through). Segments between consecutive path
        points that cross an occupied cell are gaps in the poses, not a walk, and are skipped.

        Args:
            path_xy: (N, 2) world x-y positions in time order, metres.
        """
        pts = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
        cells = self.cells.copy()
        if len(pts) == 0 or radius <= 0:
            return OccupancyGrid(cells, self.resolution, self.origin)
        step = self.resolution / 2
        walked = np.zeros(self.shape, dtype=bool)
        segments = [pts[:1]] + [
            pts[k][None]
            + np.linspace(0.0, 1.0, max(2, int(np.ceil(d / step)) + 1))[:, None]
            * (pts[k + 1] - pts[k])[None]
            for k, d in enumerate(np.linalg.norm(np.diff(pts, axis=0), axis=1))
        ]
        for seg in segments:
            c = self.world_to_cell(seg)
            c = c[self.inside(c)]
            if len(c) == 0 or (cells[c[:, 1], c[:, 0]] == OCCUPIED).any():
                continue
            walked[c[:, 1], c[:, 0]] = True
        r = int(np.ceil(radius / self.resolution))
        yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
        swept = ndimage.binary_dilation(walked, structure=(xx**2 + yy**2) <= r * r)
        cells[swept & (cells == UNKNOWN)] = FREE
        return OccupancyGrid(cells, self.resolution, self.origin)

    @classmethod
    def from_points(
        cls,
        points: np.ndarray | Sequence[np.ndarray],
        resolution: float = 0.05,
        floor_z: float | None = None,
        robot_height: float = 1.2,
        floor_band: float = 0.08,
        clearance: float = 0.1,
        min_hits: int = 2,
    ) -> OccupancyGrid:
        """Build a grid from world points (e.g. back-projected depth): an (N, 3) array, or
        a sequence of them (one per frame: the same grid as from their concatenation, without
        making it).

        A cell is OCCUPIED when at least ``min_hits`` points lie between ``floor + clearance``
        and ``floor + robot_height``; FREE when it has floor points (within ``floor_band`` of the
        floor) and is not occupied; UNKNOWN otherwise. The floor is the 2nd percentile of z
        unless given.
        """
        # in chunks of a million points, each in float64 as a whole would be (issue 27 item 4:
        # a long scan's tens of millions of points no longer take several copies of them at once)
        parts = [points] if isinstance(points, np.ndarray) else list(points)
        chunks = [(a, s) for a in parts for s in range(0, len(a), _CHUNK)]

        def finite(chunk: tuple[np.ndarray, int]) -> np.ndarray:
            a, s = chunk
            c = np.asarray(a[s : s + _CHUNK], dtype=np.float64).reshape(-1, 3)
            return c[np.all(np.isfinite(c), axis=1)]

        lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
        zs, n = np.empty(sum(len(a) for a in parts), dtype=np.float64), 0
        for chunk in chunks:
            c = finite(chunk)
            if len(c):
                lo, hi = np.minimum(lo, c[:, :2].min(axis=0)), np.maximum(hi, c[:, :2].max(axis=0))
                zs[n : n + len(c)] = c[:, 2]
                n += len(c)
        if n == 0:
            raise ValueError("no points to build an occupancy grid from")
        fz = float(np.percentile(zs[:n], 2)) if floor_z is None else float(floor_z)
        del zs
        lo = lo - 2 * resolution
        hi = hi + 2 * resolution
        w, h = (np.ceil((hi - lo) / resolution).astype(int) + 1).tolist()
        occ_count = np.zeros(w * h, dtype=np.int64)
        floor_count = np.zeros(w * h, dtype=np.int64)
        for chunk in chunks:
            c = finite(chunk)
            cells_xy = np.floor((c[:, :2] - lo) / resolution).astype(np.int64)
            flat = cells_xy[:, 1] * w + cells_xy[:, 0]
            z = c[:, 2] - fz
            obstacle = (z > clearance) & (z < robot_height)
            floor = np.abs(z) <= floor_band
            occ_count += np.bincount(flat[obstacle], minlength=w * h)
            floor_count += np.bincount(flat[floor], minlength=w * h)
        occ_count, floor_count = occ_count.reshape(h, w), floor_count.reshape(h, w)
        cells = np.full((h, w), UNKNOWN, dtype=np.uint8)
        cells[floor_count > 0] = FREE
        cells[occ_count >= min_hits] = OCCUPIED
        # close pinholes in the floor left by sparse sampling (a free cell surrounded by free)
        free = cells == FREE
        filled = ndimage.binary_closing(free, structure=np.ones((3, 3)), iterations=1)
        cells[(cells == UNKNOWN) & filled] = FREE
        return cls(cells, resolution, (float(lo[0]), float(lo[1])))

    # --- io -----------------------------------------------------------------------------------
    def meta(self) -> dict[str, Any]:
        h, w = self.shape
        return {
            "resolution": self.resolution,
            "origin": list(self.origin),
            "width": w,
            "height": h,
            "encoding": "png: 255 free, 0 occupied, 128 unknown; row 0 = lowest y",
        }

    def to_png_bytes(self) -> bytes:
        lut = np.zeros(256, dtype=np.uint8)
        for k, v in _PNG_VALUE.items():
            lut[k] = v
        buf = io.BytesIO()
        Image.fromarray(lut[self.cells], "L").save(buf, format="PNG")
        return buf.getvalue()

    def save(self, png_path: Path, json_path: Path) -> None:
        from topofield.atomic_files import atomic_write_bytes, atomic_write_text

        atomic_write_bytes(Path(png_path), self.to_png_bytes())
        atomic_write_text(Path(json_path), json.dumps(self.meta(), indent=1))

    @classmethod
    def from_png_bytes(
        cls, data: bytes, meta: dict[str, Any], where: str = "occupancy"
    ) -> OccupancyGrid:
        try:
            arr = np.asarray(Image.open(io.BytesIO(data)).convert("L"))
        except Exception as exc:
            raise ScanFormatError(f"cannot decode occupancy PNG ({exc})", where) from exc
        cells = np.full(arr.shape, UNKNOWN, dtype=np.uint8)
        cells[arr >= 192] = FREE
        cells[arr < 64] = OCCUPIED
        try:
            return cls(cells, float(meta["resolution"]), tuple(meta["origin"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ScanFormatError(f"occupancy metadata malformed: {exc}", where) from exc

    @classmethod
    def load(cls, png_path: Path, json_path: Path) -> OccupancyGrid:
        png_path, json_path = Path(png_path), Path(json_path)
        for p in (png_path, json_path):
            if not p.is_file():
                raise ScanFormatError("occupancy grid file not found", p)
        try:
            meta = json.loads(json_path.read_text())
        except json.JSONDecodeError as exc:
            raise ScanFormatError(f"not valid JSON: {exc}", json_path) from exc
        return cls.from_png_bytes(png_path.read_bytes(), meta, str(png_path))
