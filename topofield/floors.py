"""Floors from geometry: the storeys of a scan and the stairs between them (issue 27).

After HOV-SG's floor segmentation (Werby et al. 2024: a histogram of the heights of the scene's
points, its peaks the floors and ceilings), with two changes that make it hold in furnished
rooms: only surfaces that face up count towards floors (down-facing ones towards ceilings), so
walls add nothing; and a floor must carry cameras, so a bed or a wardrobe top is never a floor.

1. Surface points of a sample of frames, each with the normal its depth neighbours give,
   weighted by the area a pixel covers (depth squared).
2. Camera levels: the heights the poses cluster at (a handheld or robot camera stays at one
   height above the floor it stands on; the frames on stairs lie between levels).
3. Per camera level, the floor: the strongest peak of the up-facing heights below it; the
   ceiling: the strongest down-facing peak between that floor and the next. A storey's height
   band runs from the middle of the slab below to the middle of the slab above.
4. Stairs: runs of frames whose camera climbs from one level to the next (the xy they cover),
   and patches of up-facing surface whose height ramps across the gap between two floors (a
   flight seen from the floor below or above).

```python
layout = find_floors(scan)
layout.floors          # [Floor(index=0, z_min=..., z_max=..., floor_z=0.0, ...), ...]
layout.floor_of(xyz)   # (N,) storey of each point
layout.stairs          # [Stairs(index=0, floors=(0, 1), xy_min=..., xy_max=..., ...)]
```
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import ndimage
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks

from topofield.scan.frame import Frame
from topofield.scan.scan import Scan

if TYPE_CHECKING:
    from topofield.scan.regions import RegionLayout

__all__ = [
    "Floor",
    "FloorConfig",
    "FloorLayout",
    "Stairs",
    "SurfaceSample",
    "find_floors",
    "floor_of",
    "floors_from_surfaces",
    "layout_of_floor",
    "region_floor",
    "sample_surfaces",
]


@dataclass(frozen=True)
class FloorConfig:
    """How floors and stairs are found."""

    max_frames: int = 200
    """Frames sampled (evenly over the scan) for surface points; every pose counts for the
    camera levels."""
    pixel_stride: int = 4
    """Every n-th pixel of a frame in each direction."""
    bin_size: float = 0.02
    """Histogram bin of the heights, metres."""
    up_normal: float = 0.9
    """Least |normal z| of a surface that faces up (or down)."""
    min_storey: float = 2.0
    """Least floor-to-floor height, metres: camera levels and floors closer than this merge."""
    camera_bin: float = 0.05
    """Histogram bin of the camera heights, metres."""
    min_level_share: float = 0.05
    """Least share of the frames at one camera level for it to be a storey's."""
    max_camera_height: float = 2.5
    """Highest the camera stands above the floor it walks on, metres."""
    level_tolerance: float = 0.3
    """Frames farther than this from every camera level (metres) are between storeys."""
    default_slab: float = 0.3
    """Slab thickness assumed where no ceiling is seen below a floor, metres."""
    max_slab: float = 0.6
    """Thickest slab (ceiling to the floor above) a ceiling is looked for in, metres."""
    stair_cell: float = 0.2
    """Cell of the grid the up-facing surfaces between floors are gathered on, metres."""
    min_stair_rise: float = 0.6
    """Least share of the floor-to-floor height a patch of surface must climb to be stairs."""
    stair_margin: float = 0.3
    """Margin round the camera positions of a climb, metres (the stairs' half width)."""


@dataclass(frozen=True)
class Floor:
    """One storey: everything whose height lies in ``[z_min, z_max)``."""

    index: int
    """0 for the lowest storey, upwards."""
    z_min: float
    """Lower end of the band (the middle of the slab below; for the lowest storey the lowest
    surface seen), metres."""
    z_max: float
    """Upper end of the band (the middle of the slab above; for the top storey the highest
    surface seen), metres."""
    floor_z: float
    """Height of the storey's floor, metres."""
    ceiling_z: float | None = None
    """Height of its ceiling, metres (None: not seen)."""
    camera_z: float | None = None
    """Height of the cameras that walked it, metres."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "z_min": self.z_min,
            "z_max": self.z_max,
            "floor_z": self.floor_z,
            "ceiling_z": self.ceiling_z,
            "camera_z": self.camera_z,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Floor:
        def opt(key: str) -> float | None:
            return None if d.get(key) is None else float(d[key])

        return cls(
            int(d["index"]),
            float(d["z_min"]),
            float(d["z_max"]),
            float(d["floor_z"]),
            opt("ceiling_z"),
            opt("camera_z"),
        )


@dataclass(frozen=True)
class Stairs:
    """A connector between two storeys: where the walk or the surfaces climb from one floor to
    the next."""

    index: int
    floors: tuple[int, int]
    """(lower, upper) storey."""
    xy_min: tuple[float, float]
    """World (x, y) minimum corner of its footprint, metres."""
    xy_max: tuple[float, float]
    """World (x, y) maximum corner, metres."""
    source: str
    """``"poses"`` (the camera climbed), ``"geometry"`` (the surfaces ramp) or ``"both"``."""
    foot: tuple[float, float] | None = None
    """World (x, y) where the flight leaves the lower storey (the climb's first camera, or
    the low end of the ramp of surface), metres; None: not known (which end is which is then
    left to the storeys' occupancy grids)."""
    head: tuple[float, float] | None = None
    """World (x, y) where the flight reaches the upper storey, metres; None: not known."""

    @property
    def area(self) -> float:
        """Footprint area, square metres."""
        return float((self.xy_max[0] - self.xy_min[0]) * (self.xy_max[1] - self.xy_min[1]))

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "floors": list(self.floors),
            "xy_min": list(self.xy_min),
            "xy_max": list(self.xy_max),
            "source": self.source,
            **({"foot": list(self.foot)} if self.foot is not None else {}),
            **({"head": list(self.head)} if self.head is not None else {}),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Stairs:
        (x0, y0), (x1, y1) = (tuple(float(v) for v in d[k]) for k in ("xy_min", "xy_max"))

        def end(key: str) -> tuple[float, float] | None:
            if d.get(key) is None:
                return None
            x, y = (float(v) for v in d[key])
            return (x, y)

        return cls(
            int(d["index"]),
            (int(d["floors"][0]), int(d["floors"][1])),
            (x0, y0),
            (x1, y1),
            str(d["source"]),
            end("foot"),
            end("head"),
        )


_GRAZING = 1.0 / np.tan(np.radians(10.0))
"""Depth change per radian of a surface seen 10 degrees from grazing, as a share of depth."""
_CAMERA_HEIGHT = 1.3
"""Camera height above the floor assumed where no floor is seen below a camera level, metres."""


def floor_of(floors: Sequence[Floor], points: np.ndarray) -> np.ndarray:
    """(N,) index of the storey of each (N, 3) world point (or each of (N,) heights); below the
    lowest band: 0, above the highest: the top storey."""
    p = np.asarray(points, dtype=np.float64)
    z = p[:, 2] if p.ndim == 2 else p
    bounds = np.array([f.z_max for f in sorted(floors, key=lambda f: f.index)[:-1]])
    return np.searchsorted(bounds, z, side="right").astype(np.int64)


@dataclass
class FloorLayout:
    """The storeys of a scan and the stairs between them."""

    floors: list[Floor]
    """Bottom up; ``floors[k].index == k``; at least one."""
    stairs: list[Stairs]

    def floor_of(self, points: np.ndarray) -> np.ndarray:
        """(N,) storey of each (N, 3) world point (:func:`floor_of`)."""
        return floor_of(self.floors, points)

    def to_dict(self) -> dict[str, Any]:
        return {
            "floors": [f.to_dict() for f in self.floors],
            "stairs": [s.to_dict() for s in self.stairs],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FloorLayout:
        """Inverse of :meth:`to_dict`; ``ValueError`` on a malformed record."""
        try:
            floors = [Floor.from_dict(f) for f in d["floors"]]
            stairs = [Stairs.from_dict(s) for s in d.get("stairs", [])]
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ValueError(f"malformed floor layout: {exc!r}") from exc
        if not floors or [f.index for f in floors] != list(range(len(floors))):
            raise ValueError("a floor layout needs floors indexed 0, 1, ... bottom up")
        return cls(floors, stairs)


@dataclass
class SurfaceSample:
    """Surface points of a sample of frames, with their normals and area weights."""

    points: np.ndarray
    """(N, 3) world points, metres."""
    normals: np.ndarray
    """(N, 3) unit world normals, facing the camera that saw them."""
    weights: np.ndarray
    """(N,) area each point stands for (depth squared), square metres up to a constant."""


def _frame_surfaces(
    frame: Frame, stride: int, depth_range: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points, normals and weights of every ``stride``-th pixel of one frame whose right
    and lower neighbours (``stride`` pixels away) lie on the same surface."""
    d = np.asarray(frame.depth, dtype=np.float64)
    h, w = d.shape
    lo, hi = depth_range
    d = np.where((d > lo) & (d <= hi), d, 0.0)
    v, u = np.mgrid[0 : h - stride : stride, 0 : w - stride : stride]
    z0, zu, zv = d[v, u], d[v, u + stride], d[v + stride, u]
    intr = frame.intrinsics
    # a jump larger than a surface 80 degrees from facing the camera makes over the angle
    # between the two pixels is an edge, not a surface
    step = z0 * _GRAZING * stride / min(intr.fx, intr.fy) + 0.02
    ok = (z0 > 0) & (zu > 0) & (zv > 0) & (np.abs(zu - z0) < step) & (np.abs(zv - z0) < step)

    def cam(uu: np.ndarray, vv: np.ndarray, zz: np.ndarray) -> np.ndarray:
        return np.stack([(uu - intr.cx) / intr.fx * zz, (vv - intr.cy) / intr.fy * zz, zz], -1)

    u, v, z0, zu, zv = u[ok], v[ok], z0[ok], zu[ok], zv[ok]
    p0 = cam(u, v, z0)
    n = np.cross(cam(u + stride, v, zu) - p0, cam(u, v + stride, zv) - p0)
    norm = np.linalg.norm(n, axis=1)
    good = norm > 1e-12
    p0, n, norm, z0 = p0[good], n[good], norm[good], z0[good]
    n /= norm[:, None]
    n *= np.where(np.einsum("ij,ij->i", n, p0) > 0, -1.0, 1.0)[:, None]  # towards the camera
    rot, t = frame.pose[:3, :3], frame.pose[:3, 3]
    return p0 @ rot.T + t, n @ rot.T, z0 * z0


def sample_surfaces(
    scan: Scan, max_frames: int = 200, stride: int = 4, indices: Sequence[int] | None = None
) -> SurfaceSample:
    """Surface points with normals of up to ``max_frames`` frames spread evenly over ``scan``
    (or of the frames at ``indices``)."""
    if indices is None:
        n = len(scan)
        indices = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int)).tolist()
    pts, nrm, wts = [], [], []
    for frame in scan.frames(indices):
        p, nn, ww = _frame_surfaces(frame, stride, scan.depth_range)
        pts.append(p)
        nrm.append(nn)
        wts.append(ww)
    if not pts:
        empty = np.zeros((0, 3))
        return SurfaceSample(empty, empty, np.zeros(0))
    return SurfaceSample(np.concatenate(pts), np.concatenate(nrm), np.concatenate(wts))


def _histogram(z: np.ndarray, w: np.ndarray, lo: float, bins: int, size: float) -> np.ndarray:
    idx = np.clip(((z - lo) / size).astype(np.int64), 0, bins - 1)
    return np.bincount(idx, weights=w, minlength=bins).astype(np.float64)


def _camera_levels(z: np.ndarray, cfg: FloorConfig) -> list[float]:
    """Heights the cameras cluster at, bottom up (peaks of their histogram, at least
    ``min_storey`` apart, each holding ``min_level_share`` of the frames)."""
    lo = float(z.min()) - 2 * cfg.camera_bin
    bins = int(np.ceil((float(z.max()) + 2 * cfg.camera_bin - lo) / cfg.camera_bin)) + 1
    hist = gaussian_filter1d(_histogram(z, np.ones(len(z)), lo, bins, cfg.camera_bin), 1.0)
    peaks, _ = find_peaks(np.r_[0.0, hist, 0.0])
    peaks -= 1
    order = sorted(peaks, key=lambda p: -hist[p])
    chosen: list[float] = []
    for p in order:
        centre = lo + (p + 0.5) * cfg.camera_bin
        near = np.abs(z - centre) <= cfg.level_tolerance
        if near.sum() < max(2, cfg.min_level_share * len(z)):
            continue
        level = float(np.median(z[near]))
        if all(abs(level - c) >= cfg.min_storey for c in chosen):
            chosen.append(level)
    return sorted(chosen)


def _peak_in(z: np.ndarray, w: np.ndarray, lo: float, hi: float, cfg: FloorConfig) -> float | None:
    """Height of the strongest peak of the weighted heights in [lo, hi], refined to the
    weighted mean within two bins of it; None when no surface lies there."""
    m = (z >= lo) & (z <= hi)
    if not m.any():
        return None
    bins = int(np.ceil((hi - lo) / cfg.bin_size)) + 1
    hist = gaussian_filter1d(_histogram(z[m], w[m], lo, bins, cfg.bin_size), 1.0)
    centre = lo + (int(np.argmax(hist)) + 0.5) * cfg.bin_size
    near = m & (np.abs(z - centre) <= 2 * cfg.bin_size)
    if not near.any():
        return float(centre)
    return float(np.average(z[near], weights=w[near]))


def find_floors(scan: Scan, config: FloorConfig | None = None) -> FloorLayout:
    """The storeys of ``scan`` and the stairs between them, from its depth and poses.

    A scan that never leaves one storey gets one floor, whose band holds everything.
    """
    cfg = config or FloorConfig()
    if len(scan) == 0:
        raise ValueError("find_floors: the scan has no frames")
    cams = scan.camera_centers
    surf = sample_surfaces(scan, cfg.max_frames, cfg.pixel_stride)
    return floors_from_surfaces(cams, surf, cfg)


def floors_from_surfaces(
    cameras: np.ndarray, surfaces: SurfaceSample, config: FloorConfig | None = None
) -> FloorLayout:
    """:func:`find_floors` on given camera positions (F, 3) (in walk order) and surface points."""
    cfg = config or FloorConfig()
    cz = cameras[:, 2]
    nz = surfaces.normals[:, 2] if len(surfaces.points) else np.zeros(0)
    up, down = nz >= cfg.up_normal, nz <= -cfg.up_normal
    zu, wu = surfaces.points[up, 2], surfaces.weights[up]
    zd, wd = surfaces.points[down, 2], surfaces.weights[down]
    levels = _camera_levels(cz, cfg) or [float(np.median(cz))]
    found = [_peak_in(zu, wu, c - cfg.max_camera_height, c - 0.1, cfg) for c in levels]
    seen = [c - f for c, f in zip(levels, found, strict=True) if f is not None]
    rig = float(np.median(seen)) if seen else _CAMERA_HEIGHT  # the camera above its floor
    floor_z = [c - rig if f is None else f for c, f in zip(levels, found, strict=True)]
    ceilings: list[float | None] = []
    for k, f in enumerate(floor_z):
        # a ceiling is above the cameras, and (below another storey) under its slab
        if k + 1 < len(floor_z):
            lo, hi = max(levels[k] + 0.1, floor_z[k + 1] - cfg.max_slab), floor_z[k + 1] - 0.02
        else:
            lo, hi = levels[k] + 0.1, f + 2 * cfg.min_storey
        ceilings.append(_peak_in(zd, wd, lo, hi, cfg) if lo < hi else None)
    bounds = []
    for k in range(len(floor_z) - 1):
        ceiling = ceilings[k]
        bounds.append(
            (ceiling + floor_z[k + 1]) / 2
            if ceiling is not None
            else floor_z[k + 1] - cfg.default_slab / 2
        )
    half_slab = (floor_z[1] - bounds[0]) if bounds else cfg.default_slab / 2
    # the outer ends of the bands hold every surface point seen
    zs = surfaces.points[:, 2]
    lowest = min(floor_z[0] - half_slab, float(zs.min()) if len(zs) else np.inf)
    top = ceilings[-1] if ceilings[-1] is not None else floor_z[-1] + cfg.min_storey
    highest = max(float(top) + half_slab, float(zs.max()) if len(zs) else -np.inf)
    floors = []
    for k, f in enumerate(floor_z):
        z_min = bounds[k - 1] if k > 0 else lowest
        z_max = bounds[k] if k < len(bounds) else highest
        floors.append(
            Floor(
                k,
                round(z_min, 4),
                round(z_max, 4),
                round(f, 4),
                None if ceilings[k] is None else round(float(ceilings[k]), 4),  # type: ignore[arg-type]
                round(levels[k], 4),
            )
        )
    stairs = _stairs_from_poses(cameras, levels, cfg)
    stairs = _merge(stairs, _stairs_from_surfaces(surfaces.points[up], floor_z, cfg))
    return FloorLayout(floors, [_renumber(s, i) for i, s in enumerate(stairs)])


def _renumber(s: Stairs, index: int) -> Stairs:
    return replace(s, index=index)


def _xy(p: np.ndarray) -> tuple[float, float]:
    return (round(float(p[0]), 3), round(float(p[1]), 3))


def _stairs_from_poses(cameras: np.ndarray, levels: list[float], cfg: FloorConfig) -> list[Stairs]:
    """Runs of frames between two camera levels that go from one level to the next."""
    if len(levels) < 2:
        return []
    cz = cameras[:, 2]
    lv = np.array(levels)
    dist = np.abs(cz[:, None] - lv[None, :])
    level = np.where(dist.min(axis=1) <= cfg.level_tolerance, dist.argmin(axis=1), -1)
    out: list[Stairs] = []
    i, n = 0, len(cz)
    while i < n:
        if level[i] >= 0:
            i += 1
            continue
        j = i
        while j < n and level[j] < 0:
            j += 1
        before = level[i - 1] if i > 0 else -1
        after = level[j] if j < n else -1
        if before >= 0 and after >= 0 and abs(int(after) - int(before)) == 1:
            xy = cameras[max(0, i - 1) : min(n, j + 1), :2]
            m = cfg.stair_margin
            lo, hi = xy.min(axis=0) - m, xy.max(axis=0) + m
            pair = (int(min(before, after)), int(max(before, after)))
            # the walk's first and last camera of the climb: the lower and the upper end
            ends = (xy[0], xy[-1]) if after > before else (xy[-1], xy[0])
            out.append(Stairs(0, pair, _xy(lo), _xy(hi), "poses", _xy(ends[0]), _xy(ends[1])))
        i = j
    return out


def _stairs_from_surfaces(
    points: np.ndarray, floor_z: list[float], cfg: FloorConfig
) -> list[Stairs]:
    """Connected patches of up-facing surface between two floors whose height climbs most of
    the way from one to the other, steadily along the patch's long axis."""
    out: list[Stairs] = []
    for k in range(len(floor_z) - 1):
        z0, z1 = floor_z[k], floor_z[k + 1]
        gap = z1 - z0
        m = (points[:, 2] > z0 + 0.08) & (points[:, 2] < z1 - 0.08)
        p = points[m]
        if len(p) < 10:
            continue
        lo = p[:, :2].min(axis=0)
        ij = np.floor((p[:, :2] - lo) / cfg.stair_cell).astype(np.int64)
        shape = tuple(int(v) for v in ij.max(axis=0) + 1)
        flat = ij[:, 0] * shape[1] + ij[:, 1]
        count = np.bincount(flat, minlength=shape[0] * shape[1])
        zsum = np.bincount(flat, weights=p[:, 2], minlength=shape[0] * shape[1])
        occupied = (count >= 3).reshape(shape)
        height = np.where(count > 0, zsum / np.maximum(count, 1), np.nan).reshape(shape)
        # a tread or two the sample missed must not cut a flight in two: join over one cell
        joined = ndimage.binary_dilation(occupied, structure=np.ones((3, 3)))
        labels, n_lab = ndimage.label(joined, structure=np.ones((3, 3)))
        for lab in range(1, n_lab + 1):
            cells = np.argwhere((labels == lab) & occupied)
            if len(cells) < 4:
                continue
            zc = height[cells[:, 0], cells[:, 1]]
            if np.ptp(zc) < cfg.min_stair_rise * gap:
                continue
            xy = (cells + 0.5) * cfg.stair_cell + lo
            centred = xy - xy.mean(axis=0)
            axis = np.linalg.svd(centred, full_matrices=False)[2][0]
            along = centred @ axis
            if np.std(along) < 1e-6:
                continue
            corr = float(np.corrcoef(along, zc)[0, 1])
            if abs(corr) < 0.8:
                continue
            a, b = (
                cells.min(axis=0) * cfg.stair_cell + lo,
                (cells.max(axis=0) + 1) * cfg.stair_cell + lo,
            )
            # the ramp's low and high ends along its axis
            up = axis if corr > 0 else -axis
            mid = xy.mean(axis=0)
            reach = centred @ up
            foot, head = mid + up * float(reach.min()), mid + up * float(reach.max())
            out.append(Stairs(0, (k, k + 1), _xy(a), _xy(b), "geometry", _xy(foot), _xy(head)))
    return out


def _overlap(a: Stairs, b: Stairs) -> float:
    """Area of the intersection of two footprints, square metres."""
    w = min(a.xy_max[0], b.xy_max[0]) - max(a.xy_min[0], b.xy_min[0])
    h = min(a.xy_max[1], b.xy_max[1]) - max(a.xy_min[1], b.xy_min[1])
    return max(0.0, w) * max(0.0, h)


def _merge(from_poses: list[Stairs], from_geometry: list[Stairs]) -> list[Stairs]:
    """One connector per flight: a climb and a ramp of surface that overlap are one (with the
    surface's footprint); repeated climbs of one flight are one."""
    out: list[Stairs] = []
    for s in [*from_geometry, *from_poses]:
        same = next(
            (k for k, o in enumerate(out) if o.floors == s.floors and _overlap(o, s) > 0), None
        )
        if same is None:
            out.append(s)
            continue
        o = out[same]
        if o.source == "poses" and s.source == "poses":  # two climbs: their union
            out[same] = replace(
                o,
                xy_min=(min(o.xy_min[0], s.xy_min[0]), min(o.xy_min[1], s.xy_min[1])),
                xy_max=(max(o.xy_max[0], s.xy_max[0]), max(o.xy_max[1], s.xy_max[1])),
            )
        elif o.source != s.source:  # the ramp's footprint and ends (the walk's where unknown)
            out[same] = replace(o, source="both", foot=o.foot or s.foot, head=o.head or s.head)
    return sorted(out, key=lambda s: (s.floors, s.xy_min))


def region_floor(floors: Sequence[Floor], z_min: float | None, z_max: float | None) -> int | None:
    """The storey of a room whose heights span ``[z_min, z_max]``: the storey holding its
    middle (its floor 0.1 m up where it has no top); None where it has no height at all (a
    layout drawn in 2-D: its rooms are on every storey)."""
    if z_min is None and z_max is None:
        return None
    if z_max is None:
        mid = float(z_min) + 0.1  # type: ignore[arg-type]
    elif z_min is None:
        mid = float(z_max) - 0.1
    else:
        mid = 0.5 * (float(z_min) + float(z_max))
    return int(floor_of(floors, np.array([float(mid)]))[0])


def layout_of_floor(layout: RegionLayout, floors: Sequence[Floor], floor: int) -> RegionLayout:
    """The rooms of ``layout`` on storey ``floor`` (:func:`region_floor`; rooms without
    heights are on every storey), in the layout's order, with its meta."""
    from topofield.scan.regions import RegionLayout

    kept = [r for r in layout.regions if region_floor(floors, r.z_min, r.z_max) in (None, floor)]
    return RegionLayout(kept, layout.meta)
