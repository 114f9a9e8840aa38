"""Evaluate a trained scene against its scan's ground truth and print the paper-style tables."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from topofield.evaluation.free_space import evaluate_free_space, pool_free_space
from topofield.evaluation.metrics import (
    evaluate_image_queries,
    evaluate_regions,
    evaluate_text_queries,
    held_out_points,
    text_queries_from_ground_truth,
)
from topofield.evaluation.objects import box_recall, map_object_boxes
from topofield.evaluation.rooms import evaluate_layout, relabel_truth
from topofield.evaluation.topomap import MAP_METRICS, instance_visibility
from topofield.query.engine import SceneQuery
from topofield.query.free_space import RegionLocator
from topofield.scan.folder import ENTRANCES_FILE
from topofield.scan.occupancy import OccupancyGrid
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan

if TYPE_CHECKING:  # the scene and the map import the evaluation lazily; types only here
    from topofield.scene import Scene
    from topofield.topomap import Planner, TopoMap

__all__ = ["evaluate_built_scene", "evaluate_scene", "markdown_tables"]


EVAL_STEPS = ("layout", "regions", "text queries", "image queries", "topomap", "objects")
"""The steps of :func:`evaluate_scene`, in order (those the scan supports run)."""


def evaluate_scene(
    query: SceneQuery,
    scan: Scan,
    train_frames: list[int],
    test_frames: list[int],
    topomap: TopoMap | None = None,
    planner: Planner | None = None,
    text: bool = True,
    image: bool = True,
    proposed: RegionLayout | None = None,
    locator: RegionLocator | None = None,
    occupancy: OccupancyGrid | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """All metrics that the scan's ground truth supports (``progress(step)`` is called as each
    of :data:`EVAL_STEPS` begins).

    Region inference on held-out frames' points; text queries against the annotated objects;
    image queries with held-out views; the map against ``entrances.json`` / ``occupancy.png``
    when the scan has them (synthetic scans do); class-agnostic object recall of the map's
    object boxes (``objects``) when the scan has instance masks.

    With ``proposed`` (the layout the scene was built with, proposed from the scan's depth) and a
    drawn layout in ``scan``: the ``layout`` block (:func:`evaluate_layout`: rooms matched, IoU,
    names), and every other figure after the matching (:func:`relabel_truth`), so a room
    found with the wrong name counts as found.

    ``free_space`` (:func:`~topofield.evaluation.free_space.evaluate_free_space`): the scene's
    position -> region answer (``locator``; default: one over the layout trained with, the
    proposed one or the scan's, and ``occupancy``) in the rooms' free space at four heights,
    where the camera stood, on the held-out surface points, outside, and its calibration. A
    building's (its ground truth has storeys): its storeys' blocks pooled
    (:func:`~topofield.evaluation.free_space.pool_free_space`), each room measured above its
    own storey's floor.

    ``floors`` (a building's ground truth: :func:`~topofield.evaluation.floor_map.evaluate_storeys`):
    the map and the region answers per storey, floor and stairs vertices against the truth.
    """
    out: dict[str, Any] = {}
    step = progress or (lambda _: None)
    step(EVAL_STEPS[0])
    if locator is None:
        trained = proposed if proposed is not None else scan.regions
        locator = RegionLocator(query, trained, occupancy)
    relabeled: RegionLayout | None = None
    if proposed is not None and scan.regions is not None:
        lay = evaluate_layout(proposed, scan.regions)
        out["layout"] = lay
        relabeled = relabel_truth(scan.regions, proposed, lay["pairs"])
        scan = dataclasses.replace(scan, regions=relabeled)
    if scan.regions is not None and test_frames:
        step(EVAL_STEPS[1])
        pts, rid, _ = held_out_points(scan, test_frames)
        out.update(evaluate_regions(query, scan.regions, pts, rid))
        out["free_space"] = evaluate_free_space(
            locator, scan.regions, scan.camera_centers, (pts, rid)
        )
    if (
        text
        and scan.regions is not None
        and len(scan.instance_table)
        and query.index.has_head("semantic")
    ):
        step(EVAL_STEPS[2])
        tq = text_queries_from_ground_truth(scan)
        out.update(evaluate_text_queries(query, scan, tq, train_frames + test_frames))
    if image and test_frames and query.image_encoder is not None:
        step(EVAL_STEPS[3])
        out.update(evaluate_image_queries(query, scan, test_frames))
    if (
        topomap is not None
        and scan.source is not None
        and (Path(scan.source) / ENTRANCES_FILE).is_file()
    ):
        from topofield.evaluation.topomap import evaluate_topomap
        from topofield.scan.ground_truth import GroundTruth

        step(EVAL_STEPS[4])
        gt = GroundTruth.load(scan.source)
        if relabeled is not None:
            gt = dataclasses.replace(gt, regions=relabeled)
        tm = evaluate_topomap(topomap, gt, planner, scan=scan)
        out["topomap"] = {k: v for k, v in tm.items() if k not in ("failures",)}
        out["topomap_failures"] = tm.get("failures", [])[:20]
        if gt.building is not None and len(gt.building.floors) > 1:
            from topofield.evaluation.floor_map import evaluate_storeys

            held = (pts, rid) if scan.regions is not None and test_frames else None
            out["floors"] = evaluate_storeys(query, locator, scan, gt, topomap, held)
            per = [out["floors"]["per_floor"][f.index] for f in gt.building.floors]
            if "free_space" in out:  # the building's figure: its storeys' pooled
                out["free_space"] = pool_free_space(
                    [p["free_space"] for p in per],
                    [int(p.get("points", 0)) for p in per] if held is not None else None,
                )
    if topomap is not None and len(scan.instance_table) and _has_masks(scan):
        step(EVAL_STEPS[5])
        visibility = instance_visibility(scan, 50, train_frames or None)
        rec = box_recall(map_object_boxes(topomap), scan.instance_table, visibility)
        out["objects"] = {k: rec[k] for k in ("recall", "objects", "found", "boxes", "mean_iou")}
    return out


def _has_masks(scan: Scan) -> bool:
    """Whether the scan's frames carry instance masks (its first frame does)."""
    return len(scan) > 0 and next(iter(scan.frames([0]))).instances is not None


def evaluate_built_scene(
    scene: Scene, truth: Scan | None = None, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """:func:`evaluate_scene` of a loaded :class:`~topofield.scene.Scene` against ``truth``
    (default: the scan it was built from, reopened from the manifest's source). ``truth`` is
    the scan with its answers when the scene was built from a copy without them
    (:func:`topofield.scan.withhold.withhold_answers`); its frames must be the scene's."""
    from topofield.errors import InputError
    from topofield.scan.formats import open_scan
    from topofield.store.scene_bundle import read_regions

    m = scene.manifest
    if truth is None:
        if m.scan.source is None:
            raise InputError(f"scene {scene.scene_id} does not record where its scan is")
        truth = open_scan(m.scan.source, format=m.scan.format)
    if len(truth) != m.scan.frames:
        raise InputError(
            f"the ground-truth scan has {len(truth)} frames but scene {scene.scene_id} was "
            f"built from {m.scan.frames}: evaluate against the scan it was built from"
        )
    regions = read_regions(scene.bundle)
    proposed = regions if regions is not None and regions.meta.get("proposed") else None
    if truth.regions is None and regions is not None and proposed is None:
        # built with a layout of its own (`--regions FILE`, an edited one): measured by it
        truth = dataclasses.replace(truth, regions=regions)
    planner = scene.planner() if scene.topomap is not None else None
    ev = evaluate_scene(
        scene.query,
        truth,
        m.scan.train_frames,
        m.scan.test_frames,
        scene.topomap,
        planner,
        proposed=proposed,
        locator=scene.region_locator(),
        progress=progress,
    )
    ev.pop("text_results", None)
    return ev


def _fmt(v: object, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def free_space_tables(results: list[dict[str, Any]], cols: list[str]) -> list[str]:
    """The free-space block's tables: accuracy of the scene's answer (the field's alone in
    brackets) per height, at the camera poses, on surfaces; outside; calibration."""
    fs = [r.get("free_space", {}) for r in results]
    lines = ["", "### Region where robots are: the scene's answer (the field alone)", ""]
    lines.append("| points | " + " | ".join(cols) + " |")
    lines.append("|---|" + "---|" * len(cols))

    def cell(x: dict[str, Any] | None) -> str:
        if not x:
            return "-"
        return f"{_fmt(x.get('answer'))} ({_fmt(x.get('field'))}), {x.get('points', 0)} pts"

    from topofield.evaluation.free_space import HEIGHTS

    for h in HEIGHTS:
        key = f"{h:g}"
        lines.append(
            f"| free space {key} m | "
            + " | ".join(cell(f.get("heights", {}).get(key)) for f in fs)
            + " |"
        )
    lines.append("| camera poses (floor) | " + " | ".join(cell(f.get("poses")) for f in fs) + " |")
    lines.append(
        "| surfaces (held-out) | "
        + " | ".join(
            f"{_fmt(f.get('surface_answer'))} ({_fmt(r.get('region_accuracy'))})" if f else "-"
            for f, r in zip(fs, results, strict=True)
        )
        + " |"
    )
    lines.append(
        "| outside: answered none | "
        + " | ".join(
            f"{_fmt(f['outside']['none'])} of {f['outside']['points']}" if f else "-" for f in fs
        )
        + " |"
    )
    bands = [row["band"] for f in fs for row in f.get("calibration", [])]
    if bands:
        lines += [
            "",
            "### Calibration: accuracy (points) per confidence band, the answer / the field alone",
            "",
        ]
        lines.append("| confidence | " + " | ".join(cols) + " |")
        lines.append("|---|" + "---|" * len(cols))

        def band_cell(rows: list[dict[str, Any]], band: str) -> str:
            row = next((x for x in rows if x["band"] == band), None)
            return f"{_fmt(row['accuracy'])} ({row['points']})" if row and row["points"] else "-"

        for band in dict.fromkeys(bands):
            cells = [
                band_cell(f.get("calibration", []), band)
                + " / "
                + band_cell(f.get("calibration_field", []), band)
                for f in fs
            ]
            lines.append(f"| {band} | " + " | ".join(cells) + " |")
    return lines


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
    if any("free_space" in r for r in results):
        lines += free_space_tables(results, cols)
    if any("layout" in r for r in results):
        lines += ["", "### Rooms proposed from the depth, against the drawn layout", ""]
        lines.append("| metric | " + " | ".join(cols) + " |")
        lines.append("|---|" + "---|" * len(cols))
        lay = [r.get("layout", {}) for r in results]
        lines.append(
            "| rooms matched / drawn | "
            + " | ".join(f"{x['matched']}/{x['rooms_true']}" if x else "-" for x in lay)
            + " |"
        )
        for name, key in (
            ("extra rooms", "extra"),
            ("room IoU mean", "mean_iou"),
            ("room IoU worst", "worst_iou"),
            ("names right (matched rooms)", "name_accuracy"),
        ):
            lines.append(f"| {name} | " + " | ".join(_fmt(x.get(key)) for x in lay) + " |")
        lines.append("")
        lines.append(
            "Region accuracy, text queries and the map above and below are measured after the "
            "matching: a room found with a wrong name counts as found."
        )
    if any("objects" in r for r in results):
        lines += ["", "### Objects, class-agnostic (3D box IoU >= 0.25, seen in >= 3 frames)", ""]
        lines.append("| metric | " + " | ".join(cols) + " |")
        lines.append("|---|" + "---|" * len(cols))
        obj = [r.get("objects", {}) for r in results]
        lines.append("| recall | " + " | ".join(_fmt(x.get("recall")) for x in obj) + " |")
        lines.append(
            "| found / objects (boxes) | "
            + " | ".join(f"{x['found']}/{x['objects']} ({x['boxes']})" if x else "-" for x in obj)
            + " |"
        )
        lines.append("| mean IoU | " + " | ".join(_fmt(x.get("mean_iou")) for x in obj) + " |")
    if any("topomap" in r for r in results):
        lines += ["", "### Topometric map against ground truth", ""]
        lines.append("| metric | " + " | ".join(cols) + " |")
        lines.append("|---|" + "---|" * len(cols))
        keys = [MAP_METRICS[0], "region_iou_min", *MAP_METRICS[1:]]
        for k in keys:
            lines.append(
                f"| {k} | " + " | ".join(_fmt(r.get("topomap", {}).get(k)) for r in results) + " |"
            )
    return "\n".join(lines)
