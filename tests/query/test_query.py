"""Queries on a tiny scene with a known answer.

The "field" here is an exact function of position (the same code path as a trained field, via
the embed callable): two rooms, a sink in each, a bed in one. Its outputs are the real sentence
encoder's embeddings of what is at each point, so every query has one right answer.
"""

from __future__ import annotations

import numpy as np
import pytest

from topofield.errors import InputError
from topofield.perception import get_image_encoder, get_text_encoder
from topofield.query import IndexConfig, QueryIndex, SceneQuery, Vocabulary
from topofield.query.inference import region_scores

ROOMS = {"kitchen": (0.0, 4.0), "bathroom": (4.0, 8.0)}  # x ranges, y in [0, 3]
OBJECTS = [  # (label, region, box lo, box hi)
    ("sink", "kitchen", (1.0, 0.2, 0.8), (1.6, 0.6, 1.0)),
    ("sink", "bathroom", (6.0, 2.4, 0.8), (6.5, 2.8, 1.0)),
    ("bed", "bathroom", (5.0, 0.5, 0.0), (6.5, 1.5, 0.5)),
]


@pytest.fixture(scope="module")
def scene() -> SceneQuery:
    text = get_text_encoder("sbert")
    image = get_image_encoder("appearance")
    regions = list(ROOMS)
    objects = sorted({o[0] for o in OBJECTS})
    region_emb = text.encode_texts(regions)
    obj_emb = {(o, r): text.encode_texts([f"{o} in the {r}"])[0] for o, r, _, _ in OBJECTS}
    rng = np.random.default_rng(0)
    views = {
        r: image.encode_images([rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)])[0]
        for r in regions
    }

    def what(points: np.ndarray) -> tuple[np.ndarray, list[tuple[str, str] | None]]:
        room = (points[:, 0] >= 4.0).astype(int)
        objs: list[tuple[str, str] | None] = [None] * len(points)
        for label, region, lo, hi in OBJECTS:
            inside = np.all((points >= lo) & (points <= hi), axis=1)
            for i in np.flatnonzero(inside):
                objs[i] = (label, region)
        return room, objs

    def embed(points: np.ndarray) -> dict[str, np.ndarray]:
        room, objs = what(points)
        sem = np.stack(
            [
                obj_emb[o] if o is not None else region_emb[r]
                for r, o in zip(room, objs, strict=True)
            ]
        )
        vis = np.stack([views[regions[r]] for r in room])
        return {"region": region_emb[room], "semantic": sem, "visual": vis}

    # indexed points: a grid over both rooms (floor + object volumes)
    g = np.stack(
        np.meshgrid(np.arange(0.05, 8, 0.1), np.arange(0.05, 3, 0.1), [0.0, 0.9]), -1
    ).reshape(-1, 3)
    extra = [np.random.default_rng(1).uniform(lo, hi, size=(200, 3)) for _, _, lo, hi in OBJECTS]
    pts = np.concatenate([g, *extra]).astype(np.float32)
    vocab = Vocabulary.build(regions, objects, text, text, None, ["region", "semantic", "visual"])
    index = QueryIndex.build(
        embed, pts, IndexConfig(voxel_size=0.05), region_fn=lambda f: region_scores(f, vocab).index
    )
    q = SceneQuery(embed, index, vocab, text, image)
    q.views = views  # type: ignore[attr-defined]
    return q


def test_region_inference(scene: SceneQuery) -> None:
    pts = np.array([[1.0, 1.0, 1.0], [7.5, 2.0, 0.3], [3.9, 0.1, 2.0], [6.2, 2.6, 0.9]])
    pred = scene.regions(pts)
    assert pred.label == ["kitchen", "bathroom", "kitchen", "bathroom"]
    np.testing.assert_allclose(pred.probabilities.sum(axis=1), 1.0, rtol=1e-5)
    assert pred.probabilities[0, 0] > 0.9
    # the fused weight changes which head decides, not the answer on exact outputs
    for w in (0.0, 1.0):
        scene.config.inference.region_weight = w
        assert scene.regions(pts).label == pred.label
    scene.config.inference.region_weight = 0.5


def test_object_inference(scene: SceneQuery) -> None:
    pts = np.array([[1.3, 0.4, 0.9], [6.2, 2.6, 0.9], [5.5, 1.0, 0.2], [2.0, 2.0, 0.0]])
    assert scene.objects(pts).label == ["sink", "sink", "bed", None]


@pytest.mark.parametrize(
    ("text", "lo", "hi"), [(f"{o} in the {r}", lo, hi) for o, r, lo, hi in OBJECTS]
)
def test_text_localization_finds_the_object_in_the_named_region(
    scene: SceneQuery, text: str, lo: tuple, hi: tuple
) -> None:
    loc = scene.localize_text(text, with_heatmap=True)
    best = loc.best
    assert best is not None
    assert np.all(best.center >= np.array(lo) - 0.05) and np.all(
        best.center <= np.array(hi) + 0.05
    ), (text, best.center)
    assert best.region == text.split(" in the ")[1]
    assert loc.scores[0] >= loc.scores[-1]
    # heatmap: brightest cell over the object
    hm = loc.heatmap
    assert hm is not None and np.nanmax(hm.values) == pytest.approx(1.0)
    iy, ix = np.unravel_index(np.nanargmax(hm.values), hm.values.shape)
    cx = hm.origin[0] + (ix + 0.5) * hm.resolution
    cy = hm.origin[1] + (iy + 0.5) * hm.resolution
    assert lo[0] - 0.15 <= cx <= hi[0] + 0.15 and lo[1] - 0.15 <= cy <= hi[1] + 0.15
    assert len(hm.to_dict()["values"]) == hm.values.shape[0]
    assert hm.to_png_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_image_localization_finds_the_room(scene: SceneQuery) -> None:
    rng = np.random.default_rng(0)
    # the exact image the "bathroom" view embedding came from is the second draw
    _kitchen = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    bathroom = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    loc = scene.localize_image(bathroom)
    assert loc.view_region == "bathroom"
    assert np.all(loc.points[:, 0] >= 4.0)


def test_deterministic(scene: SceneQuery) -> None:
    a = scene.localize_text("sink in the kitchen")
    b = scene.localize_text("sink in the kitchen")
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.scores, b.scores)


@pytest.mark.parametrize(
    ("points", "match"),
    [
        ([[0.0, 0.0]], r"shape \(N, 3\)"),
        ([[0.0, float("nan"), 1.0]], "finite"),
        ([[0.0, float("inf"), 1.0]], "finite"),
        ([], "empty|shape"),
        ([["a", "b", "c"]], "numbers"),
    ],
)
def test_bad_points(scene: SceneQuery, points: list, match: str) -> None:
    with pytest.raises(InputError, match=match):
        scene.regions(points)


def test_bad_text_and_image(scene: SceneQuery) -> None:
    with pytest.raises(InputError, match="empty"):
        scene.localize_text("   ")
    with pytest.raises(InputError, match="top_k"):
        scene.localize_text("sink", top_k=0)
    with pytest.raises(InputError, match=r"images\[0\] must be \(H, W, 3\) RGB"):
        scene.localize_image(np.zeros((10, 10), np.uint8))
    with pytest.raises(InputError, match=r"images\[0\] must be uint8"):
        scene.localize_image(np.zeros((10, 10, 3), np.float32))


def test_too_many_points(scene: SceneQuery) -> None:
    scene.config.max_points = 10
    try:
        with pytest.raises(InputError, match="too many points"):
            scene.regions(np.zeros((11, 3)))
    finally:
        scene.config.max_points = 100_000


def test_index_io_round_trip(scene: SceneQuery, tmp_path) -> None:
    scene.index.save(tmp_path / "i.safetensors")
    again = QueryIndex.load(tmp_path / "i.safetensors")
    np.testing.assert_array_equal(again.points, scene.index.points)
    np.testing.assert_array_equal(again.region, scene.index.region)
    assert sorted(again.heads) == sorted(scene.index.heads)
    assert "region" not in again.heads  # the region head is precomputed, not stored
    sim_a = scene.index.similarity("semantic", scene.text_encoder.encode_texts(["bed"])[0])
    sim_b = again.similarity("semantic", scene.text_encoder.encode_texts(["bed"])[0])
    assert float((sim_a - sim_b).abs().max()) < 0.02
