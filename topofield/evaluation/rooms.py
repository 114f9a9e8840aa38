"""A proposed region layout against a drawn one: rooms matched one to one (Hungarian on IoU),
per-room IoU, rooms found / extra / missed, and how many matched rooms carry the true name."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from topofield.scan.regions import RegionLayout

__all__ = ["evaluate_layout", "layout_iou", "relabel_truth"]


def _raster(layout: RegionLayout, lo: np.ndarray, shape: tuple[int, int], res: float) -> np.ndarray:
    """(H, W) int64 region id of each cell centre (first region wins), -1 outside."""
    h, w = shape
    iy, ix = np.mgrid[0:h, 0:w]
    xy = np.stack([lo[0] + (ix.ravel() + 0.5) * res, lo[1] + (iy.ravel() + 0.5) * res], axis=1)
    return layout.region_of(xy).reshape(h, w)


def layout_iou(
    proposed: RegionLayout, truth: RegionLayout, resolution: float = 0.05
) -> tuple[np.ndarray, list[int], list[int]]:
    """IoU of every (true, proposed) pair of regions on a common grid: ``(iou (T, P), true ids,
    proposed ids)``. Layouts of several storeys (regions bounded in z) are compared storey by
    storey: rooms whose height ranges overlap by less than half the shorter one have IoU 0."""
    t_groups, p_groups = _storeys(truth), _storeys(proposed)
    if len(t_groups) == 1 and len(p_groups) == 1:
        return _flat_iou(proposed, truth, resolution)
    tid, pid = truth.ids, proposed.ids
    iou = np.zeros((len(tid), len(pid)))
    ti = {r: i for i, r in enumerate(tid)}
    pi = {r: i for i, r in enumerate(pid)}
    for tz, tids in t_groups.items():
        for pz, pids in p_groups.items():
            if not _same_storey(tz, pz):
                continue
            sub, sub_t, sub_p = _flat_iou(_subset(proposed, pids), _subset(truth, tids), resolution)
            for a, t in enumerate(sub_t):
                for b, q in enumerate(sub_p):
                    iou[ti[t], pi[q]] = sub[a, b]
    return iou, tid, pid


def _storeys(layout: RegionLayout) -> dict[tuple[float | None, float | None], list[int]]:
    """Region ids grouped by their height range."""
    out: dict[tuple[float | None, float | None], list[int]] = {}
    for r in layout:
        out.setdefault((r.z_min, r.z_max), []).append(r.id)
    return out


def _same_storey(
    a: tuple[float | None, float | None], b: tuple[float | None, float | None]
) -> bool:
    """Whether two height ranges overlap by at least half the shorter one (an open range
    overlaps everything)."""
    a0, a1 = a
    b0, b1 = b
    if a0 is None or a1 is None or b0 is None or b1 is None:
        return True
    lo, hi = max(a0, b0), min(a1, b1)
    return bool(hi - lo >= 0.5 * min(a1 - a0, b1 - b0))


def _subset(layout: RegionLayout, ids: list[int]) -> RegionLayout:
    keep = set(ids)
    return RegionLayout([r for r in layout if r.id in keep], meta=layout.meta)


def _flat_iou(
    proposed: RegionLayout, truth: RegionLayout, resolution: float
) -> tuple[np.ndarray, list[int], list[int]]:
    """:func:`layout_iou` on one plane (heights ignored)."""
    boxes = [r.bounds for r in [*proposed, *truth]]
    lo = np.min([b[0] for b in boxes], axis=0) - resolution
    hi = np.max([b[1] for b in boxes], axis=0) + resolution
    shape = tuple((np.ceil((hi - lo) / resolution).astype(int) + 1)[::-1].tolist())
    t = _raster(truth, lo, shape, resolution).ravel()
    p = _raster(proposed, lo, shape, resolution).ravel()
    tid, pid = truth.ids, proposed.ids
    ti = {r: i for i, r in enumerate(tid)}
    pi = {r: i for i, r in enumerate(pid)}
    tt = np.array([ti.get(int(r), -1) for r in range(int(max(tid)) + 1)])[np.maximum(t, 0)]
    pp = np.array([pi.get(int(r), -1) for r in range(int(max(pid)) + 1)])[np.maximum(p, 0)]
    tt[t < 0], pp[p < 0] = -1, -1
    both = (tt >= 0) & (pp >= 0)
    inter = np.zeros((len(tid), len(pid)))
    np.add.at(inter, (tt[both], pp[both]), 1)
    t_area = np.bincount(tt[tt >= 0], minlength=len(tid)).astype(np.float64)
    p_area = np.bincount(pp[pp >= 0], minlength=len(pid)).astype(np.float64)
    union = t_area[:, None] + p_area[None, :] - inter
    iou = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
    return iou, tid, pid


def evaluate_layout(
    proposed: RegionLayout, truth: RegionLayout, resolution: float = 0.05, min_iou: float = 0.1
) -> dict[str, Any]:
    """Match each true room to at most one proposed room (Hungarian on IoU; a pair below
    ``min_iou`` is no match) and report IoU, counts and name accuracy.

    Returns a JSON-ready dict: ``rooms_true``, ``rooms_proposed``, ``matched``, ``extra``
    (proposed rooms matched to nothing), ``missed``, ``mean_iou`` and ``worst_iou`` (over the
    true rooms, a missed one counting 0), ``name_accuracy`` (matched rooms whose proposed label
    is the true one) and ``pairs`` (true id, proposed id, IoU, true label, proposed label).
    """
    if len(truth) == 0 or len(proposed) == 0:
        raise ValueError("both layouts need at least one region")
    iou, tid, pid = layout_iou(proposed, truth, resolution)
    rows, cols = linear_sum_assignment(-iou)
    pairs = []
    per_true = np.zeros(len(tid))
    for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
        if iou[r, c] < min_iou:
            continue
        per_true[r] = iou[r, c]
        pairs.append(
            {
                "true": tid[r],
                "proposed": pid[c],
                "iou": round(float(iou[r, c]), 4),
                "true_label": truth[tid[r]].label,
                "proposed_label": proposed[pid[c]].label,
            }
        )
    named = sum(p["true_label"] == p["proposed_label"] for p in pairs)
    return {
        "rooms_true": len(tid),
        "rooms_proposed": len(pid),
        "matched": len(pairs),
        "extra": len(pid) - len(pairs),
        "missed": len(tid) - len(pairs),
        "mean_iou": round(float(per_true.mean()), 4),
        "worst_iou": round(float(per_true.min()), 4),
        "name_accuracy": round(named / len(pairs), 4) if pairs else 0.0,
        "pairs": pairs,
    }


def relabel_truth(
    truth: RegionLayout, proposed: RegionLayout, pairs: list[dict[str, Any]]
) -> RegionLayout:
    """The true layout with each matched room renamed to its proposed room's label
    (``pairs`` from :func:`evaluate_layout`); unmatched rooms keep their names.

    Everything measured against it is "after the matching": a room whose shape was found but
    whose name is wrong still counts as found, so the figures measure the rooms (and the field
    and map built on them) apart from the naming, which ``name_accuracy`` measures."""
    import dataclasses

    names = {int(p["true"]): proposed[int(p["proposed"])].label for p in pairs}
    return RegionLayout(
        [dataclasses.replace(r, label=names.get(r.id, r.label)) for r in truth], meta=truth.meta
    )
