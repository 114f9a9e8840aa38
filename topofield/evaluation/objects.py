"""Class-agnostic object recall: did a detector find the objects, whatever it called them?

``box_recall``: the share of ground-truth objects seen in at least ``min_frames`` frames (from
the scan's instance masks, :func:`~topofield.evaluation.topomap.instance_visibility`) that are
matched one to one (Hungarian on 3D box IoU) to a found box with IoU >= ``min_iou``. Issue 12's
measure of the ``geometric`` detector (target >= 0.7 at IoU 0.25 and 3 frames).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from topofield.scan.instances import InstanceTable
from topofield.topomap.relations import box_iou

if TYPE_CHECKING:
    from topofield.topomap.schema import TopoMap

__all__ = ["box_recall", "map_object_boxes"]


def map_object_boxes(topomap: TopoMap) -> list[tuple[np.ndarray, np.ndarray]]:
    """(lo, hi) world corners of a map's object vertices."""
    out = []
    for v in topomap.objects():
        c, e = np.asarray(v.bbox_center, float), np.asarray(v.bbox_extent, float)
        out.append((c - e / 2, c + e / 2))
    return out


def box_recall(
    boxes: Sequence[tuple[np.ndarray, np.ndarray]],
    truth: InstanceTable,
    visibility: Mapping[int, int],
    *,
    min_frames: int = 3,
    min_iou: float = 0.25,
) -> dict[str, Any]:
    """Recall of ground-truth boxes by found ``boxes`` (class-agnostic, one to one).

    Returns ``recall``, ``objects`` (ground truth counted), ``found``, ``boxes`` (found boxes),
    ``mean_iou`` of the matches and ``missed`` (labels of the objects not found).
    """
    gt = [i for i in truth if i.bbox_min is not None and visibility.get(i.id, 0) >= min_frames]
    iou = np.zeros((len(gt), len(boxes)))
    for a, g in enumerate(gt):
        for b, (lo, hi) in enumerate(boxes):
            iou[a, b] = box_iou(np.asarray(g.bbox_min), np.asarray(g.bbox_max), lo, hi)
    matched: dict[int, float] = {}
    if len(gt) and len(boxes):
        rows, cols = linear_sum_assignment(-iou)
        matched = {
            gt[r].id: float(iou[r, c])
            for r, c in zip(rows, cols, strict=True)
            if iou[r, c] >= min_iou
        }
    return {
        "recall": len(matched) / len(gt) if gt else 1.0,
        "objects": len(gt),
        "found": len(matched),
        "boxes": len(boxes),
        "mean_iou": float(np.mean(list(matched.values()))) if matched else 0.0,
        "missed": sorted(g.label for g in gt if g.id not in matched),
    }
