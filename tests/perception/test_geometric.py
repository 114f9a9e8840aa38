"""The weight-free geometric detector on a synthetic apartment: structure out, objects in,
stable ids, and a map with object vertices and object-region edges from it."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from topofield.errors import InputError
from topofield.perception import Detector, get_detector
from topofield.perception.geometric import (
    UNLABELLED,
    GeometricDetector,
    _Analysis,
    _fit_normal,
)
from topofield.scan.scan import Scan


@pytest.fixture(scope="module")
def detector(small_scan: Scan) -> GeometricDetector:
    det = get_detector("geometric", min_score=0.6)
    assert isinstance(det, GeometricDetector) and isinstance(det, Detector)
    det.prepare(small_scan)
    return det


@pytest.fixture(scope="module")
def passes(small_scan: Scan, detector: GeometricDetector) -> list[list]:
    """Two passes over every other frame: the second must repeat the first."""
    frames = list(range(0, len(small_scan), 2))
    return [[detector.detect(small_scan[i]) for i in frames] for _ in range(2)]


def test_registries_from_the_scan(detector: GeometricDetector) -> None:
    assert detector.floor_z is not None and abs(detector.floor_z) < 0.03  # floor at z = 0
    assert detector.walls >= 4  # four rooms


def test_detections_are_objects_not_structure(small_scan: Scan, passes: list[list]) -> None:
    """Pixels of detections lie on ground-truth objects (not walls or floor), and most
    object pixels are found."""
    on_object = total = found = visible = 0
    for k, dets in enumerate(passes[0]):
        inst = small_scan[2 * k].instances
        assert inst is not None
        union = np.zeros(inst.shape, bool)
        for d in dets:
            assert d.label == UNLABELLED and d.score == 0.7 and d.instance_id is not None
            union |= d.mask
        on_object += int((inst[union] > 0).sum())
        total += int(union.sum())
        ids, counts = np.unique(inst, return_counts=True)
        big = np.isin(inst, ids[(ids > 0) & (counts >= 100)])
        found += int((big & union).sum())
        visible += int(big.sum())
    assert total > 0
    # measured 0.66 at 128 x 96: close-up wall corners the registry has not seen whole remain
    assert on_object / total >= 0.6, on_object / total
    assert found / visible >= 0.5, found / visible


def test_ids_are_stable(small_scan: Scan, passes: list[list]) -> None:
    first, second = passes
    for a, b in zip(first, second, strict=True):
        assert [d.instance_id for d in a] == [d.instance_id for d in b]
        for da, db in zip(a, b, strict=True):
            assert np.array_equal(da.mask, db.mask)
    # one id follows one ground-truth object from frame to frame
    majority: dict[int, Counter] = {}
    for k, dets in enumerate(first):
        inst = small_scan[2 * k].instances
        for d in dets:
            ids, counts = np.unique(inst[d.mask], return_counts=True)
            majority.setdefault(d.instance_id, Counter())[int(ids[np.argmax(counts)])] += 1
    seen_often = {i: c for i, c in majority.items() if sum(c.values()) >= 3}
    assert len(seen_often) >= 3
    purity = sum(c.most_common(1)[0][1] for c in seen_often.values()) / sum(
        sum(c.values()) for c in seen_often.values()
    )
    assert purity >= 0.8, purity


def test_map_gets_object_vertices_and_edges(small_scan: Scan, sbert) -> None:
    from topofield.evaluation.topomap import LayoutOracle
    from topofield.pipeline import occupancy_from_scan
    from topofield.topomap.mapping import build_topomap

    frames = list(range(0, len(small_scan), 2))
    det = get_detector("geometric", min_score=0.6)
    det.prepare(small_scan, frames)  # type: ignore[attr-defined]
    occupancy = occupancy_from_scan(small_scan, frames)
    topomap = build_topomap(
        small_scan,
        LayoutOracle(small_scan.regions),
        occupancy,
        sbert,
        detector=det,
        frame_indices=frames,
    )
    objects = topomap.objects()
    assert len(objects) >= 3 and {o.class_name for o in objects} == {UNLABELLED}
    in_region = topomap.edges_of_type("object_region")
    assert len(in_region) >= len(objects) // 2, (len(in_region), len(objects))


def test_bad_options() -> None:
    with pytest.raises(InputError, match="unknown option"):
        get_detector("geometric", stide=2)
    with pytest.raises(InputError, match="stride"):
        get_detector("geometric", stride=0)


def test_labels_from_an_image_encoder_with_text(small_scan: Scan, tiny_clip_dir: Path) -> None:
    """With CLIP (here a tiny random one) the pieces are named from the vocabulary (votes
    summed per track); the pool builds it so, as a build gets it."""
    from topofield.perception.pool import EncoderPool
    from topofield.targets.config import TargetConfig

    vocab = ["chair", "table", "bed"]
    cfg = TargetConfig(
        detector="geometric",
        image_encoder="clip",
        image_encoder_options={"model": str(tiny_clip_dir)},
        min_score=0.6,
    )
    pool = EncoderPool()
    det = pool.detector("geometric", {}, 0.6, labeler=pool.image("clip", cfg.image_encoder_options))
    assert isinstance(det, GeometricDetector) and det.name.startswith("geometric+clip:")
    assert len(det.vocabulary) > 100  # the default vocabulary
    named = GeometricDetector(labeler=det.labeler, vocabulary=vocab)
    named.prepare(small_scan)
    labels: dict[int, set[str]] = {}
    for i in range(0, 12, 2):
        for d in named.detect(small_scan[i]):
            assert d.label in vocab
            labels.setdefault(d.instance_id, set()).add(d.label)  # type: ignore[arg-type]
    assert labels
    # a fresh detector per call: the pool does not share one scan's registries
    assert pool.detector("geometric", {}, 0.6) is not pool.detector("geometric", {}, 0.6)


def _plane_analysis(width: float, top: float) -> _Analysis:
    """A vertical sheet at x = 2 (facing -x, the camera at the origin), ``width`` along y and from
    the floor to ``top``, on a 4 cm grid."""
    ys, zs = np.meshgrid(np.arange(0.0, width + 1e-9, 0.04), np.arange(0.0, top + 1e-9, 0.04))
    pts = np.stack([np.full(ys.shape, 2.0), ys, zs], axis=-1)  # (h, w, 3)
    normals = np.zeros_like(pts)
    normals[..., 0] = -1.0
    depth = np.full(ys.shape, 2.0)
    return _Analysis(1, pts, np.ones(ys.shape, bool), normals, depth, 300.0)


@pytest.mark.parametrize(
    ("width", "top", "wall"),
    [
        (2.0, 1.7, True),  # wide enough
        (0.6, 2.4, True),  # narrow, but as tall as no furniture (a short wall by a door)
        (0.6, 2.0, False),  # a wardrobe's side
        (0.15, 2.4, False),  # narrower than any wall piece
    ],
)
def test_tall_narrow_planes_are_walls(width: float, top: float, wall: bool) -> None:
    det = GeometricDetector()
    det._floor = 0.0
    a = _plane_analysis(width, top)
    assert det._learn_walls(a, np.zeros(3), np.zeros(a.valid.shape, bool)) is wall


def test_a_wall_end_is_structure() -> None:
    """Points inside a registered wall's slab (its end at a door: the jamb) are wall; points
    beyond it (the next room seen through the door) and in front of it are not."""
    det = GeometricDetector()
    det._floor = 0.0
    det._learn_walls(_plane_analysis(2.0, 2.4), np.zeros(3), np.zeros((61, 51), bool))
    assert det.walls == 1
    x = np.array([[2.0, 2.06, 2.4, 1.7]])  # on the face, in the slab, beyond, in front
    pts = np.stack([x, np.full(x.shape, 1.0), np.full(x.shape, 1.0)], axis=-1)
    a = _Analysis(1, pts, np.ones(x.shape, bool), np.zeros_like(pts), np.ones(x.shape), 300.0)
    assert det._structure(a).tolist() == [[True, True, False, False]]


def test_wall_normal_from_its_points_not_its_pixels() -> None:
    """A 4 m wall whose per-pixel normals lean by 2 degrees still gets its own plane: the far
    end stays within a centimetre of it (the 2 cm wall band), facing the camera's way."""
    rng = np.random.default_rng(0)
    xy = np.stack([rng.uniform(0.0, 4.0, 500), 3.0 + rng.normal(0.0, 0.003, 500)], axis=1)
    lean = np.radians(2.0)
    guess = np.array([np.sin(lean), -np.cos(lean)])  # towards the camera at y < 3
    normal = _fit_normal(xy, guess)
    assert normal @ np.array([0.0, -1.0]) > np.cos(np.radians(0.1))
    offset = np.median(xy @ normal)
    assert np.abs(np.array([4.0, 3.0]) @ normal - offset) < 0.01
    # points that do not define a line keep the guess
    blob = rng.normal(0.0, 0.1, (100, 2))
    assert np.array_equal(_fit_normal(blob, guess), guess)
