"""Hash-grid encoding: interpolation against a direct per-point computation, hashing, gradients."""

from __future__ import annotations

import math

import pytest
import torch

from topofield.field import kernels
from topofield.field.encoding import (
    NUMPY_BATCH,
    PRIMES,
    HashGridEncoding,
    hash_corners,
    level_layouts,
)


def direct_encoding(enc: HashGridEncoding, x: torch.Tensor) -> torch.Tensor:
    """The encoding computed point by point, level by level, corner by corner with Python ints."""
    table = enc.table.detach().double()
    t = 2**enc.log2_hashmap_size
    out = torch.zeros(len(x), enc.out_dim, dtype=torch.float64)
    for n, p in enumerate(x.double().clamp(0, 1).tolist()):
        for level, lay in enumerate(enc.layouts):
            pos = [c * lay.scale + 0.5 for c in p]
            cell = [min(math.floor(v), lay.vertices - 2) for v in pos]
            frac = [v - c for v, c in zip(pos, cell, strict=True)]
            acc = torch.zeros(enc.features_per_level, dtype=torch.float64)
            for dz in (0, 1):
                for dy in (0, 1):
                    for dx in (0, 1):
                        cx, cy, cz = cell[0] + dx, cell[1] + dy, cell[2] + dz
                        if lay.dense:
                            row = cx + cy * lay.vertices + cz * lay.vertices**2
                        else:  # uint32 arithmetic, as Instant-NGP
                            row = (
                                ((cx * PRIMES[0]) ^ (cy * PRIMES[1]) ^ (cz * PRIMES[2])) % 2**32 % t
                            )
                        w = (
                            (frac[0] if dx else 1 - frac[0])
                            * (frac[1] if dy else 1 - frac[1])
                            * (frac[2] if dz else 1 - frac[2])
                        )
                        acc += w * table[lay.offset + row]
            f = enc.features_per_level
            out[n, level * f : (level + 1) * f] = acc
    return out


def naive_encoding(enc: HashGridEncoding, table: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Differentiable gather + weighted sum (autograd reference for the gradient)."""
    index, weight = enc.corners(x)
    rows = table[index]  # (N, L, 8, F)
    return (rows * weight[..., None]).sum(2).reshape(len(x), -1)


@pytest.fixture
def small() -> HashGridEncoding:
    torch.manual_seed(0)
    # base 4, growth 2, 6 levels, table 2^10: levels 0-1 dense (5^3, 9^3 <= 1024), the rest hashed.
    enc = HashGridEncoding(
        levels=6, features_per_level=3, log2_hashmap_size=10, base_resolution=4, per_level_scale=2.0
    )
    with torch.no_grad():
        enc.table.uniform_(-1, 1)
    return enc


def test_matches_direct_computation(small: HashGridEncoding) -> None:
    x = torch.rand(40, 3)
    x[0] = torch.tensor([0.0, 0.0, 0.0])
    x[1] = torch.tensor([1.0, 1.0, 1.0])
    x[2] = torch.tensor([1.3, -0.2, 0.5])  # clamped to the cube
    with torch.no_grad():
        got = small(x).double()
    want = direct_encoding(small, x)
    assert got.shape == (40, 18)
    assert torch.allclose(got, want, atol=1e-5)


def test_dense_coarse_levels_and_hashed_fine_levels(small: HashGridEncoding) -> None:
    lays = small.layouts
    assert [lay.dense for lay in lays] == [True, True, False, False, False, False]
    assert small.n_dense == 2
    assert lays[0].rows == lays[0].vertices ** 3 and lays[0].vertices == 5
    assert all(lay.rows == 2**10 for lay in lays[2:])
    assert lays[-1].offset + lays[-1].rows == small.table.shape[0]
    # Fine-level rows are the Instant-NGP hash of the corner coordinates.
    x = torch.rand(64, 3)
    index, weight = small.corners(x)
    level = 4
    lay = lays[level]
    pos = x * lay.scale + 0.5
    cell = pos.floor().long()
    corner = cell + torch.tensor([0, 0, 0])  # corner 0 = (dx, dy, dz) = 0
    expect = [
        ((c[0] * PRIMES[0]) ^ (c[1] * PRIMES[1]) ^ (c[2] * PRIMES[2])) % 2**32 % 2**10
        for c in corner.tolist()
    ]
    assert (index[:, level, 0] - lay.offset).tolist() == expect
    assert torch.allclose(weight.sum(-1), torch.ones(64, 6))


def test_hash_is_uint32_hash() -> None:
    c = torch.tensor([[0, 0, 0], [1, 2, 3], [4000, 123456, 77], [2**20, 2**20 - 1, 5]])
    got = hash_corners(c, 2**20).tolist()
    want = [
        ((a * PRIMES[0]) ^ (b * PRIMES[1]) ^ (d * PRIMES[2])) % 2**32 % 2**20
        for a, b, d in c.tolist()
    ]
    assert got == want


def test_vertex_values_are_exact(small: HashGridEncoding) -> None:
    # A point on a level-0 vertex reads that vertex's row alone.
    lay = small.layouts[0]
    v = torch.tensor([2, 1, 3])
    x = ((v.float() - 0.5) / lay.scale)[None]
    with torch.no_grad():
        out = small(x)
    row = lay.offset + int(v[0] + v[1] * lay.vertices + v[2] * lay.vertices**2)
    assert torch.allclose(out[0, :3], small.table[row], atol=1e-6)


def test_paper_size_layout() -> None:
    lays = level_layouts(levels=18, log2_hashmap_size=20, base_resolution=16, per_level_scale=2.0)
    rows = sum(lay.rows for lay in lays)
    assert [lay.dense for lay in lays[:4]] == [True, True, True, False]
    assert rows == 17**3 + 33**3 + 65**3 + 15 * 2**20
    assert 127e6 < rows * 8 < 129e6  # ~128M parameters, ~513 MB


def test_finest_resolution_sets_growth() -> None:
    enc = HashGridEncoding(
        levels=5,
        features_per_level=2,
        log2_hashmap_size=10,
        base_resolution=8,
        finest_resolution=128,
    )
    assert enc.per_level_scale == pytest.approx(2.0)
    with pytest.raises(ValueError, match="not both"):
        HashGridEncoding(levels=5, base_resolution=8, per_level_scale=2.0, finest_resolution=128)


@pytest.mark.parametrize("backward", ["buffered", "autograd"])
def test_gradient_matches_naive_autograd(small: HashGridEncoding, backward: str) -> None:
    small.backward_mode = backward
    ref_table = small.table.detach().clone().requires_grad_(True)
    for step in range(3):  # several steps: the buffer is reused and its stale rows re-zeroed
        x = torch.rand(50, 3)
        g = torch.randn(50, small.out_dim)
        small.table.grad = None
        small(x).backward(g)
        ref_table.grad = None
        naive_encoding(small, ref_table, x).backward(g)
        assert small.table.grad is not None
        assert torch.allclose(small.table.grad, ref_table.grad, atol=1e-6), f"step {step}"


def test_buffered_gradient_accumulates_and_honours_zero_grad(small: HashGridEncoding) -> None:
    ref = small.table.detach().clone().requires_grad_(True)
    x1, x2, x3 = torch.rand(30, 3), torch.rand(30, 3), torch.rand(30, 3)
    g = torch.randn(30, small.out_dim)
    # Two backward passes without clearing: gradients add up.
    small.table.grad = None
    small(x1).backward(g)
    small(x2).backward(g)
    naive_encoding(small, ref, x1).backward(g)
    naive_encoding(small, ref, x2).backward(g)
    assert torch.allclose(small.table.grad, ref.grad, atol=1e-6)
    # zero_grad(set_to_none=False) zeroes the buffer in place; then one pass.
    opt = torch.optim.SGD([small.table], lr=0.0)
    opt.zero_grad(set_to_none=False)
    small(x3).backward(g)
    ref.grad = None
    naive_encoding(small, ref, x3).backward(g)
    assert torch.allclose(small.table.grad, ref.grad, atol=1e-6)
    # A foreign gradient tensor is added into, not replaced.
    foreign = torch.ones_like(small.table)
    small.table.grad = foreign
    small(x1).backward(g)
    ref.grad = None
    naive_encoding(small, ref, x1).backward(g)
    assert small.table.grad is foreign
    assert torch.allclose(foreign, ref.grad + 1, atol=1e-6)


def test_no_grad_path_and_touched_rows(small: HashGridEncoding) -> None:
    x = torch.rand(10, 3)
    with torch.no_grad():
        a = small(x)  # 10 points: the numpy lookup, its 8-corner sum rounded its own way
    b = small(x).detach()
    assert torch.allclose(a, b, rtol=0, atol=8 * 2**-23)
    small.table.grad = None
    small(x).sum().backward()
    rows = small.touched_rows()
    index, _ = small.corners(x)
    assert torch.equal(rows, torch.unique(index))
    nonzero = small.table.grad.abs().sum(1).nonzero().squeeze(1)
    assert set(nonzero.tolist()) <= set(rows.tolist())


def test_rejects_bad_input(small: HashGridEncoding) -> None:
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        small(torch.rand(4, 2))
    with pytest.raises(ValueError, match="base_resolution must be >= 2"):
        HashGridEncoding(base_resolution=1)


@pytest.mark.parametrize("index_dtype", [torch.int32, torch.int64])
def test_inference_lookup_equals_the_training_forward(
    small: HashGridEncoding, index_dtype: torch.dtype
) -> None:
    """Without gradients and without the compiled kernel the encoding runs level-major
    (``_lookup``, int32 indices where they fit): bit for bit the result of the training forward
    (``corners`` + ``embedding_bag``)."""
    x = torch.rand(5000, 3)
    x[:3] = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [1.3, -0.2, 0.5]])
    small._index_dtype = index_dtype
    fast = small._lookup(x)
    train = small(x)  # grad enabled: the corners path
    assert train.requires_grad and not fast.requires_grad
    assert torch.equal(fast, train.detach())


def test_index_dtype_follows_what_fits() -> None:
    cpu_size = HashGridEncoding(
        levels=12,
        features_per_level=4,
        log2_hashmap_size=17,
        base_resolution=8,
        finest_resolution=512,
    )
    assert cpu_size._index_dtype == torch.int32  # 513 vertices x 2^17 < 2^31
    paper = HashGridEncoding(
        levels=18,
        features_per_level=2,
        log2_hashmap_size=20,
        base_resolution=16,
        per_level_scale=1.5,
    )
    assert max(lay.vertices for lay in paper.layouts) * 2**20 >= 2**31
    assert paper._index_dtype == torch.int64
    x = torch.rand(300, 3)
    assert torch.equal(paper._lookup(x), paper(x).detach())


def test_few_points_lookup_in_numpy_equals_the_training_forward(small: HashGridEncoding) -> None:
    """Fewer than NUMPY_BATCH points without gradients: the numpy lookup. Same rows and
    weights as corners(); the 8-corner sum in another order, so within float32 rounding of a
    sum of 8 terms of |value| <= 1 (table entries in [-1, 1], weights summing to 1)."""
    x = torch.rand(NUMPY_BATCH - 1, 3)
    x[:3] = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [1.3, -0.2, 0.5]])
    with torch.no_grad():
        fast = small(x)
    train = small(x).detach()
    assert fast.shape == train.shape and fast.dtype == torch.float32
    assert float((fast - train).abs().max()) <= 8 * 2**-23
    one = x[5:6]
    with torch.no_grad():
        assert torch.allclose(small(one), train[5:6], rtol=0, atol=8 * 2**-23)


@pytest.mark.skipif(not kernels.available(), reason="numba is not installed")
@pytest.mark.parametrize("n", [1, 31, 5000, kernels.CHUNK * 2 + 17])
@pytest.mark.parametrize("threads", [1, 2])
def test_compiled_kernel_equals_the_training_forward(
    small: HashGridEncoding, n: int, threads: int
) -> None:
    """The compiled CPU kernel computes the same rows and weights as ``corners`` and blends
    them in the same order; whether its fused multiply-adds round like ``embedding_bag``'s
    depends on the CPU's kernels, so it is compared within float32 rounding of a sum of 8 terms
    of |value| <= 1 (table entries in [-1, 1], weights summing to 1). Points outside the cube
    and on its faces are clamped like the torch forward's."""
    x = torch.rand(n, 3)
    x[: min(n, 3)] = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [1.3, -0.2, 0.5]])[: min(n, 3)]
    got = torch.from_numpy(small.lookup_compiled(x.numpy(), threads=threads))
    train = small(x).detach()
    assert got.shape == train.shape and got.dtype == torch.float32
    assert float((got - train).abs().max()) <= 8 * 2**-23
    with torch.no_grad():
        assert torch.equal(small(x), got)  # the no-gradient forward takes the kernel


@pytest.mark.skipif(not kernels.available(), reason="numba is not installed")
def test_compiled_kernel_on_dense_only_and_hashed_only_grids() -> None:
    torch.manual_seed(1)
    for enc in (
        HashGridEncoding(levels=2, features_per_level=2, log2_hashmap_size=12, base_resolution=4),
        HashGridEncoding(levels=3, features_per_level=5, log2_hashmap_size=4, base_resolution=8),
    ):
        with torch.no_grad():
            enc.table.uniform_(-1, 1)
        x = torch.rand(700, 3)
        got = torch.from_numpy(enc.lookup_compiled(x.numpy()))
        assert float((got - enc(x).detach()).abs().max()) <= 8 * 2**-23


def test_kernels_can_be_turned_off(
    small: HashGridEncoding, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("TOPOFIELD_KERNELS", "off")
    assert not kernels.available()
    x = torch.rand(500, 3)
    with torch.no_grad():
        assert torch.equal(small(x), small._lookup(x))  # the torch forward
