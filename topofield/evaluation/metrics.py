"""The paper's metrics of the learned field, measured on held-out frames with ground truth.

- Region inference (paper Table 1, supplement Table 1): accuracy of the predicted region of
  held-out back-projected points, and per-region accuracy (recall), precision and F1.
- Text localization (paper's text-query table): queries "<object> in the <region>" from the
  ground truth, favouring classes present in two or more regions; mean distance (m) from the
  predicted points to the ground-truth object's points, and accuracy = the predicted centre lies
  in the correct region.
- Image localization (paper's image-query table): held-out views as queries; the
  similarity-weighted average distance (m) between the predicted point cloud and the view's own
  back-projected points.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from topofield.query.engine import SceneQuery
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan

__all__ = [
    "TextQuery",
    "evaluate_image_queries",
    "evaluate_regions",
    "evaluate_text_queries",
    "held_out_points",
    "text_queries_from_ground_truth",
]


def held_out_points(
    scan: Scan, frames: Sequence[int], stride: int = 6, max_points: int = 200_000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Back-projected points of ``frames`` (every ``stride``-th pixel) with their layout region
    and instance id: ``(points (N, 3), region_id (N,), instance_id (N,))``, inside the layout."""
    pts, iids = [], []
    for frame in scan.frames(frames):
        p, valid, pix = frame.points(stride, *scan.depth_range)
        p = p[valid]
        inst = (
            frame.instances[pix[valid, 1], pix[valid, 0]]
            if frame.instances is not None
            else np.zeros(len(p), np.int64)
        )
        pts.append(p)
        iids.append(inst.astype(np.int64))
    if not pts:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.int64), np.zeros(0, np.int64)
    p = np.concatenate(pts)
    i = np.concatenate(iids)
    r = scan.regions.region_of(p) if scan.regions is not None else np.full(len(p), -1)
    inside = r >= 0
    p, r, i = p[inside], r[inside], i[inside]
    if len(p) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(len(p), max_points, replace=False))
        p, r, i = p[keep], r[keep], i[keep]
    return p, r, i


def evaluate_regions(
    query: SceneQuery, layout: RegionLayout, points: np.ndarray, region_id: np.ndarray
) -> dict[str, Any]:
    """Region accuracy over points with known regions, and per-region accuracy/precision/F1.

    Ground truth and prediction are compared by label (several regions may share one)."""
    labels = query.region_labels
    gt = np.array(
        [
            labels.index(layout[int(r)].label) if layout[int(r)].label in labels else -1
            for r in region_id
        ]
    )
    pred = (
        np.concatenate(
            [query.regions(points[s : s + 50_000]).index for s in range(0, len(points), 50_000)]
        )
        if len(points)
        else np.zeros(0, np.int64)
    )
    ok = gt >= 0
    acc = float(np.mean(pred[ok] == gt[ok])) if ok.any() else float("nan")
    per: dict[str, dict[str, float]] = {}
    for li, name in enumerate(labels):
        tp = int(np.sum((pred == li) & (gt == li)))
        support = int(np.sum(gt == li))
        predicted = int(np.sum((pred == li) & ok))
        if support == 0 and predicted == 0:
            continue
        rec = tp / support if support else float("nan")
        prec = tp / predicted if predicted else 0.0
        f1 = 2 * prec * rec / (prec + rec) if support and (prec + rec) > 0 else 0.0
        per[name] = {"accuracy": rec, "precision": prec, "f1": f1, "support": support}
    return {"region_accuracy": acc, "per_region": per, "region_points": int(ok.sum())}


@dataclass(frozen=True)
class TextQuery:
    """A text query with its ground truth: the objects of one class in one region."""

    text: str
    label: str
    region_label: str
    region_ids: tuple[int, ...]
    instance_ids: tuple[int, ...]


def text_queries_from_ground_truth(
    scan: Scan, max_queries: int = 60, prompt: str = "{label} in the {region}"
) -> list[TextQuery]:
    """ "<object> in the <region>" for the scan's annotated instances, classes present in two or
    more regions first (the case the method is for), then the others."""
    layout = scan.regions
    if layout is None:
        raise ValueError("text queries need a region layout")
    groups: dict[tuple[str, str], list[tuple[int, int]]] = defaultdict(list)
    for info in scan.instance_table:
        rid = info.region_id
        if rid is None and info.bbox_min is not None:
            c = (np.array(info.bbox_min) + np.array(info.bbox_max)) / 2
            rid = int(layout.region_of(c[None, :2])[0])
        if rid is None or rid < 0:
            continue
        groups[(info.label, layout[rid].label)].append((info.id, rid))
    regions_per_class: dict[str, set[str]] = defaultdict(set)
    for label, region in groups:
        regions_per_class[label].add(region)
    keys = sorted(groups, key=lambda k: (len(regions_per_class[k[0]]) < 2, k))
    out = []
    for label, region in keys[:max_queries]:
        members = groups[(label, region)]
        out.append(
            TextQuery(
                text=prompt.format(label=label, region=region),
                label=label,
                region_label=region,
                region_ids=tuple(sorted({r for _, r in members})),
                instance_ids=tuple(i for i, _ in members),
            )
        )
    return out


def _instance_points(scan: Scan, frames: Sequence[int], stride: int = 2) -> dict[int, np.ndarray]:
    pts: dict[int, list[np.ndarray]] = defaultdict(list)
    for frame in scan.frames(frames):
        if frame.instances is None:
            continue
        p, valid, pix = frame.points(stride, *scan.depth_range)
        inst = frame.instances[pix[:, 1], pix[:, 0]]
        for iid in np.unique(inst[valid & (inst > 0)]):
            pts[int(iid)].append(p[valid & (inst == iid)])
    return {k: np.concatenate(v) for k, v in pts.items()}


def evaluate_text_queries(
    query: SceneQuery, scan: Scan, queries: Sequence[TextQuery], frames: Sequence[int] | None = None
) -> dict[str, Any]:
    """Mean distance (m) from the best cluster's points to the ground-truth objects' points, and
    the share of queries whose best cluster centre lies in the right region."""
    layout = scan.regions
    assert layout is not None
    obj_pts = _instance_points(scan, frames if frames is not None else range(len(scan)))
    dists, hits, rows, unseen = [], [], [], []
    for q in queries:
        gt = [obj_pts[i] for i in q.instance_ids if i in obj_pts]
        if not gt:
            unseen.append(q.text)  # no frame shows the object: nothing to measure against
            continue
        tree = cKDTree(np.concatenate(gt))
        loc = query.localize_text(q.text)
        best = loc.best
        if best is None:
            continue
        pred = loc.points[best.point_index]
        d = float(tree.query(pred)[0].mean())
        rid = int(layout.region_of(best.center[None, :])[0])
        hit = rid in q.region_ids
        dists.append(d)
        hits.append(hit)
        rows.append(
            {
                "text": q.text,
                "distance_m": d,
                "correct_region": hit,
                "predicted_region": best.region,
            }
        )
    return {
        "text_accuracy": float(np.mean(hits)) if hits else float("nan"),
        "text_distance_m": float(np.mean(dists)) if dists else float("nan"),
        "text_queries": len(rows),
        "text_queries_unseen": unseen,
        "text_results": rows,
    }


def evaluate_image_queries(
    query: SceneQuery, scan: Scan, frames: Sequence[int], max_queries: int = 40, stride: int = 4
) -> dict[str, Any]:
    """Similarity-weighted mean distance (m) from the predicted points to the view's own points,
    and the share of views whose estimated region is the camera's region."""
    frames = list(frames)
    if len(frames) > max_queries:
        frames = [
            frames[i] for i in np.linspace(0, len(frames) - 1, max_queries).round().astype(int)
        ]
    dists, region_hits = [], []
    for frame in scan.frames(frames):
        p, valid, _ = frame.points(stride, *scan.depth_range)
        if valid.sum() < 10:
            continue
        tree = cKDTree(p[valid])
        loc = query.localize_image(frame.rgb)
        w = np.clip(loc.scores, 0, None) + 1e-6
        d = tree.query(loc.points)[0]
        dists.append(float(np.sum(w * d) / np.sum(w)))
        if scan.regions is not None and loc.view_region is not None:
            cam = frame.camera_center[None, :]
            rid = int(scan.regions.region_of(cam)[0])
            if rid >= 0:
                region_hits.append(scan.regions[rid].label == loc.view_region)
    return {
        "image_distance_m": float(np.mean(dists)) if dists else float("nan"),
        "image_region_accuracy": float(np.mean(region_hits)) if region_hits else float("nan"),
        "image_queries": len(dists),
    }
