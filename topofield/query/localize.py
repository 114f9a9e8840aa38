"""Localization with text and image queries (paper: "Localization with Text/Image Query").

The query is embedded (sentence encoder for the semantic head, CLIP text/image tower or the
appearance descriptor for the visual head), compared with every indexed point's cached head
outputs, and the best points are clustered into boxes with their predicted regions.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

from topofield.errors import InputError
from topofield.query.index import QueryIndex

__all__ = [
    "Cluster",
    "Heatmap",
    "LocalizeConfig",
    "Localization",
    "cluster_points",
    "connected_labels",
    "heatmap",
    "localize",
]


@dataclass
class LocalizeConfig:
    """Output shape of a localization."""

    top_k: int = 256
    """Best points kept (and clustered)."""
    cluster_radius: float = 0.2
    """Points closer than this (metres) join one cluster."""
    min_cluster_points: int = 3
    """Smaller clusters are dropped (unless nothing else remains)."""
    max_clusters: int = 5
    """Clusters returned, best first."""
    heatmap_resolution: float = 0.1
    """Top-down heatmap cell size (metres)."""
    score_window: float = 0.1
    """Only points within this cosine similarity of the best point are clustered (at least
    ``min_cluster_points``); the rest of the top-k are still returned as points."""
    rank_temperature: float = 0.02
    """Clusters are ranked by the sum of exp((s - s_max) / rank_temperature) over their points:
    a few points at the best similarity outweigh many that are merely close to it (a large
    wall of "bathroom" points must not beat the small toilet that "toilet in the bathroom"
    names)."""


@dataclass
class Cluster:
    """A group of high-similarity points."""

    center: np.ndarray
    """(3,) mean position, metres."""
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    score: float
    """Mean similarity of its points."""
    weight: float
    """Ranking key: sum over its points of exp((s - s_max) / rank_temperature)."""
    n_points: int
    region: str | None
    """Predicted region (majority of its points' predicted regions)."""
    point_index: np.ndarray = field(repr=False)
    """Indices into the localization's top points (``Localization.points``)."""
    room: str | None = None
    """The name of the room (region vertex) holding the cluster's centre, where the scene's map
    names its rooms (:mod:`topofield.query.rooms`)."""
    room_id: int | None = None
    """That room's region vertex id."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "center": self.center.tolist(),
            "bbox_min": self.bbox_min.tolist(),
            "bbox_max": self.bbox_max.tolist(),
            "score": self.score,
            "n_points": self.n_points,
            "region": self.region,
            "room": self.room,
            "room_id": self.room_id,
        }


@dataclass
class Heatmap:
    """Top-down similarity map: ``values[iy, ix]`` in [0, 1], NaN where no point falls."""

    values: np.ndarray
    origin: tuple[float, float]
    resolution: float

    def to_dict(self) -> dict[str, Any]:
        vals = np.round(self.values, 3)
        return {
            "origin": list(self.origin),
            "resolution": self.resolution,
            "width": int(vals.shape[1]),
            "height": int(vals.shape[0]),
            "values": [[None if np.isnan(v) else float(v) for v in row] for row in vals],
        }

    def to_png_bytes(self, points: np.ndarray | None = None, title: str = "") -> bytes:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        h, w = self.values.shape
        extent = (
            self.origin[0],
            self.origin[0] + w * self.resolution,
            self.origin[1],
            self.origin[1] + h * self.resolution,
        )
        fig, ax = plt.subplots(figsize=(7, 7 * h / max(w, 1) + 0.5), dpi=100)
        cmap = plt.get_cmap("inferno").with_extremes(bad="#dddddd")
        im = ax.imshow(
            np.ma.masked_invalid(self.values),
            origin="lower",
            extent=extent,
            cmap=cmap,
            vmin=0,
            vmax=1,
        )
        if points is not None and len(points):
            ax.scatter(points[:, 0], points[:, 1], s=4, c="#00e5ff", label="best points")
            ax.legend(loc="upper right", fontsize=8)
        ax.set_title(title)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        fig.colorbar(im, ax=ax, fraction=0.04, label="similarity (scaled)")
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        plt.close(fig)
        return buf.getvalue()

    def save_png(self, path: str | Path, points: np.ndarray | None = None, title: str = "") -> None:
        from topofield.atomic_files import atomic_write_bytes

        atomic_write_bytes(Path(path), self.to_png_bytes(points, title))


@dataclass
class Localization:
    """The answer to a text or image query."""

    query: str
    """The text, or a description of the image."""
    kind: str
    """"text" or "image"."""
    heads: dict[str, float]
    """Heads used and their weights."""
    points: np.ndarray
    """(k, 3) best points, best first."""
    scores: np.ndarray
    """(k,) their fused similarities."""
    clusters: list[Cluster]
    heatmap: Heatmap | None = None
    view_region: str | None = None
    """Image queries: the region the view most likely shows."""
    region_scores: dict[str, float] | None = None

    @property
    def best(self) -> Cluster | None:
        return self.clusters[0] if self.clusters else None


def cluster_points(
    points: np.ndarray,
    scores: np.ndarray,
    regions: list[str | None],
    config: LocalizeConfig,
) -> list[Cluster]:
    """Connected components of points within ``cluster_radius``, ranked by their softmax weight
    (see :attr:`LocalizeConfig.rank_temperature`)."""
    n = len(points)
    if n == 0:
        return []
    if n <= 32:  # few points: dense distances beat building a tree
        d2 = ((points[:, None, :] - points[None, :, :]) ** 2).sum(-1)
        pairs = np.argwhere(np.triu(d2 <= config.cluster_radius**2, 1))
    else:
        pairs = cKDTree(points).query_pairs(config.cluster_radius, output_type="ndarray")
    ncomp, labels = connected_labels(n, pairs)
    weights = np.exp((scores - scores.max()) / max(config.rank_temperature, 1e-6))
    comp_weight = np.bincount(labels, weights=weights, minlength=ncomp)
    comp_size = np.bincount(labels, minlength=ncomp)
    order = np.argsort(-comp_weight, kind="stable")
    big = order[comp_size[order] >= config.min_cluster_points]
    chosen = (big if len(big) else order)[: config.max_clusters]  # only these become clusters
    # per-component statistics in one pass (points grouped by component)
    by_comp = np.argsort(labels, kind="stable")
    starts = np.concatenate(([0], np.cumsum(comp_size)[:-1]))
    grouped = points[by_comp]
    lo = np.minimum.reduceat(grouped, starts, axis=0)
    hi = np.maximum.reduceat(grouped, starts, axis=0)
    center = np.add.reduceat(grouped.astype(np.float64), starts, axis=0) / comp_size[:, None]
    mean_score = np.add.reduceat(scores[by_comp].astype(np.float64), starts) / comp_size
    clusters: list[Cluster] = []
    for c in chosen.tolist():
        idx = by_comp[starts[c] : starts[c] + comp_size[c]]
        regs = [regions[i] for i in idx.tolist() if regions[i] is not None]
        region = max(sorted(set(regs)), key=regs.count) if regs else None
        clusters.append(
            Cluster(
                center=center[c].astype(points.dtype),
                bbox_min=lo[c],
                bbox_max=hi[c],
                score=float(mean_score[c]),
                weight=float(comp_weight[c]),
                n_points=int(comp_size[c]),
                region=region,
                point_index=idx,
            )
        )
    return clusters


def connected_labels(n: int, pairs: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of the graph on ``n`` vertices with edges ``pairs`` (E, 2):
    (count, (n,) labels 0..count-1 numbered by their smallest vertex). Min-label hooking with
    pointer jumping, vectorised (scipy's csgraph costs ~1 ms of sparse-matrix set-up for the
    few hundred points a localization clusters)."""
    labels = np.arange(n)
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        while True:
            li, lj = labels[i], labels[j]
            low = np.minimum(li, lj)
            new = labels.copy()
            np.minimum.at(new, li, low)  # hook both roots onto the smaller label
            np.minimum.at(new, lj, low)
            while True:  # pointer jumping: every vertex points at its root
                nxt = new[new]
                if np.array_equal(nxt, new):
                    break
                new = nxt
            if np.array_equal(new, labels):
                break
            labels = new
    roots, labels = np.unique(labels, return_inverse=True)
    return len(roots), labels.reshape(-1)


def heatmap(points: np.ndarray, scores: torch.Tensor, resolution: float) -> Heatmap:
    """Max similarity per top-down cell, scaled to [0, 1] over the occupied cells."""
    lo = points[:, :2].min(axis=0)
    cells = np.floor((points[:, :2] - lo) / resolution).astype(np.int64)
    w, h = int(cells[:, 0].max()) + 1, int(cells[:, 1].max()) + 1
    flat = torch.from_numpy(cells[:, 1] * w + cells[:, 0])
    out = torch.full((h * w,), float("-inf"))
    out = out.scatter_reduce(0, flat, scores.float().cpu(), reduce="amax", include_self=True)
    vals = out.numpy().reshape(h, w)
    occupied = np.isfinite(vals)
    v = np.full(vals.shape, np.nan, dtype=np.float32)
    if occupied.any():
        lo_v, hi_v = vals[occupied].min(), vals[occupied].max()
        v[occupied] = (vals[occupied] - lo_v) / max(hi_v - lo_v, 1e-6)
    return Heatmap(v, (float(lo[0]), float(lo[1])), resolution)


def _top_k(scores: torch.Tensor, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices and float32 values of the k best scores, best first (ties: lower index first on
    the CPU path). On the CPU numpy's partition is faster than torch.topk right after a BLAS
    call (0.36 against 0.54 ms for 100k scores on 2 cores)."""
    if scores.device.type != "cpu":
        top = torch.topk(scores, k)
        return top.indices.cpu().numpy(), top.values.float().cpu().numpy()
    a = scores.float().numpy()
    part = np.argpartition(-a, k - 1)[:k] if k < len(a) else np.arange(len(a))
    order = np.lexsort((part, -a[part]))
    sel = part[order]
    return sel, a[sel].astype(np.float32)


def localize(
    index: QueryIndex,
    queries: dict[str, tuple[float, np.ndarray]],
    region_labels: list[str],
    config: LocalizeConfig | None = None,
    query: str = "",
    kind: str = "text",
    with_heatmap: bool = False,
    within: np.ndarray | None = None,
) -> Localization:
    """Rank indexed points by the weighted sum of per-head cosine similarities.

    Args:
        index: the scene's query index.
        queries: head name -> (weight, (D,) L2-normalised query vector in that head's space).
        region_labels: names of the index's predicted region ids.
        within: (M,) bool over the index's points: rank only these (a named room's); None: all.
    """
    config = config or LocalizeConfig()
    if len(index) == 0:
        raise InputError("the scene's query index is empty")
    total: torch.Tensor | None = None
    weights: dict[str, float] = {}
    for head, (w, vec) in queries.items():
        if not index.has_head(head) or w <= 0:
            continue
        s = index.similarity(head, vec)[0]
        if w != 1.0:
            s = s * float(w)
        total = s if total is None else total + s
        weights[head] = float(w)
    if total is None:
        raise InputError(f"none of the heads {sorted(queries)} is in the index ({index.heads})")
    k = min(config.top_k, len(index))
    if within is not None:
        within = np.asarray(within, dtype=bool)
        if within.shape != (len(index),):
            raise ValueError(f"within must be ({len(index)},) bool, got {within.shape}")
        k = min(k, int(within.sum()))
        if k == 0:
            raise InputError("no indexed point of the scene lies where the query asks")
        total = total.masked_fill(torch.from_numpy(~within), float("-inf"))
    sel, sc = _top_k(total, k)
    pts = index.points[sel]
    near = np.flatnonzero(sc >= sc[0] - config.score_window)
    if len(near) < config.min_cluster_points:
        near = np.arange(min(len(sc), config.min_cluster_points))
    regs: list[str | None] = [None] * len(near)
    if index.region is not None:
        n_labels = len(region_labels)
        regs = [
            region_labels[r] if 0 <= r < n_labels else None
            for r in index.region[sel[near]].tolist()
        ]
    clusters = cluster_points(pts[near], sc[near], regs, config)
    for c in clusters:
        c.point_index = near[c.point_index]
    hm = heatmap(index.points, total, config.heatmap_resolution) if with_heatmap else None
    return Localization(
        query=query, kind=kind, heads=weights, points=pts, scores=sc, clusters=clusters, heatmap=hm
    )
