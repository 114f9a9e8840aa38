"""Evaluate a trained scene against its scan's ground truth and print the paper-style tables."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from topofield.evaluation.metrics import (
    evaluate_image_queries,
    evaluate_regions,
    evaluate_text_queries,
    held_out_points,
    text_queries_from_ground_truth,
)
from topofield.query.engine import SceneQuery
from topofield.scan.scan import Scan

__all__ = ["evaluate_scene", "markdown_tables"]


def evaluate_scene(
    query: SceneQuery,
    scan: Scan,
    train_frames: list[int],
    test_frames: list[int],
    topomap: Any | None = None,
    planner: Any | None = None,
    text: bool = True,
    image: bool = True,
) -> dict[str, Any]:
    """All metrics that the scan's ground truth supports.

    Region inference on held-out frames' points; text queries against the annotated objects;
    image queries with held-out views; the map against ``entrances.json`` / ``occupancy.png``
    when the scan has them (synthetic scans do).
    """
    out: dict[str, Any] = {}
    if scan.regions is not None and test_frames:
        pts, rid, _ = held_out_points(scan, test_frames)
        out.update(evaluate_regions(query, scan.regions, pts, rid))
    if (
        text
        and scan.regions is not None
        and len(scan.instance_table)
        and query.index.has_head("semantic")
    ):
        tq = text_queries_from_ground_truth(scan)
        out.update(evaluate_text_queries(query, scan, tq, train_frames + test_frames))
    if image and test_frames and query.image_encoder is not None:
        out.update(evaluate_image_queries(query, scan, test_frames))
    if (
        topomap is not None
        and scan.source is not None
        and (Path(scan.source) / "entrances.json").is_file()
    ):
        from topofield.evaluation.topomap import evaluate_topomap
        from topofield.scan.ground_truth import GroundTruth

        gt = GroundTruth.load(scan.source)
        tm = evaluate_topomap(topomap, gt, planner, scan=scan)
        out["topomap"] = {k: v for k, v in tm.items() if k not in ("failures",)}
        out["topomap_failures"] = tm.get("failures", [])[:20]
    return out


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def markdown_tables(results: list[dict[str, Any]]) -> str:
    """Side-by-side tables (one column per scene / mode), like the paper's."""
    cols = [f"{r.get('scene_id', '?')} ({r.get('mode', '?')})" for r in results]
    lines = ["### Position attribute inference, text and image queries", ""]
    lines.append("| metric | " + " | ".join(cols) + " |")
    lines.append("|---|" + "---|" * len(cols))
    rows = [
        ("region accuracy (held-out points)", "region_accuracy"),
        ("text-query accuracy (centre in right region)", "text_accuracy"),
        ("text-query distance (m)", "text_distance_m"),
        ("image-query weighted distance (m)", "image_distance_m"),
        ("image-query view-region accuracy", "image_region_accuracy"),
        ("text queries", "text_queries"),
        ("image queries", "image_queries"),
        ("build seconds", "build_seconds"),
    ]
    for name, key in rows:
        lines.append(f"| {name} | " + " | ".join(_fmt(r.get(key)) for r in results) + " |")
    regions = sorted({k for r in results for k in r.get("per_region", {})})
    if regions:
        lines += ["", "### Per region (held-out points): accuracy / precision / F1", ""]
        lines.append("| region | " + " | ".join(cols) + " |")
        lines.append("|---|" + "---|" * len(cols))
        for reg in regions:
            cells = []
            for r in results:
                p = r.get("per_region", {}).get(reg)
                cells.append(
                    f"{p['accuracy']:.3f} / {p['precision']:.3f} / {p['f1']:.3f}" if p else "-"
                )
            lines.append(f"| {reg} | " + " | ".join(cells) + " |")
    if any("topomap" in r for r in results):
        lines += ["", "### Topometric map against ground truth", ""]
        lines.append("| metric | " + " | ".join(cols) + " |")
        lines.append("|---|" + "---|" * len(cols))
        keys = [
            "region_iou_mean",
            "region_iou_min",
            "entrance_recall",
            "entrance_precision",
            "object_recall",
            "object_region_edge_accuracy",
            "plan_success_rate",
            "plan_length_ratio",
        ]
        for k in keys:
            lines.append(
                f"| {k} | " + " | ".join(_fmt(r.get("topomap", {}).get(k)) for r in results) + " |"
            )
    return "\n".join(lines)
