"""Multiresolution hash encoding (Instant-NGP, Müller et al. 2022) in pure PyTorch.

A point ``x`` in the unit cube is looked up in ``L`` grids of growing resolution. On each level the
8 vertices of the cell around ``x`` are mapped to rows of a table of learned ``F``-dim features --
directly (dense indexing) while the level's grid has no more vertices than the table has rows,
by the Instant-NGP spatial hash ``(x * 1) ^ (y * 2654435761) ^ (z * 805459861) mod T`` above that
-- and the 8 rows are blended trilinearly. The per-level features are concatenated:
``(N, 3) -> (N, L * F)``.

Level ``l`` uses the tiny-cuda-nn conventions: ``scale_l = base_resolution * b**l - 1`` with the
per-level growth ``b``, and a vertex lattice offset by half a cell (``pos = x * scale_l + 0.5``),
so that levels do not all share a vertex at the origin.

Speed on the CPU (see ``benchmarks/bench_train.py``): the forward is one ``embedding_bag`` (a
fused gather + weighted sum). The backward of a plain lookup allocates and zero-fills a dense
gradient as large as the table (513 MB at the paper's size) every step; the default
``backward="buffered"`` instead scatter-adds the touched rows into a gradient buffer that is kept
between steps and re-zeroes only the rows the previous step touched. The result is exactly the
dense gradient (the buffer is handed to the optimizer as ``table.grad``), without the fill. Levels
own disjoint row ranges of the table, so their scatter-adds run in parallel threads.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Literal, cast

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from topofield.field import kernels

__all__ = [
    "INFERENCE_CHUNK",
    "NUMPY_BATCH",
    "PRIMES",
    "SMALL_BATCH",
    "HashGridEncoding",
    "LevelLayout",
    "hash_corners",
]

SMALL_BATCH = 128
"""Below this many points the forward takes the :meth:`corners` path even without gradients:
it runs half as many torch ops, and op overhead, not data, is the cost there (measured, 2
cores: 1 point 1.1 ms against 2.1 ms level-major; 256 points 4.3 ms against 3.0 ms)."""

NUMPY_BATCH = 32
"""Below this many points (on the CPU, without gradients) the lookup runs in numpy: per call
overhead is what a robot's one-point query pays (measured, one point: 0.30 ms against 1.1 ms
of torch ops; 16 points 0.64 ms)."""

INFERENCE_CHUNK = 16384
"""Points per lookup without gradients: the temporaries of a chunk stay small (measured on
100k points, 2 cores: 16k per chunk 200 ms, all at once 236 ms, 4k 380 ms)."""

PRIMES: tuple[int, int, int] = (1, 2654435761, 805459861)
"""Instant-NGP's spatial hash primes for x, y, z (the first is 1 for cache coherence)."""


@dataclass(frozen=True)
class LevelLayout:
    """Geometry and table slice of one level."""

    scale: float
    """Grid scale: ``pos = x * scale + 0.5`` in vertex units."""
    vertices: int
    """Vertices per axis of this level's lattice."""
    dense: bool
    """True when all ``vertices**3`` vertices have their own row (no hashing)."""
    rows: int
    """Rows of the table this level owns."""
    offset: int
    """First row of this level in the flat table."""


def hash_corners(corners: Tensor, table_size: int) -> Tensor:
    """Instant-NGP spatial hash of integer vertex coordinates.

    Args:
        corners: (..., 3) int64 vertex coordinates (non-negative).
        table_size: rows of the level's table, a power of two.

    Returns:
        (...,) int64 rows in ``[0, table_size)``. The products are taken in int64; since the
        table size is a power of two, the low bits equal those of the uint32 products of the
        reference implementation.
    """
    h = corners[..., 0] * PRIMES[0]
    h = h ^ (corners[..., 1] * PRIMES[1])
    h = h ^ (corners[..., 2] * PRIMES[2])
    return h & (table_size - 1)


def level_layouts(
    levels: int, log2_hashmap_size: int, base_resolution: float, per_level_scale: float
) -> list[LevelLayout]:
    """The lattice and table slice of every level (coarse to fine)."""
    table_size = 2**log2_hashmap_size
    out: list[LevelLayout] = []
    offset = 0
    for level in range(levels):
        scale = base_resolution * per_level_scale**level - 1.0
        # pos = x * scale + 0.5 lies in [0.5, scale + 0.5]; its floor is at most floor(scale + 0.5),
        # and the cell's upper corner one more.
        vertices = math.floor(scale + 0.5) + 2
        dense = vertices**3 <= table_size
        rows = vertices**3 if dense else table_size
        out.append(LevelLayout(scale, vertices, dense, rows, offset))
        offset += rows
    return out


class _Scatter:
    """Scatter-adds per-level row gradients; levels in parallel threads on the CPU."""

    _pool: ThreadPoolExecutor | None = None
    _pool_workers = 0
    _lock = threading.Lock()

    @classmethod
    def pool(cls, workers: int) -> ThreadPoolExecutor:
        with cls._lock:
            if cls._pool is None or cls._pool_workers != workers:
                if cls._pool is not None:
                    cls._pool.shutdown(wait=True)
                cls._pool = ThreadPoolExecutor(workers, thread_name_prefix="hashgrid-scatter")
                cls._pool_workers = workers
            return cls._pool

    @classmethod
    def run(cls, jobs: Sequence[tuple[int, object]], fn, device: torch.device) -> None:  # type: ignore[no-untyped-def]
        """Run ``fn(level, payload)`` for every job; on the CPU spread over torch's thread count.

        Jobs touch disjoint row ranges, so the order across threads does not change the result;
        within a level the accumulation order is fixed, so results are deterministic.
        """
        workers = min(torch.get_num_threads(), len(jobs))
        if device.type != "cpu" or workers <= 1:
            for level, payload in jobs:
                fn(level, payload)
            return
        # Round-robin over levels: every level does the same number of lookups.
        buckets: list[list[tuple[int, object]]] = [[] for _ in range(workers)]
        for i, job in enumerate(jobs):
            buckets[i % workers].append(job)

        def work(bucket: list[tuple[int, object]]) -> None:
            for level, payload in bucket:
                fn(level, payload)

        futures = [cls.pool(workers).submit(work, b) for b in buckets]
        for f in futures:
            f.result()


class _BufferedLookup(torch.autograd.Function):
    """Trilinear lookup whose backward accumulates into the encoding's kept gradient buffer."""

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        table: Tensor,  # (R, F)
        index: Tensor,  # (N, L, 8) int64 flat table rows
        weight: Tensor,  # (N, L, 8) float32 trilinear weights
        owner: HashGridEncoding,
    ) -> Tensor:
        n, levels, _ = index.shape
        out = F.embedding_bag(
            index.reshape(n * levels, 8),
            table,
            per_sample_weights=weight.reshape(n * levels, 8),
            mode="sum",
        )  # (N * L, F)
        ctx.save_for_backward(index, weight)
        ctx.owner = owner  # type: ignore[attr-defined]
        ctx.table = table  # type: ignore[attr-defined]
        return out.view(n, levels * table.shape[1])

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> tuple[None, None, None, None]:
        index, weight = ctx.saved_tensors
        owner: HashGridEncoding = ctx.owner
        owner._accumulate(ctx.table, index, weight, grad_out)
        # The gradient went straight into table.grad; nothing for autograd to accumulate.
        return None, None, None, None


class HashGridEncoding(nn.Module):
    """Instant-NGP multiresolution hash encoding, ``(N, 3)`` in ``[0, 1]^3`` to ``(N, L * F)``.

    Args:
        levels: number of grid levels ``L``.
        features_per_level: features per level ``F``.
        log2_hashmap_size: log2 of the table rows per level ``T`` (hashed levels use all ``T``;
            coarse dense levels use ``vertices**3 <= T``).
        base_resolution: coarsest grid resolution ``N_min``.
        per_level_scale: growth ``b`` of the resolution from level to level (default 2 when
            neither this nor ``finest_resolution`` is given).
        finest_resolution: ``N_max`` instead of ``per_level_scale``:
            ``b = exp((ln N_max - ln N_min) / (L - 1))``.
        backward: ``"buffered"`` (default) writes the exact dense gradient into ``table.grad``
            through a kept buffer, touching only the looked-up rows; it does not support
            ``torch.autograd.grad`` on the table. ``"autograd"`` is a plain differentiable
            ``embedding_bag`` (a fresh zero-filled dense gradient every step).
        init_scale: table entries start uniform in ``[-init_scale, init_scale]`` (Instant-NGP: 1e-4).
    """

    # buffers (register_buffer in __init__), typed for mypy: nn.Module.__getattr__ is not
    _scales: Tensor  # (L,) float32
    _offsets: Tensor  # (L,) int64
    _max_cell: Tensor  # (L,) float32
    _dense_strides: Tensor  # (L_dense, 3) int64

    def __init__(
        self,
        levels: int = 16,
        features_per_level: int = 2,
        log2_hashmap_size: int = 19,
        base_resolution: float = 16,
        per_level_scale: float | None = None,
        finest_resolution: float | None = None,
        backward: Literal["buffered", "autograd"] = "buffered",
        init_scale: float = 1e-4,
    ) -> None:
        super().__init__()
        if levels < 1 or features_per_level < 1:
            raise ValueError("levels and features_per_level must be >= 1")
        if base_resolution < 2:
            raise ValueError(f"base_resolution must be >= 2, got {base_resolution}")
        if not 1 <= log2_hashmap_size <= 30:
            raise ValueError(f"log2_hashmap_size must be in [1, 30], got {log2_hashmap_size}")
        if backward not in ("buffered", "autograd"):
            raise ValueError(f"backward must be 'buffered' or 'autograd', got {backward!r}")
        if per_level_scale is None:
            if finest_resolution is None:
                per_level_scale = 2.0
            elif levels == 1:
                per_level_scale = 1.0
            else:
                per_level_scale = math.exp(
                    (math.log(finest_resolution) - math.log(base_resolution)) / (levels - 1)
                )
        elif finest_resolution is not None:
            raise ValueError("give per_level_scale or finest_resolution, not both")
        if per_level_scale < 1.0:
            raise ValueError(f"per_level_scale must be >= 1, got {per_level_scale}")

        self.levels = levels
        self.features_per_level = features_per_level
        self.log2_hashmap_size = log2_hashmap_size
        self.base_resolution = float(base_resolution)
        self.per_level_scale = float(per_level_scale)
        self.backward_mode = backward
        self.layouts = level_layouts(levels, log2_hashmap_size, base_resolution, per_level_scale)
        self.n_dense = sum(1 for lay in self.layouts if lay.dense)  # dense levels are a prefix
        total_rows = sum(lay.rows for lay in self.layouts)
        # int32 indices where every intermediate of _lookup fits: the rows, and the hashed
        # levels' coordinate x reduced-prime products (coordinates < vertices)
        top = max(lay.vertices for lay in self.layouts) * 2**log2_hashmap_size
        self._index_dtype = torch.int32 if max(top, total_rows) < 2**31 else torch.int64

        self.table = nn.Parameter(
            torch.empty(total_rows, features_per_level).uniform_(-init_scale, init_scale)
        )  # (R, F)
        self.register_buffer(
            "_scales",
            torch.tensor([lay.scale for lay in self.layouts], dtype=torch.float32),
            persistent=False,
        )  # (L,)
        self.register_buffer(
            "_offsets",
            torch.tensor([lay.offset for lay in self.layouts], dtype=torch.long),
            persistent=False,
        )  # (L,)
        self.register_buffer(
            "_max_cell",
            torch.tensor([lay.vertices - 2 for lay in self.layouts], dtype=torch.float32),
            persistent=False,
        )  # (L,)
        strides = torch.tensor(
            [[1, lay.vertices, lay.vertices**2] for lay in self.layouts[: self.n_dense]],
            dtype=torch.long,
        ).reshape(-1, 3)
        self.register_buffer("_dense_strides", strides, persistent=False)  # (L_dense, 3)

        # Buffered backward state: the kept gradient and the rows the last backward wrote.
        self._grad_buffer: Tensor | None = None
        self._touched: list[Tensor] = []  # (N, L, 8) index tensors since the buffer was clean
        self._last_index: Tensor | None = None  # (N, L, 8) rows looked up by the latest backward
        self._np_constants: dict[str, Any] | None = None  # lookup_numpy's buffers, as numpy

    # ----------------------------------------------------------------------------- geometry

    @property
    def out_dim(self) -> int:
        """Output features per point, ``L * F``."""
        return self.levels * self.features_per_level

    @property
    def num_parameters(self) -> int:
        return self.table.numel()

    def extra_repr(self) -> str:
        return (
            f"levels={self.levels}, features_per_level={self.features_per_level}, "
            f"log2_hashmap_size={self.log2_hashmap_size}, base_resolution={self.base_resolution:g}, "
            f"per_level_scale={self.per_level_scale:.4g}, dense_levels={self.n_dense}, "
            f"rows={self.table.shape[0]}, backward={self.backward_mode!r}"
        )

    @torch.no_grad()
    def corners(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Table rows and trilinear weights of the 8 cell corners on every level.

        Args:
            x: (N, 3) float points in ``[0, 1]^3`` (clamped).

        Returns:
            index: (N, L, 8) int64 rows of the flat table.
            weight: (N, L, 8) float32 trilinear weights (sum to 1 over the corners).
        """
        x = x.float().clamp(0.0, 1.0)
        pos = x[:, None, :] * self._scales[None, :, None] + 0.5  # (N, L, 3)
        cell = torch.minimum(pos.floor(), self._max_cell[None, :, None])  # (N, L, 3)
        frac = pos - cell  # (N, L, 3) in [0, 1]
        cell_i = cell.long()

        # Everything is separable per axis: build (N, L, 2) terms for the lower/upper corner along
        # each axis and combine them by broadcasting into the 8 corners, c = dx + 2 dy + 4 dz.
        def corners8(ax: Tensor, ay: Tensor, az: Tensor, op) -> Tensor:  # type: ignore[no-untyped-def]
            xy = op(ay[..., :, None], ax[..., None, :]).flatten(-2)  # (N, L, 4)
            return cast(Tensor, op(az[..., :, None], xy[..., None, :]).flatten(-2))  # (N, L, 8)

        w = torch.stack((1.0 - frac, frac), dim=-1)  # (N, L, 3, 2)
        weight = corners8(w[..., 0, :], w[..., 1, :], w[..., 2, :], torch.mul)  # (N, L, 8)

        lo_hi = torch.stack((cell_i, cell_i + 1), dim=-1)  # (N, L, 3, 2)
        parts = []
        nd = self.n_dense
        if nd:
            st = self._dense_strides  # (Ld, 3)
            d = lo_hi[:, :nd] * st[None, :, :, None]  # (N, Ld, 3, 2)
            d[..., 0, :] += self._offsets[None, :nd, None]
            parts.append(
                corners8(d[..., 0, :], d[..., 1, :], d[..., 2, :], torch.add)
            )  # (N, Ld, 8)
        if nd < self.levels:
            hsh = lo_hi[:, nd:]  # (N, Lh, 3, 2)
            hx = hsh[..., 0, :] * PRIMES[0]
            hy = hsh[..., 1, :] * PRIMES[1]
            hz = hsh[..., 2, :] * PRIMES[2]
            h = corners8(hx, hy, hz, torch.bitwise_xor)  # (N, Lh, 8)
            h &= 2**self.log2_hashmap_size - 1
            h += self._offsets[None, nd:, None]
            parts.append(h)
        index = parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)  # (N, L, 8)
        return index, weight

    # ----------------------------------------------------------------------------- forward

    def forward(self, x: Tensor) -> Tensor:
        """Encode points.

        Args:
            x: (N, 3) points in ``[0, 1]^3``; values outside are clamped to the cube.

        Returns:
            (N, L * F) float32 features, level-major (level 0's F features first).
        """
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"x must be (N, 3), got {tuple(x.shape)}")
        training = torch.is_grad_enabled() and self.table.requires_grad
        if not training and self._use_kernel(x):
            return self._lookup_kernel(x)
        if not training and len(x) >= SMALL_BATCH:
            chunks = range(0, len(x), INFERENCE_CHUNK)
            return torch.cat([self._lookup(x[s : s + INFERENCE_CHUNK]) for s in chunks])
        if not training and len(x) < NUMPY_BATCH and x.device.type == "cpu":
            return self._lookup_small(x)
        index, weight = self.corners(x)
        n = x.shape[0]
        if self.backward_mode == "autograd" or not training:
            out = F.embedding_bag(
                index.reshape(n * self.levels, 8),
                self.table,
                per_sample_weights=weight.reshape(n * self.levels, 8),
                mode="sum",
            )  # (N * L, F)
            return out.view(n, self.out_dim)
        # torch types Function.apply as untyped: the result is forward's Tensor
        return cast(Tensor, _BufferedLookup.apply(self.table, index, weight, self))  # type: ignore[no-untyped-call]

    @torch.no_grad()
    def _lookup(self, x: Tensor) -> Tensor:
        """The forward without gradients, level-major: (N, 3) -> (N, L * F), equal to the
        training forward bit for bit.

        The corners are built per level and axis with the points as the innermost (contiguous)
        dimension, so every elementwise op is a plain vector loop; :meth:`corners` broadcasts
        over trailing size-2 axes, which torch runs element by element (measured on 100k points,
        2 cores: 560 ms for its corners against ~120 ms here). Indices are int32 where they fit:
        the hash needs only the low ``log2_hashmap_size`` bits of each product, so the primes are
        reduced modulo the table size first and the products stay below 2^31.
        """
        x = x.float().clamp(0.0, 1.0)
        n, levels, nd = x.shape[0], self.levels, self.n_dense
        pos = x.t()[None, :, :] * self._scales[:, None, None] + 0.5  # (L, 3, N)
        cell = torch.minimum(pos.floor(), self._max_cell[:, None, None])
        frac = pos - cell  # (L, 3, N)
        w = (1.0 - frac, frac)
        itype = self._index_dtype
        cell_i = cell.to(itype)
        ends = (cell_i, cell_i + 1)  # lower / upper corner coordinate per axis
        index = torch.empty(levels, n, 8, dtype=itype, device=x.device)
        weight = torch.empty(levels, n, 8, dtype=torch.float32, device=x.device)
        if nd:
            st = self._dense_strides.to(itype)
            dx_ = [e[:nd, 0] for e in ends]
            dy_ = [e[:nd, 1] * st[:, 1, None] for e in ends]
            dz_ = [e[:nd, 2] * st[:, 2, None] + self._offsets[:nd, None].to(itype) for e in ends]
        if nd < levels:
            mask = 2**self.log2_hashmap_size - 1
            hx_ = [e[nd:, 0] * (PRIMES[0] & mask) for e in ends]
            hy_ = [e[nd:, 1] * (PRIMES[1] & mask) for e in ends]
            hz_ = [e[nd:, 2] * (PRIMES[2] & mask) for e in ends]
            off_h = self._offsets[nd:, None].to(itype)
        for dz in (0, 1):
            for dy in (0, 1):
                for dx in (0, 1):
                    c = dx + 2 * dy + 4 * dz  # the corner order of :meth:`corners`
                    # z * (y * x): the same products, in the same order, as corners()
                    torch.mul(w[dz][:, 2], w[dy][:, 1] * w[dx][:, 0], out=weight[..., c])
                    if nd:
                        torch.add(dx_[dx] + dy_[dy], dz_[dz], out=index[:nd, :, c])
                    if nd < levels:
                        h = hx_[dx] ^ hy_[dy]
                        h ^= hz_[dz]
                        h &= mask
                        torch.add(h, off_h, out=index[nd:, :, c])
        out = F.embedding_bag(
            index.view(levels * n, 8),
            self.table,
            per_sample_weights=weight.view(levels * n, 8),
            mode="sum",
        )  # (L * N, F)
        return out.view(levels, n, -1).transpose(0, 1).reshape(n, self.out_dim)

    def _use_kernel(self, x: Tensor) -> bool:
        return (
            x.device.type == "cpu"
            and self.table.dtype == torch.float32
            and len(x) > 0
            and kernels.available()
        )

    @torch.no_grad()
    def _lookup_kernel(self, x: Tensor) -> Tensor:
        """The forward without gradients through the compiled CPU kernel
        (:mod:`topofield.field.kernels`): the same indices and weights as :meth:`corners`, the
        blend within a few float32 ulps of ``embedding_bag``'s."""
        return torch.from_numpy(self.lookup_compiled(x.detach().float().numpy()))

    def lookup_compiled(self, pts: np.ndarray, threads: int | None = None) -> np.ndarray:
        """(N, 3) float32 points in ``[0, 1]^3`` -> (N, L * F) features, through the compiled
        kernel (needs :func:`topofield.field.kernels.available`)."""
        k = self._numpy_constants()
        return kernels.hashgrid_forward(
            pts,
            k["scales"].reshape(-1),
            k["max_cell"].reshape(-1),
            k["offsets"],
            k["strides"],
            k["primes"].reshape(-1),
            k["mask"],
            self.table.detach().numpy(),
            threads=torch.get_num_threads() if threads is None else threads,
        )

    @torch.no_grad()
    def _lookup_small(self, x: Tensor) -> Tensor:
        """:meth:`lookup_numpy` for a tensor (see there)."""
        return torch.from_numpy(self.lookup_numpy(x.detach().float().numpy()))

    @torch.no_grad()
    def lookup_numpy(self, pts: np.ndarray) -> np.ndarray:
        """The forward without gradients for a few points on the CPU, in numpy: the same
        arithmetic as :meth:`corners` (indices exact; weights the same products in the same
        order), blended by one weighted sum whose order of addition differs from
        ``embedding_bag``'s (results within a few float32 ulps), at ~1 us per numpy call
        instead of ~20 us per torch op."""
        k = self._numpy_constants()
        n, nd = pts.shape[0], self.n_dense
        pts = np.clip(np.asarray(pts, dtype=np.float32), 0.0, 1.0)
        pos = pts[:, None, :] * k["scales"] + np.float32(0.5)  # (N, L, 3)
        cell = np.minimum(np.floor(pos), k["max_cell"])
        frac = pos - cell
        ci = cell.astype(np.int64)
        w = np.stack((np.float32(1.0) - frac, frac), axis=-1)  # (N, L, 3, 2)
        dx, dy, dz = k["dx"], k["dy"], k["dz"]  # (8,) corner offsets, c = dx + 2 dy + 4 dz
        weight = w[:, :, 2, dz] * (w[:, :, 1, dy] * w[:, :, 0, dx])  # z * (y * x), as corners()
        index = np.empty((n, self.levels, 8), dtype=np.int64)
        if nd:  # x + y V + z V^2 of each corner: the cell's, plus each corner's offset
            base = np.einsum("nlk,lk->nl", ci[:, :nd], k["strides"])
            index[:, :nd] = base[:, :, None] + k["dense_corner"]
        if nd < self.levels:
            h = (ci[:, nd:, :, None] + np.arange(2)) * k["primes"]  # (N, Lh, 3, 2)
            hashed = h[:, :, 0, dx] ^ h[:, :, 1, dy] ^ h[:, :, 2, dz]
            index[:, nd:] = (hashed & k["mask"]) + k["hash_offsets"]
        rows = self.table.detach().numpy()[index]  # (N, L, 8, F)
        out = np.einsum("nlc,nlcf->nlf", weight, rows)
        return cast(np.ndarray, out.reshape(n, self.out_dim))

    def _numpy_constants(self) -> dict[str, Any]:
        """The buffers :meth:`lookup_numpy` needs, as numpy arrays (built once)."""
        if self._np_constants is None:
            nd = self.n_dense
            bit = np.arange(8)
            dx, dy, dz = bit & 1, (bit >> 1) & 1, (bit >> 2) & 1
            offsets = self._offsets.cpu().numpy()
            strides = self._dense_strides.cpu().numpy()  # (Ld, 3)
            corner = np.stack((dx, dy, dz), axis=1) @ strides.T  # (8, Ld)
            self._np_constants = {
                "scales": self._scales.cpu().numpy()[None, :, None],
                "max_cell": self._max_cell.cpu().numpy()[None, :, None],
                "dx": dx,
                "dy": dy,
                "dz": dz,
                "strides": strides,
                "dense_corner": (corner.T + offsets[:nd, None])[None],  # (1, Ld, 8)
                "primes": np.array(PRIMES, dtype=np.int64)[None, None, :, None],
                "mask": 2**self.log2_hashmap_size - 1,
                "hash_offsets": offsets[None, nd:, None],
                "offsets": np.ascontiguousarray(offsets, dtype=np.int64),
            }
        return self._np_constants

    # ----------------------------------------------------------------------------- backward

    def _accumulate(self, table: Tensor, index: Tensor, weight: Tensor, grad_out: Tensor) -> None:
        """Add this lookup's exact gradient into ``table.grad`` (the kept buffer when possible)."""
        n, levels, _ = index.shape
        feat = table.shape[1]
        g = grad_out.reshape(n, levels, feat).to(table.dtype)  # (N, L, F)

        buf = self._grad_buffer
        if (
            buf is None
            or buf.shape != table.shape
            or buf.device != table.device
            or buf.dtype != table.dtype
        ):
            buf = self._grad_buffer = torch.zeros_like(table)
            self._touched = []
        if table.grad is None:
            # The optimizer consumed the buffer and dropped it: clear what the last steps wrote.
            stale = self._touched
            self._touched = [index]
            target = buf
            table.grad = buf
        elif table.grad is buf:
            stale = []  # accumulating across several backward passes before a step
            self._touched.append(index)
            target = buf
        else:  # somebody else's gradient tensor: add into it exactly, leave our buffer alone
            stale = []
            target = table.grad
        self._last_index = index

        def level_job(level: int, _: object) -> None:
            lay = self.layouts[level]
            for old in stale:
                old_rows = old[:, level].reshape(-1)
                if old_rows.numel() * 4 > lay.rows:
                    target[lay.offset : lay.offset + lay.rows].zero_()
                    break
                target.index_fill_(0, old_rows, 0.0)
            rows = weight[:, level, :, None] * g[:, level, None, :]  # (N, 8, F)
            target.index_add_(0, index[:, level].reshape(-1), rows.reshape(-1, feat))

        _Scatter.run([(level, None) for level in range(levels)], level_job, table.device)

    def touched_rows(self) -> Tensor:
        """(K,) int64 sorted unique rows looked up by the latest backward pass (for lazy optimizers)."""
        if self._last_index is None:
            return torch.empty(0, dtype=torch.long, device=self.table.device)
        mark = torch.zeros(self.table.shape[0], dtype=torch.bool, device=self.table.device)
        mark[self._last_index.reshape(-1)] = True
        return mark.nonzero().squeeze(1)

    def release_buffers(self) -> None:
        """Drop the kept gradient buffer (it is as large as the table)."""
        if self.table.grad is self._grad_buffer:
            self.table.grad = None
        self._grad_buffer = None
        self._touched = []
        self._last_index = None

    def _apply(self, fn, recurse=True):  # type: ignore[no-untyped-def]
        # Moving the module (.to(device)) invalidates the buffer and the numpy constants.
        self.release_buffers()
        self._np_constants = None
        return super()._apply(fn, recurse)  # type: ignore[no-untyped-call]
