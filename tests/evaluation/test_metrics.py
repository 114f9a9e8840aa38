"""The paper's metrics on a scan whose answers are known: a "field" that returns the ground
truth (through the same query code a trained field uses) must score perfectly, and one that
swaps two regions must score exactly as badly as the swap implies."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial import cKDTree

from topofield.evaluation.metrics import (
    evaluate_image_queries,
    evaluate_regions,
    evaluate_text_queries,
    held_out_points,
    text_queries_from_ground_truth,
)
from topofield.evaluation.report import markdown_tables
from topofield.perception import get_image_encoder, get_text_encoder
from topofield.query import QueryIndex, SceneQuery, Vocabulary
from topofield.query.inference import region_scores
from topofield.scan.formats import read_native
from topofield.scan.scan import Scan


def _oracle_query(
    scan: Scan,
    swap: tuple[str, str] | None = None,
    visual: Callable[[np.ndarray], np.ndarray] | None = None,
    image_encoder: Any = None,
) -> SceneQuery:
    text = get_text_encoder("sbert")
    labels = scan.regions.labels
    boxes = [
        (i.label, np.array(i.bbox_min) - 0.02, np.array(i.bbox_max) + 0.02, i.region_id)
        for i in scan.instance_table
    ]
    reg_emb = text.encode_texts(labels)
    swapped = list(labels)
    if swap:
        a, b = labels.index(swap[0]), labels.index(swap[1])
        swapped[a], swapped[b] = swapped[b], swapped[a]

    def embed(points: np.ndarray) -> dict[str, np.ndarray]:
        rid = scan.regions.region_of(points)
        li = np.array([swapped.index(scan.regions[int(r)].label) if r >= 0 else 0 for r in rid])
        sem = reg_emb[li].copy()
        for label, lo, hi, r in boxes:
            inside = np.all((points >= lo) & (points <= hi), axis=1)
            if inside.any():
                sem[inside] = text.encode_texts([f"{label} in the {scan.regions[r].label}"])[0]
        out = {"region": reg_emb[li], "semantic": sem}
        if visual is not None:
            out["visual"] = visual(points)
        return out

    vocab = Vocabulary.build(
        labels, scan.instance_table.labels, text, text, None, ["region", "semantic"]
    )
    pts, _, _ = held_out_points(scan, range(len(scan)), stride=4)
    index = QueryIndex.build(embed, pts, region_fn=lambda f: region_scores(f, vocab).index)
    return SceneQuery(embed, index, vocab, text, image_encoder or get_image_encoder("appearance"))


VIEWS = [0, 5, 10, 15]
"""Views of the tiny scan the image oracle knows."""
NEAR = 0.05
"""Metres: an index point belongs to the view whose back-projected point is nearest, if that
close; farther points belong to no view."""


class _ViewEncoder:
    """An image "encoder" that recognises the oracle's views: the one-hot of the view shown
    (moved on by ``shift`` views: a wrong field), zeros for any other image."""

    def __init__(self, scan: Scan, shift: int = 0) -> None:
        self.images = [scan[f].rgb for f in VIEWS]
        self.shift = shift
        self.dim = len(VIEWS)
        self.name = "views"

    def encode_images(self, images: list[np.ndarray]) -> np.ndarray:
        out = np.zeros((len(images), self.dim), np.float32)
        for i, img in enumerate(images):
            for k, known in enumerate(self.images):
                if img.shape == known.shape and np.array_equal(img, known):
                    out[i, (k + self.shift) % self.dim] = 1.0
        return out


def _image_oracle(scan: Scan, shift: int = 0) -> SceneQuery:
    """A field whose visual feature at a point is the one-hot of the view that saw it."""
    per_view = [held_out_points(scan, [f], stride=4)[0] for f in VIEWS]
    owner = np.concatenate([np.full(len(p), k) for k, p in enumerate(per_view)])
    tree = cKDTree(np.concatenate(per_view))

    def visual(points: np.ndarray) -> np.ndarray:
        d, j = tree.query(points)
        out = np.zeros((len(points), len(VIEWS)), np.float32)
        near = d <= NEAR
        out[np.flatnonzero(near), owner[j[near]]] = 1.0
        return out

    return _oracle_query(scan, visual=visual, image_encoder=_ViewEncoder(scan, shift))


def test_region_metrics_perfect_and_swapped(tiny_scan_dir: Path) -> None:
    scan = read_native(tiny_scan_dir)
    pts, rid, _ = held_out_points(scan, [1, 5, 9], stride=4)
    perfect = evaluate_regions(_oracle_query(scan), scan.regions, pts, rid)
    assert perfect["region_accuracy"] == pytest.approx(1.0)
    assert all(v["f1"] == pytest.approx(1.0) for v in perfect["per_region"].values())
    a, b = scan.regions.labels[:2]
    bad = evaluate_regions(_oracle_query(scan, (a, b)), scan.regions, pts, rid)
    gt = np.array([scan.regions[int(r)].label for r in rid])
    expect = 1.0 - np.mean((gt == a) | (gt == b))
    assert bad["region_accuracy"] == pytest.approx(expect, abs=1e-6)
    assert bad["per_region"][a]["accuracy"] == 0.0 and bad["per_region"][a]["precision"] == 0.0


def test_text_query_metrics(tiny_scan_dir: Path) -> None:
    scan = read_native(tiny_scan_dir)
    queries = text_queries_from_ground_truth(scan)
    assert queries and all(" in the " in q.text for q in queries)
    # classes present in two or more regions come first
    per_class: dict[str, set[str]] = {}
    for q in queries:
        per_class.setdefault(q.label, set()).add(q.region_label)
    multi = [len(per_class[q.label]) > 1 for q in queries]
    assert multi == sorted(multi, reverse=True)
    res = evaluate_text_queries(_oracle_query(scan), scan, queries)
    assert res["text_accuracy"] == pytest.approx(1.0)
    assert res["text_distance_m"] < 0.1
    assert res["text_queries"] + len(res["text_queries_unseen"]) == len(queries)
    assert res["text_queries"] >= len(queries) // 2


def test_image_query_metric_and_tables(tiny_scan_dir: Path) -> None:
    scan = read_native(tiny_scan_dir)
    q = _oracle_query(scan)
    # no visual head in this oracle: image queries are refused clearly
    with pytest.raises(Exception, match="visual head"):
        evaluate_image_queries(q, scan, [1, 3])
    # a field that knows which view saw each point: every point it finds for a view lies within
    # NEAR of that view's own points (the weighted mean too); a field that mixes the views up
    # finds another view's points, farther away
    right = evaluate_image_queries(_image_oracle(scan), scan, VIEWS)
    assert right["image_queries"] == len(VIEWS)
    assert right["image_distance_m"] <= NEAR + 1e-6, right
    wrong = evaluate_image_queries(_image_oracle(scan, shift=1), scan, VIEWS)
    assert wrong["image_queries"] == len(VIEWS)
    assert wrong["image_distance_m"] > 2 * NEAR, wrong
    # the view's region is right where most of what the view shows lies in its camera's room
    # (brute force over the view's own points); the mixed-up field names the other view's room
    expect = []
    for f in VIEWS:
        _, rid, _ = held_out_points(scan, [f], stride=4)
        cam = int(scan.regions.region_of(scan[f].camera_center[None, :])[0])
        if cam >= 0:
            shown = int(np.bincount(rid).argmax())
            expect.append(scan.regions[shown].label == scan.regions[cam].label)
    assert expect
    assert right["image_region_accuracy"] == pytest.approx(float(np.mean(expect)))
    assert wrong["image_region_accuracy"] < right["image_region_accuracy"]
    table = markdown_tables(
        [
            {
                "scene_id": "a",
                "mode": "topofield",
                "region_accuracy": 0.99,
                "per_region": {"kitchen": {"accuracy": 1.0, "precision": 0.9, "f1": 0.95}},
            }
        ]
    )
    assert "| region accuracy (held-out points) | 0.990 |" in table and "kitchen" in table
