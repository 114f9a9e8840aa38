"""The paper's metrics on a scan whose answers are known: a "field" that returns the ground
truth (through the same query code a trained field uses) must score perfectly, and one that
swaps two regions must score exactly as badly as the swap implies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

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


def _oracle_query(scan: Scan, swap: tuple[str, str] | None = None) -> SceneQuery:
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
        return {"region": reg_emb[li], "semantic": sem}

    vocab = Vocabulary.build(
        labels, scan.instance_table.labels, text, text, None, ["region", "semantic"]
    )
    pts, _, _ = held_out_points(scan, range(len(scan)), stride=4)
    index = QueryIndex.build(embed, pts, region_fn=lambda f: region_scores(f, vocab).index)
    return SceneQuery(embed, index, vocab, text, get_image_encoder("appearance"))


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
