"""Object instances from per-frame detections: back-projection, robust boxes, merging.

Each detection (confidence above the threshold) is back-projected with its frame's depth and
pose; far or invalid pixels and a one-pixel rim of the mask are dropped and a per-axis
percentile box rejects stray points. Observations merge into tracked instances of the same
class when their points lie on the instance's points, or their boxes overlap or nest
(ConceptGraphs-style spatial similarity). A detector's instance ids (annotations have them, an
open-vocabulary detector has none) only break ties between equally good candidates, except for
class-agnostic detections (label :data:`~topofield.perception.geometric.UNLABELLED`): there the
label keeps no neighbours apart, so two detections that the detector told apart in one frame
(different ids) never go to one track, neither while tracking nor when tracks are consolidated
(a cabinet beside a fridge, a nightstand beside a bed).

World frame, metres, z up.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import cast

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from topofield.perception.geometric import UNLABELLED
from topofield.perception.protocols import Detection
from topofield.scan.camera import backproject
from topofield.scan.frame import Frame
from topofield.topomap.config import MapConfig
from topofield.topomap.relations import box_iou
from topofield.topomap.schema import TopoMap, Vertex

__all__ = ["ObjectObservation", "ObjectTrack", "ObjectTracker", "observe_detection", "track_vertex"]


@dataclass(eq=False)
class ObjectObservation:
    """One detection of an object in one frame, in 3D."""

    label: str
    """Object class."""
    score: float
    """Detection confidence."""
    frame: int
    """Index of the frame."""
    points: np.ndarray
    """(N, 3) float32 world points of the mask's inliers."""
    lo: np.ndarray
    """(3,) robust box lower corner."""
    hi: np.ndarray
    """(3,) robust box upper corner."""
    instance_id: int | None = None
    """The detector's instance id, if it has one (a hint only)."""


def observe_detection(
    frame: Frame,
    det: Detection,
    config: MapConfig,
    depth_range: tuple[float, float] = (0.1, 10.0),
) -> ObjectObservation | None:
    """Back-project a detection; None when too few valid points remain."""
    mask = det.mask
    if mask.sum() >= config.erode_min_pixels:
        eroded = ndimage.binary_erosion(mask)
        if eroded.sum() >= config.min_object_points:
            mask = eroded
    vs, us = np.nonzero(mask)
    if len(vs) > config.max_points_per_detection:
        keep = np.linspace(0, len(vs) - 1, config.max_points_per_detection).astype(np.int64)
        vs, us = vs[keep], us[keep]
    max_depth = min(float(depth_range[1]), float(config.max_object_depth))
    pts, valid = backproject(
        frame.depth,
        frame.intrinsics,
        frame.pose,
        np.stack([us, vs], axis=1),
        depth_range[0],
        max_depth,
    )
    pts = pts[valid]
    if len(pts) < config.min_object_points:
        return None
    p = config.box_percentile
    lo = np.percentile(pts, p, axis=0)
    hi = np.percentile(pts, 100.0 - p, axis=0)
    tol = 0.5 * config.object_voxel
    inlier = np.all((pts >= lo - tol) & (pts <= hi + tol), axis=1)
    pts = pts[inlier]
    if len(pts) < config.min_object_points:
        return None
    return ObjectObservation(
        det.label,
        float(det.score),
        int(frame.index),
        pts.astype(np.float32),
        lo,
        hi,
        det.instance_id,
    )


def _voxelise(points: np.ndarray, voxel: float, limit: int) -> np.ndarray:
    """One point (the mean) per occupied voxel, at most ``limit`` (evenly subsampled)."""
    if len(points) == 0:
        return points.reshape(0, 3).astype(np.float32)
    keys = np.floor(points / voxel).astype(np.int64) + (1 << 20)  # 21 bits per axis
    packed = (keys[:, 0] << 42) | (keys[:, 1] << 21) | keys[:, 2]
    _, inv = np.unique(packed, return_inverse=True)
    n = int(inv.max()) + 1
    counts = np.bincount(inv, minlength=n).astype(np.float64)
    out = np.stack([np.bincount(inv, weights=points[:, k], minlength=n) for k in range(3)], axis=1)
    out = (out / counts[:, None]).astype(np.float32)
    if len(out) > limit:
        out = out[np.linspace(0, len(out) - 1, limit).astype(np.int64)]
    return out


@dataclass(eq=False)
class ObjectTrack:
    """An object instance built from observations (or seeded from an existing map vertex)."""

    label: str
    """Object class."""
    points: np.ndarray
    """(M, 3) float32 voxelised world points (empty for a track seeded from a vertex box)."""
    lo: np.ndarray
    """(3,) box lower corner."""
    hi: np.ndarray
    """(3,) box upper corner."""
    frames: set[int] = field(default_factory=set)
    """Frames it was detected in."""
    scores: list[float] = field(default_factory=list)
    """Detection confidences."""
    hints: Counter[int] = field(default_factory=Counter)
    """Detector instance ids seen for it (tie-break hints)."""
    vertex_id: int | None = None
    """The map vertex it became (or was seeded from)."""
    prior_observations: int = 0
    """Observations counted before this tracker saw it (a vertex's count when seeded)."""
    seed_box: tuple[np.ndarray, np.ndarray] | None = None
    """The box of the vertex it was seeded from; the track's box never shrinks below it."""
    claims: dict[int, int] = field(default_factory=dict)
    """Frame -> the detector's instance id of the detection it took there (when it had one)."""
    _tree: cKDTree | None = field(default=None, repr=False)

    @property
    def observations(self) -> int:
        """Frames it was detected in (including those before it was seeded)."""
        return self.prior_observations + len(self.frames)

    @property
    def confidence(self) -> float:
        return float(np.mean(self.scores)) if self.scores else 1.0

    @property
    def hint(self) -> int | None:
        return self.hints.most_common(1)[0][0] if self.hints else None

    def tree(self) -> cKDTree | None:
        if self._tree is None and len(self.points):
            self._tree = cKDTree(self.points)
        return self._tree

    def overlap(self, points: np.ndarray, distance: float) -> float:
        """Share of ``points`` within ``distance`` of this track's points."""
        tree = self.tree()
        if tree is None or len(points) == 0:
            return 0.0
        sub = points[np.linspace(0, len(points) - 1, min(len(points), 256)).astype(np.int64)]
        d, _ = tree.query(sub, k=1, distance_upper_bound=distance)
        return float(np.mean(np.isfinite(d)))

    def similarity(
        self, obs_points: np.ndarray, lo: np.ndarray, hi: np.ndarray, config: MapConfig
    ) -> float:
        """Spatial similarity in [0, 1]; >= 1 means "same object" by one of the criteria."""
        iou = box_iou(lo, hi, self.lo, self.hi)
        inter = np.prod(np.clip(np.minimum(hi, self.hi) - np.maximum(lo, self.lo), 0, None))
        vol = max(float(np.prod(np.clip(hi - lo, 1e-3, None))), 1e-9)
        contain = float(inter / vol)
        over = self.overlap(obs_points, config.merge_distance)
        return max(
            over / config.merge_overlap,
            iou / config.merge_iou,
            contain / config.merge_containment,
        )

    def add(self, obs: ObjectObservation, config: MapConfig) -> None:
        merged = np.concatenate([self.points, obs.points]) if len(self.points) else obs.points
        self.points = _voxelise(merged, config.object_voxel, config.max_object_voxels)
        self._tree = None
        self._refit(config)
        self.frames.add(obs.frame)
        self.scores.append(obs.score)
        if obs.instance_id is not None:
            self.hints[obs.instance_id] += 1
            self.claims.setdefault(obs.frame, obs.instance_id)

    def absorb(self, other: ObjectTrack, config: MapConfig) -> None:
        merged = np.concatenate([self.points, other.points])
        self.points = _voxelise(merged, config.object_voxel, config.max_object_voxels)
        self._tree = None
        self._refit(config)
        self.frames |= other.frames
        self.scores += other.scores
        self.hints += other.hints
        for f, i in other.claims.items():
            self.claims.setdefault(f, i)
        self.prior_observations += other.prior_observations
        if self.vertex_id is None:
            self.vertex_id = other.vertex_id
        if self.seed_box is None:
            self.seed_box = other.seed_box

    def _refit(self, config: MapConfig) -> None:
        if len(self.points) >= 8:
            self.lo = np.percentile(self.points, 1.0, axis=0)
            self.hi = np.percentile(self.points, 99.0, axis=0) + 0.0
        elif len(self.points):
            self.lo, self.hi = self.points.min(axis=0), self.points.max(axis=0)
        if len(self.points):
            # a box spans at least one voxel, centred on the points: a flat object (a picture,
            # a rug) seen from its front grows as much to either side of its visible surface
            mid = (self.lo + self.hi) / 2
            half = np.maximum((self.hi - self.lo) / 2, config.object_voxel / 2)
            self.lo, self.hi = mid - half, mid + half
        if self.seed_box is not None:
            self.lo = np.minimum(self.lo, self.seed_box[0])
            self.hi = np.maximum(self.hi, self.seed_box[1])

    @property
    def center(self) -> np.ndarray:
        return cast(np.ndarray, (self.lo + self.hi) / 2)


class ObjectTracker:
    """Merges observations into object tracks, frame after frame."""

    def __init__(self, config: MapConfig) -> None:
        self.config = config
        self.tracks: list[ObjectTrack] = []

    def seed(
        self, label: str, lo: np.ndarray, hi: np.ndarray, observations: int, vertex_id: int
    ) -> ObjectTrack:
        """Add a track for an existing map vertex (box only, no points)."""
        t = ObjectTrack(
            label,
            np.zeros((0, 3), np.float32),
            np.asarray(lo, dtype=np.float64),
            np.asarray(hi, dtype=np.float64),
            vertex_id=vertex_id,
            prior_observations=int(observations),
            seed_box=(np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)),
        )
        self.tracks.append(t)
        return t

    def match(self, obs: ObjectObservation) -> ObjectTrack | None:
        """The track this observation belongs to, or None.

        Geometry decides; the detector's instance id only breaks ties between tracks whose
        similarity is within 10% of the best (capped at 4, "certainly the same"). A
        class-agnostic detection never goes to a track that took another instance id in its
        frame.
        """
        scored = []
        for t in self.tracks:
            if t.label != obs.label or _claimed_apart(t, obs):
                continue
            s = t.similarity(obs.points, obs.lo, obs.hi, self.config)
            if s >= 1.0:
                scored.append((min(s, 4.0), t))
        if not scored:
            return None
        top = max(s for s, _ in scored)
        close = [(s, t) for s, t in scored if s >= 0.9 * top]
        if obs.instance_id is not None:
            same = [(s, t) for s, t in close if t.hint == obs.instance_id]
            if same:
                close = same
        return max(close, key=lambda st: st[0])[1]

    def add(self, obs: ObjectObservation) -> ObjectTrack:
        """Merge an observation into its track (a new one when it matches none)."""
        t = self.match(obs)
        if t is None:
            t = ObjectTrack(obs.label, np.zeros((0, 3), np.float32), obs.lo.copy(), obs.hi.copy())
            self.tracks.append(t)
        elif obs.frame in t.frames:
            # the same object twice in one frame (split mask): still one observation
            pass
        t.add(obs, self.config)
        return t

    def consolidate(self) -> int:
        """Merge tracks of the same class that turned out to be one object; returns merges."""
        merges = 0
        changed = True
        while changed:
            changed = False
            for i, a in enumerate(self.tracks):
                for j in range(i + 1, len(self.tracks)):
                    b = self.tracks[j]
                    if a.label != b.label or (a.vertex_id is not None and b.vertex_id is not None):
                        continue
                    if _seen_apart(a, b):
                        continue
                    sim = max(
                        a.similarity(b.points, b.lo, b.hi, self.config) if len(b.points) else 0.0,
                        b.similarity(a.points, a.lo, a.hi, self.config) if len(a.points) else 0.0,
                    )
                    if sim >= 1.0:
                        if a.vertex_id is not None or b.vertex_id is not None:
                            keep, drop = (a, b) if a.vertex_id is not None else (b, a)
                        else:
                            keep, drop = (a, b) if len(a.points) >= len(b.points) else (b, a)
                        keep.absorb(drop, self.config)
                        self.tracks = [t for t in self.tracks if t is not drop]
                        merges += 1
                        changed = True
                        break
                if changed:
                    break
        return merges + self._rescue_fragments()

    def _rescue_fragments(self) -> int:
        """A track seen too rarely to become a vertex whose points touch (within
        ``merge_touching``) a track of the same class is a partial view of that object (a large
        sofa seen end first): it joins the touching track seen most often. Tracks that are both
        seen often enough stay apart (two cabinets side by side)."""
        cfg = self.config
        if cfg.merge_touching <= 0:
            return 0
        merges = 0
        small = sorted(
            (t for t in self.tracks if t.observations < cfg.min_observations and len(t.points)),
            key=lambda t: t.observations,
        )
        for frag in small:
            best = None
            for t in self.tracks:
                if t is frag or t.label != frag.label or not len(t.points):
                    continue
                tree = cast(cKDTree, t.tree())  # t has points, so a tree
                d, _ = tree.query(frag.points, k=1, distance_upper_bound=cfg.merge_touching)
                if np.isfinite(d).any() and (best is None or t.observations > best.observations):
                    best = t
            if best is not None:
                best.absorb(frag, cfg)
                self.tracks = [t for t in self.tracks if t is not frag]
                merges += 1
        return merges


def _claimed_apart(track: ObjectTrack, obs: ObjectObservation) -> bool:
    """Whether ``track`` (class-agnostic) took another instance of ``obs``'s frame."""
    if obs.label != UNLABELLED or obs.instance_id is None:
        return False
    claimed = track.claims.get(obs.frame)
    return claimed is not None and claimed != obs.instance_id


def _seen_apart(a: ObjectTrack, b: ObjectTrack) -> bool:
    """Whether two class-agnostic tracks took different instance ids in one frame."""
    if a.label != UNLABELLED:
        return False
    return any(b.claims.get(f, i) != i for f, i in a.claims.items())


def track_vertex(topomap: TopoMap, track: ObjectTrack) -> Vertex:
    """A new object vertex (not yet added) for a track: its box, observations and confidence."""
    v = Vertex(
        id=topomap.new_vertex_id(),
        node_type="object",
        class_name=track.label,
        bbox_center=(0.0, 0.0, 0.0),
        bbox_extent=(0.0, 0.0, 0.0),
        observations=track.observations,
        confidence=min(1.0, max(0.0, track.confidence)),
    )
    v.set_box(track.lo, track.hi)
    return v
