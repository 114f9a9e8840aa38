"""Position inference from hidden features (query/factored.py) equals inference from the head
outputs: the same cosines, region and object predictions, on a ``cpu``-preset field."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from topofield.field.model import TopoFieldModel
from topofield.field.train import get_preset
from topofield.query import IndexConfig, QueryConfig, QueryIndex, SceneQuery, embed_fn
from topofield.query.factored import HeadCosines, LabelSet
from topofield.query.inference import InferenceConfig
from topofield.query.vocab import Vocabulary

DIMS = {"visual": 350, "region": 384, "semantic": 384}
REGIONS = ["kitchen", "bathroom", "bedroom", "living room", "office", "hallway"]
OBJECTS = ["sink", "bed", "sofa", "chair", "table", "toilet", "lamp", "desk"]

# Cosines lie in [-1, 1] and come from float32 sums of 128 (hidden) or 384 (head) products
# whose terms are rounded at ~6e-8 relative each: their difference stays well below 1e-5.
# The softmax multiplies score differences by the temperature (20): 2e-4 on probabilities.
ATOL_SCORES = 1e-5
ATOL_PROB = 2e-4


def _unit(rng: np.random.Generator, *shape: int) -> np.ndarray:
    v = rng.standard_normal(shape).astype(np.float32)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.fixture(scope="module")
def model() -> TopoFieldModel:
    torch.manual_seed(7)
    m = TopoFieldModel(get_preset("cpu")[0], DIMS, (np.zeros(3), np.array([6.0, 5.0, 2.6])))
    with torch.no_grad():  # biases as large as trained ones (default init is near zero)
        for head in m.heads.values():
            head.bias.normal_(0.0, 0.3)
    return m.eval()


@pytest.fixture(scope="module")
def points() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.uniform([0, 0, 0], [6, 5, 2.6], (4000, 3)).astype(np.float32)


def _vocab(rng: np.random.Generator, topofield_mode: bool) -> Vocabulary:
    voc = Vocabulary(list(REGIONS), list(OBJECTS))
    voc.region = {h: _unit(rng, len(REGIONS), DIMS[h]) for h in ("region", "semantic")}
    voc.object = {h: _unit(rng, len(OBJECTS), DIMS[h]) for h in ("semantic", "visual")}
    if topofield_mode:
        voc.object_in_region = _unit(rng, len(OBJECTS), len(REGIONS), DIMS["semantic"])
    return voc


def _queries(model: TopoFieldModel, points: np.ndarray, voc: Vocabulary, **inference: float):
    index = QueryIndex.build(
        embed_fn(model), points[:200], IndexConfig(cache="hidden"), model=model
    )
    config = QueryConfig(inference=InferenceConfig(**inference), batch_size=1500)
    heads = SceneQuery(embed_fn(model), index, voc, None, None, config)  # type: ignore[arg-type]
    hidden = SceneQuery(embed_fn(model), index, voc, None, None, config, model=model)  # type: ignore[arg-type]
    return heads, hidden


@pytest.mark.parametrize(
    ("topofield_mode", "inference"),
    [
        (True, {}),
        (True, {"region_weight": 1.0}),
        (True, {"visual_weight": 0.3}),
        (False, {"region_weight": 0.0}),
    ],
)
def test_hidden_inference_equals_head_inference(
    model: TopoFieldModel, points: np.ndarray, topofield_mode: bool, inference: dict[str, float]
) -> None:
    voc = _vocab(np.random.default_rng(1), topofield_mode)
    heads, hidden = _queries(model, points, voc, **inference)

    want, got = heads.regions(points), hidden.regions(points)
    assert got.scores.shape == (len(points), len(REGIONS))
    np.testing.assert_allclose(got.scores, want.scores, rtol=0, atol=ATOL_SCORES)
    np.testing.assert_allclose(got.probabilities, want.probabilities, rtol=0, atol=ATOL_PROB)
    top2 = np.sort(want.scores, axis=1)[:, -2:]
    clear = top2[:, 1] - top2[:, 0] > 4 * ATOL_SCORES  # no near-tie between the two best
    assert clear.mean() > 0.95
    np.testing.assert_array_equal(got.index[clear], want.index[clear])

    want_o, got_o = heads.objects(points), hidden.objects(points)
    np.testing.assert_allclose(got_o.scores, want_o.scores, rtol=0, atol=ATOL_SCORES)
    np.testing.assert_allclose(
        got_o.background_score, want_o.background_score, rtol=0, atol=ATOL_SCORES
    )
    margin = np.abs(want_o.scores.max(axis=1) - want_o.background_score)
    sure = margin > 4 * ATOL_SCORES
    np.testing.assert_array_equal(got_o.index[sure], want_o.index[sure])


def test_head_cosines_match_the_normalised_head_outputs(model: TopoFieldModel, points) -> None:
    rng = np.random.default_rng(2)
    sets = [
        LabelSet("region", "a", _unit(rng, 5, 384)),
        LabelSet("semantic", "b", _unit(rng, 9, 384)),
        LabelSet("semantic", "c", 3.0 * _unit(rng, 2, 384)),  # not unit: scaled cosines
    ]
    hc = HeadCosines({h: model.heads[h] for h in model.head_names}, sets)
    x = torch.from_numpy(points[:500])
    with torch.no_grad():
        got = hc(model.features(x))
    out = model.embed(points[:500], heads=["region", "semantic"])
    for ls in sets:
        want = out[ls.head].numpy() @ ls.vectors.T
        assert got[(ls.head, ls.name)].shape == want.shape
        np.testing.assert_allclose(got[(ls.head, ls.name)], want, rtol=0, atol=3 * ATOL_SCORES)
    with pytest.raises(ValueError, match="expected"):
        HeadCosines({"region": model.heads["region"]}, [LabelSet("region", "x", np.ones((2, 5)))])
    with pytest.raises(ValueError, match="hidden features must be"):
        hc(torch.zeros(3, 7))


@pytest.mark.parametrize("n", [1, 5, 31])
def test_few_points_take_the_numpy_path_with_the_same_answers(
    model: TopoFieldModel, points: np.ndarray, n: int
) -> None:
    """Under NUMPY_POINTS points, features and label cosines are computed in numpy (no torch
    ops): the same predictions as the head outputs' to the same tolerances."""
    voc = _vocab(np.random.default_rng(3), True)
    heads, hidden = _queries(model, points, voc)
    pts = points[:n]
    assert model.features_numpy(pts) is not None  # the numpy path applies to this field
    h_np = model.features_numpy(pts)
    with torch.no_grad():
        h_torch = model.features(torch.from_numpy(pts)).numpy()
    np.testing.assert_allclose(h_np, h_torch, rtol=0, atol=1e-5)
    want, got = heads.regions(pts), hidden.regions(pts)
    np.testing.assert_allclose(got.scores, want.scores, rtol=0, atol=ATOL_SCORES)
    np.testing.assert_allclose(got.probabilities, want.probabilities, rtol=0, atol=ATOL_PROB)
    want_o, got_o = heads.objects(pts), hidden.objects(pts)
    np.testing.assert_allclose(got_o.scores, want_o.scores, rtol=0, atol=ATOL_SCORES)
