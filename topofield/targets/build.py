"""Compute LOP targets from a scan (paper: "Target Feature Processing").

For every sampled pixel of every training frame:

- object pixels (inside a detection mask): visual target = image embedding of the object's box
  crop; semantic target = sentence embedding of "<label> in the <region>" with the region of
  that pixel's 3D point (CLIP-Field mode: "<label>");
- background pixels: visual target = image embedding of the whole view; semantic target =
  sentence embedding of the region name (CLIP-Field mode: none, weight 0);
- region target (Topo-Field mode only) = text embedding of the region name in the region
  head's space (CLIP text when the image encoder has a text tower, else the sentence encoder).

Weights: visual exp(-c * distance to camera), semantic = detector confidence, region 1.
Label ids (negatives with the same id are masked in the loss): same crop/view (visual), same
text (semantic), same region (region).

The samples stream through a budget (``TargetConfig.max_points``,
:mod:`topofield.targets.budget`): a stratified reservoir per region and per object, so the
memory of a build is bounded by the budget, not by the length of the scan.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from topofield.perception.protocols import Detector, ImageEncoder, TextEncoder
from topofield.scan.scan import Scan
from topofield.targets.budget import SampleReservoir
from topofield.targets.config import TargetConfig
from topofield.targets.types import Head, HeadTargets, LOPTargets

__all__ = ["Encoders", "build_targets"]

log = logging.getLogger(__name__)


@dataclass
class Encoders:
    """The foundation models that produce the targets."""

    text: TextEncoder
    """Sentence encoder: semantic head targets."""
    image: ImageEncoder
    """Image encoder: visual head targets."""
    region_text: TextEncoder
    """Text encoder of the region head (CLIP text when available, else ``text``)."""
    detector: Detector
    """Object masks for object pixels."""

    def describe(self) -> dict[str, dict[str, object]]:
        return {
            "text": {"name": self.text.name, "dim": self.text.dim},
            "image": {
                "name": self.image.name,
                "dim": self.image.dim,
                "supports_text": bool(self.image.supports_text),
            },
            "region_text": {"name": self.region_text.name, "dim": self.region_text.dim},
            "detector": {"name": self.detector.name},
        }


class _TextTable:
    """Unique texts -> rows, encoded in one batch at the end."""

    def __init__(self) -> None:
        self.rows: dict[str, int] = {}

    def row(self, text: str) -> int:
        r = self.rows.get(text)
        if r is None:
            r = self.rows[text] = len(self.rows)
        return r

    def texts(self) -> list[str]:
        return list(self.rows)


@dataclass
class _Samples:
    """What the frames contributed so far: per-point chunks and the tables they index."""

    sem: _TextTable = field(default_factory=_TextTable)
    """Semantic texts (rows of the semantic table)."""
    visual_rows: list[np.ndarray] = field(default_factory=list)
    """One (k, D) block of image embeddings per frame: [view, crops...]."""
    n_visual: int = 0
    """Rows in ``visual_rows`` so far."""
    chunks: dict[str, list[np.ndarray]] = field(
        default_factory=lambda: {
            k: [] for k in ("xyz", "vis", "vis_w", "sem", "sem_w", "reg", "rid", "iid", "frame")
        }
    )
    """Per-frame (n,) arrays of the sampled points, by field."""
    object_labels: dict[str, None] = field(default_factory=dict)
    """The detected labels, in order of first sight."""
    reservoir: SampleReservoir = field(default_factory=lambda: SampleReservoir(None))
    """The budget of the per-point chunks (``TargetConfig.max_points``)."""

    def compact(self) -> None:
        """Drop the samples the reservoir lets go (the chunks become one block each)."""
        keep = self.reservoir.keep()
        if keep is None:
            return
        for name, blocks in self.chunks.items():
            if blocks:
                self.chunks[name] = [np.concatenate(blocks)[keep]]


def build_targets(
    scan: Scan,
    config: TargetConfig,
    encoders: Encoders,
    frames: Sequence[int] | None = None,
    progress: Callable[[float], None] | None = None,
) -> LOPTargets:
    """Sample pixels of ``frames`` (default: the config's training split) and compute targets.

    In Topo-Field mode the scan needs a region layout; points outside every region are dropped.
    """
    topo = config.mode == "topofield"
    layout = scan.regions
    if topo and layout is None:
        raise ValueError(
            f"scan {scan.name} has no region layout: pass a regions.json (Topo-Field needs one) "
            "or use mode='clipfield'"
        )
    if frames is None:
        frames, _ = scan.split(config.frame_step, config.holdout_every)
    frames = list(frames)
    if not frames:
        raise ValueError("no frames selected for targets")
    rng = np.random.default_rng(config.seed)
    region_labels = layout.labels if layout is not None else []

    # region id -> index into region_labels (vectorised lookups below)
    max_id = max((r.id for r in layout), default=-1) if layout is not None else -1
    label_index_of_id = np.full(max_id + 2, -1, dtype=np.int64)  # last slot: id -1
    if layout is not None:
        for r in layout:
            label_index_of_id[r.id] = region_labels.index(r.label)

    samples = _Samples(
        reservoir=SampleReservoir(config.max_points, config.min_object_points, config.seed)
    )
    for done, fi in enumerate(frames):
        _sample_frame(scan, fi, config, encoders, rng, label_index_of_id, region_labels, samples)
        if samples.reservoir.due():  # the buffers stay within twice the budget
            samples.compact()
        if progress is not None:
            progress((done + 1) / len(frames))
    samples.compact()

    targets = _assemble(samples, config, encoders, region_labels)
    targets.kept = samples.reservoir.report(targets.region_id)
    log.info("targets: %s", targets.kept.to_text())
    if config.voxel_size is not None:
        targets = voxel_merge(targets, config.voxel_size)
    log.info(
        "targets: %d points from %d frames, %.1f MB",
        len(targets),
        len(frames),
        targets.nbytes() / 1e6,
    )
    return targets


def _sample_frame(
    scan: Scan,
    fi: int,
    config: TargetConfig,
    encoders: Encoders,
    rng: np.random.Generator,
    label_index_of_id: np.ndarray,
    region_labels: list[str],
    samples: _Samples,
) -> None:
    """Sample the pixels of frame ``fi`` and add their targets to ``samples``: the frame's
    view and detection crops embedded, a semantic text per (detection, region) pair."""
    topo = config.mode == "topofield"
    layout = scan.regions
    chunks = samples.chunks
    frame = scan[fi]
    pts, valid, pix = frame.points(1, *scan.depth_range)
    idx = np.flatnonzero(valid & (rng.random(len(valid)) < config.pixel_probability))
    p_rid = layout.region_of(pts[idx]) if layout is not None else np.full(len(idx), -1, np.int64)
    if topo:
        inside = p_rid >= 0
        idx, p_rid = idx[inside], p_rid[inside]
    p_li = label_index_of_id[p_rid]  # (n,) region label index, -1 outside
    dets = [
        d
        for d in encoders.detector.detect(frame, scan.instance_table)
        if d.score >= config.min_score and d.area >= config.min_mask_pixels
    ]
    # pixel -> detection (largest first, so smaller objects drawn later win on overlap)
    det_map = np.full((frame.height, frame.width), -1, dtype=np.int32)
    for k, d in enumerate(dets):
        det_map[d.mask] = k
    det_of = det_map[pix[idx, 1], pix[idx, 0]]
    crops = [d.crop(frame.rgb, config.crop_padding) for d in dets]
    emb = encoders.image.encode_images([frame.rgb, *crops])  # (1 + n_det, D)
    samples.visual_rows.append(emb)
    vis = np.where(det_of >= 0, samples.n_visual + 1 + det_of, samples.n_visual).astype(np.int32)
    samples.n_visual += len(emb)

    # semantic text per (detection, region) pair, built once per distinct pair
    pairs, inverse = np.unique(np.stack([det_of, p_li], axis=1), axis=0, return_inverse=True)
    pair_rows = np.empty(len(pairs), dtype=np.int32)
    pair_w = np.empty(len(pairs), dtype=np.float32)
    for j, (k, li) in enumerate(pairs.tolist()):
        region = region_labels[li] if li >= 0 else ""
        if k >= 0:
            label = dets[k].label
            samples.object_labels[label] = None
            text = config.prompt.format(label=label, region=region) if topo else label
            pair_w[j] = dets[k].score
        elif topo:
            text = region
            pair_w[j] = 1.0
        else:
            text = "background"  # CLIP-Field: background has no semantic text (weight 0)
            pair_w[j] = 0.0
        pair_rows[j] = samples.sem.row(text)
    inverse = inverse.ravel()

    dist = np.linalg.norm(pts[idx] - frame.camera_center[None, :].astype(np.float32), axis=1)
    chunks["xyz"].append(pts[idx])
    chunks["vis"].append(vis)
    chunks["vis_w"].append(np.exp(-config.distance_decay * dist).astype(np.float32))
    chunks["sem"].append(pair_rows[inverse])
    chunks["sem_w"].append(pair_w[inverse])
    chunks["rid"].append(p_rid)
    if topo:
        chunks["reg"].append(p_li.astype(np.int32))
    ids = np.array([d.instance_id or 0 for d in dets] + [0], dtype=np.int64)
    chunks["iid"].append(ids[det_of])  # det_of = -1 picks the trailing 0
    chunks["frame"].append(np.full(len(idx), fi, dtype=np.int32))
    samples.reservoir.offer(p_rid, chunks["iid"][-1])


def _assemble(
    samples: _Samples, config: TargetConfig, encoders: Encoders, region_labels: list[str]
) -> LOPTargets:
    """The targets of all sampled points: the semantic and region tables encoded in one batch
    each, the per-point arrays concatenated."""
    topo = config.mode == "topofield"
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in samples.chunks.items()}
    sem_texts = samples.sem.texts()
    visual = np.concatenate(samples.visual_rows).astype(np.float32)
    vis = cat["vis"].astype(np.int64)
    if samples.reservoir.sampled > len(vis):  # the budget dropped samples: only rows still used
        used, inverse = np.unique(vis, return_inverse=True)
        visual, vis = visual[used], inverse.ravel()
    heads: dict[str, HeadTargets] = {
        Head.VISUAL.value: HeadTargets(
            table=visual,
            index=vis.astype(np.int32),
            weight=cat["vis_w"].astype(np.float32),
            label=vis.astype(np.int64),
        ),
        Head.SEMANTIC.value: HeadTargets(
            table=encoders.text.encode_texts(sem_texts).astype(np.float32),
            index=cat["sem"].astype(np.int32),
            weight=cat["sem_w"].astype(np.float32),
            label=cat["sem"].astype(np.int64),
            texts=sem_texts,
        ),
    }
    if topo:
        heads[Head.REGION.value] = HeadTargets(
            table=encoders.region_text.encode_texts(region_labels).astype(np.float32),
            index=cat["reg"].astype(np.int32),
            weight=np.ones(len(cat["reg"]), dtype=np.float32),
            label=cat["reg"].astype(np.int64),
            texts=list(region_labels),
        )
    return LOPTargets(
        xyz=cat["xyz"].astype(np.float32).reshape(-1, 3),
        heads=heads,
        region_id=cat["rid"].astype(np.int64),
        instance_id=cat["iid"].astype(np.int64),
        frame_index=cat["frame"].astype(np.int32),
        region_labels=list(region_labels),
        object_labels=sorted(samples.object_labels),
        mode=config.mode,
    )


def voxel_merge(targets: LOPTargets, voxel_size: float) -> LOPTargets:
    """Merge samples in the same voxel that share every head's target: one sample each, at the
    mean position with the mean weights (the paper's averaged, distilled point cloud)."""
    if len(targets) == 0:
        return targets
    vox = np.floor(targets.xyz / voxel_size).astype(np.int64)
    cols = [vox[:, 0], vox[:, 1], vox[:, 2]] + [
        h.index.astype(np.int64) for h in targets.heads.values()
    ]
    key = np.stack(cols, axis=1)
    _, first, inverse, counts = np.unique(
        key, axis=0, return_index=True, return_inverse=True, return_counts=True
    )
    inverse = inverse.ravel()
    n = len(first)

    def mean(values: np.ndarray) -> np.ndarray:
        out = np.zeros((n, *values.shape[1:]), dtype=np.float64)
        np.add.at(out, inverse, values)
        return (out / counts.reshape(-1, *([1] * (values.ndim - 1)))).astype(np.float32)

    merged = targets.subset(first)
    merged.xyz = mean(targets.xyz.astype(np.float64))
    for name, head in targets.heads.items():
        merged.heads[name].weight = mean(head.weight.astype(np.float64))
    return merged
