"""A weight-free, class-agnostic detector from depth alone (registry name ``"geometric"``).

For a scan with no instance masks and no open-vocabulary model on disk. Per frame, on a pixel
grid of every ``stride``-th pixel, in the world frame (metres, z up):

1. **Structure out.** Per-pixel normals from the back-projected depth. The floor and the
   ceiling are the lowest up-facing and highest down-facing horizontal planes seen so far (a
   height histogram); every point within ``floor_band`` / ``ceiling_band`` of them goes.
   Walls are vertical planes: pixels with a horizontal normal grow into planar patches (same
   normal, same offset, 3D neighbours); coplanar patches of one frame group, and a group that
   spans ``wall_min_width`` along the plane and reaches ``wall_min_top`` above the floor is a
   wall (furniture fronts are narrower or lower). Walls are kept in a registry, so a wall seen
   close up, too little of it for the test, still goes once it was seen whole from afar; points
   within ``wall_band`` of a registered wall's plane and span are wall.
2. **Clusters.** What is left splits into connected pieces: neighbouring pixels whose 3D points
   lie within ``link_distance`` (grown with depth) are one piece; pieces too small or too large
   for furniture are dropped. Each piece is one detection, its mask upsampled to the frame.
3. **Tracks.** A piece's points, in voxels of ``track_voxel``, are compared with the voxels the
   tracks so far own: it takes the id of the track owning the largest share of its voxels (at
   least ``match_overlap``), else a new id. Pieces of one frame with the same id merge. The ids
   are stable across frames and across passes over the same frames (the build's targets, its
   map, its room naming).

Labels: the class of the vocabulary whose "a photo of a <class>" text is nearest the crop in the
image encoder's space, accumulated per track, when an encoder that embeds text is given
(``labeler``, e.g. CLIP); else every detection is ``object``. Every detection scores ``score``.

One instance per scan: the registries (floor, walls, tracks) describe one world.
:meth:`GeometricDetector.prepare` fills the floor and wall registries from a sample of the scan's
frames before the first :meth:`~GeometricDetector.detect` (the build does this); without it
they are learnt along the way.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from topofield.errors import InputError
from topofield.perception.detectors import mask_bbox
from topofield.perception.protocols import Detection, ImageEncoder, filter_detections

if TYPE_CHECKING:
    from topofield.scan.frame import Frame
    from topofield.scan.instances import InstanceTable
    from topofield.scan.scan import Scan

__all__ = ["GeometricConfig", "GeometricDetector", "UNLABELLED"]

UNLABELLED = "object"
"""The label of a geometric detection when no image encoder can name it."""


@dataclass
class GeometricConfig:
    """Parameters of the geometric detector (metres unless stated)."""

    stride: int | None = None
    """Pixel step of the analysis grid; None: about 200 pixels across (1 at 128 px, 2 at 320)."""
    max_depth: float = 6.0
    """Points farther than this are ignored (depth is noisy and objects small there)."""
    floor_band: float = 0.03
    """Points up to this above the floor are floor."""
    ceiling_band: float = 0.05
    """Points down to this below the ceiling are ceiling."""
    plane_share: float = 0.03
    """A horizontal plane is floor / ceiling when it holds this share of a frame's points."""
    wall_band: float = 0.025
    """Points within this of a wall's plane are wall (a picture on it stands out by ~3 cm)."""
    wall_min_width: float = 1.8
    """A vertical plane this wide in one frame is a wall candidate (a wardrobe is <= 1.6 m)."""
    wall_min_top: float = 1.55
    """... and it must reach this high above the floor (a bed's or sofa's side does not)."""
    wall_tall_top: float | None = 2.25
    """A vertical plane reaching this high above the floor is a wall however narrow (down to
    ``wall_tall_width``): nothing else stands that tall (a wardrobe is <= 2.1 m, a door opening
    2.1 m); short walls between a door and a corner. None: off."""
    wall_tall_width: float = 0.3
    """... the narrowest such wall."""
    wall_depth: float | None = 0.12
    """Points up to this behind a registered wall's face (and within its span) are wall too: the
    wall's own end at a door (the jamb) and the underside above the door; nothing else can be
    seen inside a wall. None: only the ``wall_band`` in front of and behind the face."""
    link_distance: float = 0.05
    """Neighbouring pixels whose points are closer than this (or 2.7 grid steps at their depth)
    are one piece."""
    min_area: float = 0.0008
    """Smallest piece, as a share of the frame's pixels (60 pixels at 320 x 240)."""
    min_extent: float = 0.06
    """A piece must be at least this large along some axis."""
    max_extent: float = 3.2
    """... and at most this large horizontally (larger: structure the registry missed)."""
    slab_min_height: float | None = None
    """When set (e.g. 1.0), a flat vertical piece this tall is taken for a piece of wall the
    registry does not know yet; off by default: it also drops wardrobes and fridges seen
    straight on (measured: recall 0.70 -> 0.65 on the default apartment)."""
    slab_thickness: float = 0.05
    """... flat: this thin across its plane."""
    oblique_links: bool = True
    """Neighbouring pixels on one up-facing plane (normals alike, the gap along the plane) also
    link when their gap is what that plane seen obliquely puts between grid points (a bed's or
    a table's top seen from afar otherwise falls apart in strips; measured on seeds 0-6:
    recall 0.811 -> 0.815, boxes per apartment ~47 -> ~36; for all planes, fronts included,
    0.779: a kitchen run's fronts are one plane)."""
    touch_distance: float | None = 0.03
    """Pieces whose points come this close in 3D are one object (None: never joined)."""
    track_voxel: float = 0.08
    """Voxel size of the track registry."""
    match_overlap: float = 0.2
    """Share of a piece's voxels a track must own for the piece to take its id."""
    score: float = 0.7
    """Confidence given to every geometric detection (above the map's 0.6)."""
    prompt: str = "a photo of a {label}"
    """Text of each vocabulary class for the labeller."""
    prepare_frames: int = 40
    """Frames :meth:`GeometricDetector.prepare` samples from the scan."""


@dataclass
class _Wall:
    normal: np.ndarray  # (2,) unit, horizontal
    offset: float  # normal . xy of the plane
    t_lo: float  # span along the plane's direction (-n_y, n_x)
    t_hi: float

    @property
    def tangent(self) -> np.ndarray:
        return np.array([-self.normal[1], self.normal[0]])


@dataclass
class _Track:
    id: int
    votes: np.ndarray | None = None  # (n_classes,) summed similarities
    frames: set[int] = field(default_factory=set)


@dataclass
class _Analysis:
    """One frame on the analysis grid."""

    stride: int
    points: np.ndarray  # (h, w, 3) world
    valid: np.ndarray  # (h, w)
    normals: np.ndarray  # (h, w, 3) unit world normals facing the camera, 0 where unknown
    depth: np.ndarray  # (h, w)
    focal: float  # pixels, the mean of fx and fy
    camera: np.ndarray | None = None  # (3,) world camera centre


def _grid_components(
    mask: np.ndarray, link_right: np.ndarray, link_down: np.ndarray
) -> tuple[np.ndarray, int]:
    """Connected pieces of ``mask`` (h, w) along the allowed 4-neighbour links; labels (h, w)
    0..n-1 inside the mask, -1 outside."""
    h, w = mask.shape
    idx = np.arange(h * w).reshape(h, w)
    right = link_right & mask[:, :-1] & mask[:, 1:]
    down = link_down & mask[:-1, :] & mask[1:, :]
    rows = np.concatenate([idx[:, :-1][right], idx[:-1, :][down]])
    cols = np.concatenate([idx[:, 1:][right], idx[1:, :][down]])
    graph = sparse.coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(h * w, h * w))
    _, lab = connected_components(graph, directed=False)
    lab = lab.reshape(h, w)
    out = np.full((h, w), -1, np.int64)
    if mask.any():
        _, compact = np.unique(lab[mask], return_inverse=True)
        out[mask] = compact.ravel()
        return out, int(compact.max()) + 1
    return out, 0


def _links(points: np.ndarray, limit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """4-neighbour links whose 3D gap is below ``limit`` (h, w) of the first pixel."""
    right = np.linalg.norm(points[:, 1:] - points[:, :-1], axis=-1) < limit[:, :-1]
    down = np.linalg.norm(points[1:, :] - points[:-1, :], axis=-1) < limit[:-1, :]
    return right, down


def _fit_normal(xy: np.ndarray, guess: np.ndarray) -> np.ndarray:
    """The horizontal normal of a vertical plane through (N, 2) points, by the direction of
    least spread, facing like ``guess``; ``guess`` when the points do not define a line (a
    per-pixel normal tilted by 1 degree puts a 4 m wall's far end 7 cm off its plane)."""
    c = xy - xy.mean(axis=0)
    vals, vecs = np.linalg.eigh(c.T @ c)
    if vals[1] <= 0 or vals[0] > 0.01 * vals[1]:
        return guess
    n = vecs[:, 0]
    return n if n @ guess >= 0 else -n


def _vertical_slab(points: np.ndarray, thickness: float) -> bool:
    """Whether (N, 3) points lie on one vertical plane within ``thickness``."""
    xy = points[:, :2] - points[:, :2].mean(axis=0)
    _, vecs = np.linalg.eigh(xy.T @ xy)
    across = xy @ vecs[:, 0]  # the horizontal direction of least spread
    return float(np.percentile(across, 98) - np.percentile(across, 2)) < thickness


class GeometricDetector:
    """Class-agnostic object instances from depth: structure removed, the rest clustered and
    tracked (module docstring). A :class:`~topofield.perception.Detector`."""

    name: str = "geometric"
    per_scan: bool = True
    """Holds one scan's registries: build a new one per scan (the encoder pool does)."""

    def __init__(
        self,
        *,
        min_score: float = 0.6,
        labeler: ImageEncoder | None = None,
        vocabulary: Sequence[str] | None = None,
        config: GeometricConfig | None = None,
        device: str = "cpu",
        **options: object,
    ) -> None:
        """Args:
        min_score: detections below it are dropped (every one scores ``config.score``).
        labeler: an image encoder with a text tower (``supports_text``) that names the
            instances from ``vocabulary``; None: every label is ``object``.
        vocabulary: classes for the labeller (default: the shipped indoor vocabulary).
        config: the parameters; keyword ``options`` override single fields of it.
        device: accepted for a uniform factory signature; unused.
        """
        cfg = config or GeometricConfig()
        known = {f.name for f in dataclasses.fields(GeometricConfig)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise InputError(
                f"unknown option(s) of the geometric detector: {', '.join(unknown)}; "
                f"known: {', '.join(sorted(known))}"
            )
        self.config = dataclasses.replace(cfg, **options)  # type: ignore[arg-type]
        if not 0.0 <= min_score <= 1.0:
            raise InputError(f"min_score must be in [0, 1], got {min_score}")
        if self.config.stride is not None and self.config.stride < 1:
            raise InputError(f"stride must be >= 1, got {self.config.stride}")
        self.min_score = float(min_score)
        self.labeler = labeler if labeler is not None and labeler.supports_text else None
        self.vocabulary: list[str] = []
        self._class_emb: np.ndarray | None = None
        if self.labeler is not None:
            if vocabulary is None:
                from topofield.perception.vocabulary import load_vocabulary

                vocabulary = load_vocabulary()
            self.vocabulary = list(vocabulary)
            if not self.vocabulary:
                raise InputError("the geometric detector's labeller needs a non-empty vocabulary")
            prompts = [self.config.prompt.format(label=c) for c in self.vocabulary]
            self._class_emb = self.labeler.encode_texts(prompts)  # type: ignore[attr-defined]
        if self.labeler is not None:
            self.name = f"geometric+{self.labeler.name}"
        self._lock = threading.Lock()
        self._floor: float | None = None
        self._ceiling: float | None = None
        self._walls: list[_Wall] = []
        self._owner: dict[int, int] = {}  # voxel key -> track id
        self._tracks: dict[int, _Track] = {}

    # --- registries ---------------------------------------------------------------------------
    @property
    def floor_z(self) -> float | None:
        """The floor height found so far, metres (None before any frame)."""
        return self._floor

    @property
    def ceiling_z(self) -> float | None:
        """The ceiling height found so far, metres (None while no ceiling was seen)."""
        return self._ceiling

    @property
    def walls(self) -> int:
        """Number of registered walls."""
        return len(self._walls)

    @property
    def tracks(self) -> int:
        """Number of instance ids handed out."""
        return len(self._tracks)

    def prepare(self, scan: Scan, frames: Sequence[int] | None = None) -> None:
        """Learn the floor, the ceiling and the walls from up to ``prepare_frames`` of ``frames``
        (default: all of the scan's) before detecting."""
        indices = list(range(len(scan))) if frames is None else [int(i) for i in frames]
        if not indices:
            return
        step = max(1, len(indices) // max(1, self.config.prepare_frames))
        with self._lock:
            for frame in scan.frames(indices[::step]):
                a = self._analyse(frame, scan.depth_range)
                self._learn_heights(a)
            for frame in scan.frames(indices[::step]):
                a = self._analyse(frame, scan.depth_range)
                self._learn_walls(a, frame.camera_center, self._structure(a))

    # --- per frame ----------------------------------------------------------------------------
    def _stride(self, width: int) -> int:
        return self.config.stride or max(1, round(width / 200))

    def _analyse(self, frame: Frame, depth_range: tuple[float, float]) -> _Analysis:
        s = self._stride(frame.width)
        k = frame.intrinsics
        depth = frame.depth[::s, ::s].astype(np.float64)
        vs, us = np.mgrid[0 : frame.height : s, 0 : frame.width : s]
        max_depth = min(float(depth_range[1]), self.config.max_depth)
        valid = np.isfinite(depth) & (depth > depth_range[0]) & (depth <= max_depth)
        z = np.where(valid, depth, 0.0)
        cam = np.stack([(us - k.cx) / k.fx * z, (vs - k.cy) / k.fy * z, z], axis=-1)
        pose = np.asarray(frame.pose, dtype=np.float64)
        pts = cam @ pose[:3, :3].T + pose[:3, 3]  # (h, w, 3)
        # normals from central differences, facing the camera
        n = np.zeros_like(pts)
        dx = pts[1:-1, 2:] - pts[1:-1, :-2]
        dy = pts[2:, 1:-1] - pts[:-2, 1:-1]
        cross = np.cross(dx, dy)
        norm = np.linalg.norm(cross, axis=-1, keepdims=True)
        ok = (
            valid[1:-1, 2:]
            & valid[1:-1, :-2]
            & valid[2:, 1:-1]
            & valid[:-2, 1:-1]
            & (norm[..., 0] > 1e-12)
        )
        # a depth jump across the stencil makes the normal meaningless
        step = np.maximum(np.linalg.norm(dx, axis=-1), np.linalg.norm(dy, axis=-1))
        ok &= step < 0.15 * np.maximum(depth[1:-1, 1:-1], 0.3)
        n[1:-1, 1:-1] = np.where(ok[..., None], cross / np.maximum(norm, 1e-12), 0.0)
        to_cam = pose[:3, 3] - pts
        flip = np.sum(n * to_cam, axis=-1) < 0
        n[flip] *= -1
        return _Analysis(s, pts, valid, n, depth, 0.5 * (k.fx + k.fy), pose[:3, 3].copy())

    def _learn_heights(self, a: _Analysis) -> None:
        """Floor: the lowest 2 cm height bin of up-facing points holding ``plane_share`` of the
        frame's points; ceiling: the highest of down-facing ones. Kept across frames."""
        nz = a.normals[..., 2]
        z = a.points[..., 2]
        total = max(1, int(a.valid.sum()))
        for up in (True, False):
            sel = a.valid & ((nz > 0.9) if up else (nz < -0.9))
            if sel.sum() < self.config.plane_share * total:
                continue
            zs = z[sel]
            bins = np.floor(zs / 0.02).astype(np.int64)
            ids, counts = np.unique(bins, return_counts=True)
            big = ids[counts >= self.config.plane_share * total]
            if not len(big):
                continue
            b = int(big.min() if up else big.max())
            plane = zs[(bins >= b - 1) & (bins <= b + 1)]
            h = float(np.median(plane))
            if up:
                self._floor = h if self._floor is None else min(self._floor, h)
            elif self._floor is None or h > self._floor + 1.5:
                self._ceiling = h if self._ceiling is None else max(self._ceiling, h)
        if self._floor is None and a.valid.any():
            self._floor = float(np.percentile(z[a.valid], 1.0))

    def _structure(self, a: _Analysis) -> np.ndarray:
        """(h, w) bool: floor, ceiling and registered walls."""
        z = a.points[..., 2]
        out = np.zeros(a.valid.shape, bool)
        if self._floor is not None:
            out |= z < self._floor + self.config.floor_band
        if self._ceiling is not None:
            out |= z > self._ceiling - self.config.ceiling_band
        xy = a.points[..., :2]
        for wall in self._walls:
            off = xy @ wall.normal - wall.offset  # > 0 on the side it was seen from
            behind = max(self.config.wall_band, self.config.wall_depth or 0.0)
            t = xy @ wall.tangent
            out |= (
                (off < self.config.wall_band)
                & (off > -behind)
                & (t > wall.t_lo - 0.15)
                & (t < wall.t_hi + 0.15)
            )
        return cast(np.ndarray, out & a.valid)

    def _learn_walls(self, a: _Analysis, camera: np.ndarray, structure: np.ndarray) -> bool:
        """Find this frame's walls and add them to the registry; True when one was added."""
        cfg = self.config
        n = a.normals
        nxy = n[..., :2]
        hn = np.linalg.norm(nxy, axis=-1)
        vertical = a.valid & ~structure & (np.abs(n[..., 2]) < 0.25) & (hn > 0.5)
        if vertical.sum() < 20:
            return False
        unit = nxy / np.maximum(hn, 1e-9)[..., None]
        offset = np.sum(unit * a.points[..., :2], axis=-1)
        limit = self._link_limit(a)
        near_r, near_d = _links(a.points, limit)
        right = near_r & (np.sum(unit[:, 1:] * unit[:, :-1], axis=-1) > 0.966)
        right &= np.abs(offset[:, 1:] - offset[:, :-1]) < 0.04
        down = near_d & (np.sum(unit[1:] * unit[:-1], axis=-1) > 0.966)
        down &= np.abs(offset[1:] - offset[:-1]) < 0.04
        lab, count = _grid_components(vertical, right, down)
        if count == 0:
            return False
        flat = lab[vertical]
        sizes = np.bincount(flat, minlength=count)
        patches = []
        min_px = max(10, self._min_cells(a))
        pts_v, unit_v = a.points[vertical], unit[vertical]
        for c in np.flatnonzero(sizes >= min_px):
            sel = flat == c
            normal = unit_v[sel].mean(axis=0)
            normal /= max(np.linalg.norm(normal), 1e-9)
            p = pts_v[sel]
            normal = _fit_normal(p[:, :2], normal)
            d = float(np.median(p[:, :2] @ normal))
            t = p[:, :2] @ np.array([-normal[1], normal[0]])
            patches.append(
                (
                    normal,
                    d,
                    float(np.percentile(t, 1)),
                    float(np.percentile(t, 99)),
                    float(np.percentile(p[:, 2], 98)),
                )
            )
        # coplanar patches of this frame form one candidate (a wall cut by a door or furniture)
        added = False
        used = [False] * len(patches)
        floor = self._floor if self._floor is not None else 0.0
        for i, (normal, d, lo, hi, top) in enumerate(patches):
            if used[i]:
                continue
            used[i] = True
            for j in range(i + 1, len(patches)):
                n2, d2, lo2, hi2, top2 = patches[j]
                if not used[j] and normal @ n2 > 0.99 and abs(d - d2) < 0.05:
                    used[j] = True
                    lo, hi, top = min(lo, lo2), max(hi, hi2), max(top, top2)
            wide = hi - lo >= cfg.wall_min_width and top - floor >= cfg.wall_min_top
            tall = (
                cfg.wall_tall_top is not None
                and hi - lo >= cfg.wall_tall_width
                and top - floor >= cfg.wall_tall_top
            )
            if wide or tall:
                self._add_wall(_Wall(normal, d, lo, hi))
                added = True
        return added

    def _add_wall(self, wall: _Wall) -> None:
        for w in self._walls:
            same_plane = w.normal @ wall.normal > 0.996 and abs(w.offset - wall.offset) < 0.05
            if same_plane and wall.t_lo <= w.t_hi + 0.3 and wall.t_hi >= w.t_lo - 0.3:
                w.t_lo, w.t_hi = min(w.t_lo, wall.t_lo), max(w.t_hi, wall.t_hi)
                return
        self._walls.append(wall)

    def _min_cells(self, a: _Analysis) -> int:
        """The smallest piece in grid cells."""
        return int(self.config.min_area * a.valid.size)

    def _link_limit(self, a: _Analysis) -> np.ndarray:
        """(h, w) largest 3D gap between neighbouring grid points of one surface."""
        return cast(
            np.ndarray, np.maximum(self.config.link_distance, 2.7 * a.stride * a.depth / a.focal)
        )

    def _plane_links(self, a: _Analysis) -> tuple[np.ndarray, np.ndarray]:
        """4-neighbour links between points of one up-facing plane seen obliquely: alike
        normals, the gap along the plane and below the grid step there (up to 30 cm)."""
        ray = a.points - a.camera
        ray /= np.maximum(np.linalg.norm(ray, axis=-1, keepdims=True), 1e-9)
        cos = np.abs(np.sum(a.normals * ray, axis=-1))
        limit = np.minimum(2.7 * a.stride * a.depth / a.focal / np.maximum(cos, 0.1), 0.3)
        known = a.normals[..., 2] > 0.9  # up-facing: tops (fronts of a run are coplanar)

        def link(
            p0: np.ndarray,
            p1: np.ndarray,
            n0: np.ndarray,
            n1: np.ndarray,
            k0: np.ndarray,
            k1: np.ndarray,
            lim: np.ndarray,
        ) -> np.ndarray:
            gap = p1 - p0
            dist = np.linalg.norm(gap, axis=-1)
            off = np.abs(np.sum(n0 * gap, axis=-1))
            alike = np.sum(n0 * n1, axis=-1) > 0.95
            return cast(np.ndarray, k0 & k1 & alike & (off < 0.01 + 0.05 * dist) & (dist < lim))

        p, n = a.points, a.normals
        right = link(
            p[:, :-1], p[:, 1:], n[:, :-1], n[:, 1:], known[:, :-1], known[:, 1:], limit[:, :-1]
        )
        down = link(p[:-1], p[1:], n[:-1], n[1:], known[:-1], known[1:], limit[:-1])
        return right, down

    def _pieces(self, a: _Analysis, structure: np.ndarray) -> tuple[np.ndarray, list[int]]:
        cfg = self.config
        keep = a.valid & ~structure
        right, down = _links(a.points, self._link_limit(a))
        if cfg.oblique_links and a.camera is not None:
            r2, d2 = self._plane_links(a)
            right, down = right | r2, down | d2
        lab, count = _grid_components(keep, right, down)
        if count == 0:
            return lab, []
        flat = lab[keep]
        sizes = np.bincount(flat, minlength=count)
        min_px = max(4, self._min_cells(a))
        pts = a.points[keep]
        good = []
        for c in np.flatnonzero(sizes >= min_px):
            p = pts[flat == c]
            ext = np.percentile(p, 98, axis=0) - np.percentile(p, 2, axis=0)
            if ext.max() < cfg.min_extent or ext[:2].max() > cfg.max_extent:
                continue
            slab = cfg.slab_min_height
            if slab is not None and ext[2] >= slab and _vertical_slab(p, cfg.slab_thickness):
                continue  # a piece of wall the registry does not know yet
            good.append(int(c))
        return lab, good

    def _touching(self, a: _Analysis, lab: np.ndarray, pieces: list[int]) -> list[list[int]]:
        """Pieces grouped when their points touch in 3D (voxels of ``touch_distance`` side by
        side): a pillow on a bed or a table's legs under its top are cut from it in the image
        by the depth step at their outline, not in space."""
        step = self.config.touch_distance
        if step is None or len(pieces) < 2:
            return [[c] for c in pieces]
        keys_of, owner_of = [], []
        for n, c in enumerate(pieces):
            v = np.unique(np.floor(a.points[lab == c] / step).astype(np.int64), axis=0)
            keys_of.append(v)
            owner_of.append(np.full(len(v), n))
        vox = np.concatenate(keys_of)
        owner = np.concatenate(owner_of)
        pack = np.array([1 << 42, 1 << 21, 1], dtype=np.int64)
        key = (vox + (1 << 20)) @ pack
        order = np.argsort(key)
        key, owner = key[order], owner[order]
        parent = list(range(len(pieces)))

        def root(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    if (dx, dy, dz) <= (0, 0, 0):
                        continue  # each neighbour pair once
                    shifted = (vox + np.array([dx, dy, dz]) + (1 << 20)) @ pack
                    at = np.clip(np.searchsorted(key, shifted), 0, len(key) - 1)
                    hit = key[at] == shifted
                    for i, j in set(
                        zip(
                            np.concatenate(owner_of)[hit].tolist(),
                            owner[at][hit].tolist(),
                            strict=True,
                        )
                    ):
                        if i != j:
                            parent[root(i)] = root(j)
        groups: dict[int, list[int]] = {}
        for n, c in enumerate(pieces):
            groups.setdefault(root(n), []).append(c)
        return list(groups.values())

    def _track(self, points: np.ndarray, frame_index: int) -> int:
        keys = np.unique(
            (np.floor(points / self.config.track_voxel).astype(np.int64) + (1 << 20))
            @ np.array([1 << 42, 1 << 21, 1], dtype=np.int64)
        ).tolist()
        owners = Counter(self._owner[k] for k in keys if k in self._owner)
        tid = None
        if owners:
            best, n = owners.most_common(1)[0]
            if n >= self.config.match_overlap * len(keys):
                tid = best
        if tid is None:
            tid = len(self._tracks) + 1
            self._tracks[tid] = _Track(tid)
        for k in keys:
            self._owner.setdefault(k, tid)
        self._tracks[tid].frames.add(frame_index)
        return tid

    def detect(self, frame: Frame, instance_table: InstanceTable | None = None) -> list[Detection]:
        """The frame's object pieces as detections (``instance_id`` = the track id), largest
        first; ``instance_table`` is ignored."""
        if self.config.score < self.min_score:
            return []
        with self._lock:
            a = self._analyse(frame, (0.1, self.config.max_depth))
            self._learn_heights(a)
            structure = self._structure(a)
            if self._learn_walls(a, frame.camera_center, structure):
                structure = self._structure(a)
            lab, pieces = self._pieces(a, structure)
            masks: dict[int, np.ndarray] = {}
            for group in self._touching(a, lab, pieces):
                sub = np.isin(lab, group)
                tid = self._track(a.points[sub], frame.index)
                masks[tid] = masks[tid] | sub if tid in masks else sub
            full = {tid: self._upsample(frame, a, m) for tid, m in masks.items()}
            full = {tid: m for tid, m in full.items() if m.any()}
            labels = self._labels(frame, full)
        out = [
            Detection(m, mask_bbox(m), labels[tid], self.config.score, instance_id=tid)
            for tid, m in full.items()
        ]
        return filter_detections(out, self.min_score)

    def _upsample(self, frame: Frame, a: _Analysis, sub: np.ndarray) -> np.ndarray:
        """A grid mask at frame resolution: each pixel takes its grid cell's membership when its
        depth agrees with the cell's (edges stay sharp)."""
        s = a.stride
        if s == 1:
            return sub.copy()
        rows = np.minimum(np.arange(frame.height) // s, sub.shape[0] - 1)
        cols = np.minimum(np.arange(frame.width) // s, sub.shape[1] - 1)
        mask = sub[rows[:, None], cols[None, :]]
        ref = a.depth[rows[:, None], cols[None, :]]
        d = frame.depth.astype(np.float64)
        return cast(np.ndarray, mask & (np.abs(d - ref) < np.maximum(0.03, 0.03 * ref)))

    def _labels(self, frame: Frame, masks: dict[int, np.ndarray]) -> dict[int, str]:
        if self.labeler is None or self._class_emb is None or not masks:
            return dict.fromkeys(masks, UNLABELLED)
        tids = list(masks)
        crops = []
        for tid in tids:
            x0, y0, x1, y1 = mask_bbox(masks[tid])
            dx, dy = round(0.1 * (x1 - x0)), round(0.1 * (y1 - y0))
            crops.append(
                frame.rgb[
                    max(0, y0 - dy) : min(frame.height, y1 + dy),
                    max(0, x0 - dx) : min(frame.width, x1 + dx),
                ].copy()
            )
        sims = self.labeler.encode_images(crops) @ self._class_emb.T  # (n, classes)
        out = {}
        for tid, s in zip(tids, sims, strict=True):
            track = self._tracks[tid]
            track.votes = s.astype(np.float64) if track.votes is None else track.votes + s
            out[tid] = self.vocabulary[int(np.argmax(track.votes))]
        return out

    def __repr__(self) -> str:
        return (
            f"GeometricDetector(labeler={getattr(self.labeler, 'name', None)!r}, "
            f"walls={len(self._walls)}, tracks={len(self._tracks)})"
        )
