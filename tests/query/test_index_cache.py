"""The query index's two caches give the same similarities; clustering's components are right.

The ``hidden`` cache stores the field's last hidden features once and applies each linear head
to the query instead (see topofield.query.index). These tests build both caches from one real
(randomly initialised) ``cpu``-preset field and compare them with the head outputs computed
directly by the model.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from topofield.errors import BundleError
from topofield.field.model import TopoFieldModel
from topofield.field.train import get_preset
from topofield.query import IndexConfig, QueryIndex, embed_fn
from topofield.query.index import LinearHead, resolve_cache
from topofield.query.localize import LocalizeConfig, cluster_points, connected_labels, localize

DIMS = {"visual": 40, "region": 24, "semantic": 24}


@pytest.fixture(scope="module")
def model() -> TopoFieldModel:
    fc, _ = get_preset("cpu")
    torch.manual_seed(3)
    return TopoFieldModel(fc, DIMS, (np.zeros(3), np.array([4.0, 3.0, 2.5])))


@pytest.fixture(scope="module")
def points() -> np.ndarray:
    return np.random.default_rng(0).uniform([0, 0, 0], [4, 3, 2.5], (3000, 3)).astype(np.float32)


def _unit(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    q = rng.standard_normal((n, d)).astype(np.float32)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_hidden_layout_matches_the_head_outputs(model: TopoFieldModel, points) -> None:
    heads = QueryIndex.build(
        embed_fn(model), points, IndexConfig(cache="heads", dtype="float32"), model=model
    )
    hidden = QueryIndex.build(embed_fn(model), points, IndexConfig(cache="hidden"), model=model)
    assert heads.cache == "heads" and hidden.cache == "hidden"
    np.testing.assert_array_equal(heads.points, hidden.points)
    assert sorted(hidden.heads) == ["semantic", "visual"]
    direct = model.embed(hidden.points, heads=["semantic", "visual"])
    rng = np.random.default_rng(1)
    for head in ("semantic", "visual"):
        q = _unit(rng, 4, DIMS[head])
        want = torch.from_numpy(q) @ direct[head].T  # cosine similarity with the head output
        for index in (heads, hidden):
            got = index.similarity(head, q)
            assert got.shape == (4, len(hidden)) and got.dtype == torch.float32
            assert float((got - want).abs().max()) < 1e-5
            one = index.similarity(head, q[0])  # the single-query (gemv) path
            assert float((one[0] - want[0]).abs().max()) < 1e-5
    m, w = len(hidden), 128
    per_head = sum((DIMS[h] * w + DIMS[h] + m) * 4 for h in ("semantic", "visual"))
    assert hidden.nbytes == m * 3 * 4 + m * w * 4 + per_head
    assert heads.nbytes == m * 3 * 4 + m * (DIMS["semantic"] + DIMS["visual"]) * 4


def test_auto_layout_picks_fewer_bytes(model: TopoFieldModel) -> None:
    # cpu preset: hidden width 128 x 4 B = 512 B per point
    big = TopoFieldModel(
        get_preset("cpu")[0], {"visual": 350, "semantic": 384}, (np.zeros(3), np.ones(3))
    )
    assert resolve_cache(IndexConfig(), big, torch.float16) == "hidden"  # 1,468 B of heads
    assert resolve_cache(IndexConfig(), model, torch.float16) == "heads"  # 128 B of heads
    assert resolve_cache(IndexConfig(), None, torch.float16) == "heads"  # no model given
    assert resolve_cache(IndexConfig(cache="heads"), big, torch.float16) == "heads"
    with pytest.raises(ValueError, match="needs the field model"):
        resolve_cache(IndexConfig(cache="hidden"), None, torch.float16)
    with pytest.raises(ValueError, match="unknown index cache"):
        resolve_cache(IndexConfig(cache="diagonal"), big, torch.float16)


def test_hidden_index_round_trip_and_regions(model: TopoFieldModel, points, tmp_path) -> None:
    index = QueryIndex.build(
        embed_fn(model),
        points,
        IndexConfig(cache="hidden"),
        region_fn=lambda f: np.argmax(f["region"], axis=1),
        model=model,
    )
    assert index.region is not None
    want = np.argmax(model.embed(index.points, heads=["region"])["region"].numpy(), axis=1)
    np.testing.assert_array_equal(index.region, want)
    index.save(tmp_path / "i.safetensors")
    again = QueryIndex.load(tmp_path / "i.safetensors")
    assert again.cache == "hidden" and sorted(again.heads) == sorted(index.heads)
    q = _unit(np.random.default_rng(2), 1, DIMS["semantic"])[0]
    assert torch.equal(again.similarity("semantic", q), index.similarity("semantic", q))
    loc_a = localize(again, {"semantic": (1.0, q)}, ["r"] * DIMS["region"])
    loc_b = localize(index, {"semantic": (1.0, q)}, ["r"] * DIMS["region"])
    np.testing.assert_array_equal(loc_a.points, loc_b.points)
    # a truncated file is a clear bundle error
    data = (tmp_path / "i.safetensors").read_bytes()
    with pytest.raises(BundleError, match="cannot read the query index"):
        QueryIndex.from_bytes(data[: len(data) // 2])


def test_linear_heads_are_checked(points) -> None:
    hidden = torch.zeros(len(points), 8)
    good = LinearHead(torch.zeros(5, 8), torch.zeros(5), torch.ones(len(points)))
    QueryIndex(points, None, None, hidden=hidden, linear={"semantic": good})
    with pytest.raises(ValueError, match="width 8"):
        QueryIndex(
            points,
            None,
            None,
            hidden=hidden,
            linear={"semantic": LinearHead(torch.zeros(5, 7), torch.zeros(5), good.inv_norm)},
        )
    with pytest.raises(ValueError, match="norms"):
        QueryIndex(
            points,
            None,
            None,
            hidden=hidden,
            linear={"semantic": LinearHead(good.weight, good.bias, torch.ones(3))},
        )
    with pytest.raises(ValueError, match="come together"):
        QueryIndex(points, None, None, hidden=hidden)


@pytest.mark.parametrize("seed", range(40))
def test_connected_labels_match_scipy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400))
    pts = rng.uniform(0, rng.uniform(0.2, 6.0), (n, 3))
    pairs = cKDTree(pts).query_pairs(0.2, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    want_n, want = connected_components(graph, directed=False)
    got_n, got = connected_labels(n, pairs)
    assert got_n == want_n
    assert len(set(zip(want.tolist(), got.tolist(), strict=True))) == want_n  # same partition
    assert got.min() == 0 and got.max() == got_n - 1


def test_clusters_are_right_on_a_known_layout() -> None:
    # two tight groups 2 m apart (one scoring higher) and a lone point
    a = np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0.05, 0.05, 0.1]], np.float32)
    b = a + np.float32(2.0)
    lone = np.array([[5, 5, 5]], np.float32)
    pts = np.concatenate([b, a, lone])
    scores = np.array([0.5] * 4 + [0.9] * 4 + [0.95], np.float32)
    regions = ["hall"] * 4 + ["kitchen", "kitchen", "bath", "kitchen"] + ["attic"]
    cfg = LocalizeConfig(min_cluster_points=3)
    cl = cluster_points(pts, scores, regions, cfg)
    assert [c.n_points for c in cl] == [4, 4]  # the lone point is too small to be a cluster
    assert cl[0].region == "kitchen" and cl[1].region == "hall"
    np.testing.assert_allclose(cl[0].center, a.mean(axis=0), atol=1e-6)
    np.testing.assert_array_equal(cl[0].bbox_min, a.min(axis=0))
    np.testing.assert_array_equal(cl[0].bbox_max, a.max(axis=0))
    np.testing.assert_array_equal(cl[0].point_index, [4, 5, 6, 7])
    assert cl[0].score == pytest.approx(0.9)
    # 40 points in a line, 0.15 m apart: one component through the tree path (n > 32)
    line = np.stack([np.arange(40) * 0.15, np.zeros(40), np.zeros(40)], axis=1)
    (only,) = cluster_points(line, np.ones(40, np.float32), [None] * 40, cfg)
    assert only.n_points == 40 and only.region is None


def test_importing_topofield_changes_no_environment_but_the_cli_shortens_the_blas_spin() -> None:
    import subprocess
    import sys

    def run(code: str) -> str:
        pre = "import os; os.environ.pop('OPENBLAS_THREAD_TIMEOUT', None); "
        post = "; print(os.environ.get('OPENBLAS_THREAD_TIMEOUT'))"
        out = subprocess.run(
            [sys.executable, "-c", pre + code + post], capture_output=True, text=True, check=True
        )
        return out.stdout.strip().splitlines()[-1]

    assert run("import topofield, topofield.query, numpy") == "None"  # a library leaves it alone
    # the entry points set it before numpy loads (OpenBLAS reads it once, at load)
    assert run("from topofield.threads import configure_threads; configure_threads()") == "4"
    late = "import numpy; from topofield.threads import configure_threads; configure_threads()"
    assert run(late) == "None"  # too late to matter: left alone
    cli = "import contextlib, io\nfrom topofield.cli import main\n"
    cli += "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
    cli += "    main(['--help'])\n"
    assert run(cli + "pass") == "4"
