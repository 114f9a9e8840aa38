"""Compiled CPU kernel of the hash-grid forward without gradients (numba).

The torch forward of :class:`~topofield.field.encoding.HashGridEncoding` builds the eight
corners' rows and weights of every level as tensors, then blends them with ``embedding_bag``:
about sixty elementwise passes over ``(L, N)`` arrays and one gather. This kernel does the same
arithmetic per point and level in registers (cell, weights, the hash, the eight-row blend) and
writes only the output: one pass over the points, the table rows gathered once. Points are
split in shares run on a small thread pool (the kernel releases the GIL), so concurrent callers
never share numba's own parallel runtime.

The arithmetic is the torch forward's: float32 ``x * scale + 0.5``, ``floor``, the cell clamped
to ``vertices - 2``, weights multiplied ``z * (y * x)``, dense rows ``x + y V + z V^2`` and
hashed rows ``(x p0 ^ y p1 ^ z p2) & (T - 1)`` plus the level's offset — so the indices and
weights are identical, and the blend differs only in its order of addition (a few float32 ulps;
tested against the torch forward).

numba is optional at run time: :func:`available` says whether it imported, and
``TOPOFIELD_KERNELS=off`` turns the kernel off (the torch forward is then used).
"""

from __future__ import annotations

import itertools
import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np

__all__ = ["CHUNK", "available", "hashgrid_forward", "warm_up"]

CHUNK = 8192
"""A size past which requests are worth splitting across threads (tests use it)."""
MIN_SHARE = 1024
"""The fewest points worth a thread of their own (~0.5 ms of work here; a hop costs ~50 us)."""

try:  # pragma: no cover - depends on the install
    import numba
    from numba import types
    from numba.extending import intrinsic

    _HAVE_NUMBA = True
except ImportError:  # pragma: no cover - every use of numba below is behind _HAVE_NUMBA
    _HAVE_NUMBA = False

_pool: ThreadPoolExecutor | None = None
_pool_workers = 0
_pool_lock = threading.Lock()


def available() -> bool:
    """Whether the compiled kernel is used (numba imported and ``TOPOFIELD_KERNELS`` not off)."""
    if not _HAVE_NUMBA:
        return False
    return os.environ.get("TOPOFIELD_KERNELS", "auto").strip().lower() not in ("off", "0", "no")


if _HAVE_NUMBA:
    # numba's typing contexts, types and llvmlite builders below have no annotations to give
    @intrinsic
    def _fma(typingctx, a, b, c):  # type: ignore[no-untyped-def]  # pragma: no cover
        """``a * b + c`` with one rounding (llvm.fma): embedding_bag's weighted sum is a chain
        of fused multiply-adds, so the kernel's blend is bit-identical to it."""
        sig = types.float32(types.float32, types.float32, types.float32)

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            return builder.fma(*args)

        return sig, codegen

    def _njit(fn: Callable[..., None]) -> Callable[..., None]:
        """numba.njit, cached on disk where numba finds a writable place (next to this file, or
        its user-wide cache directory); compiled afresh per process where it finds none (a
        read-only install without a home): never an import error."""
        try:
            return numba.njit(nogil=True, cache=True, boundscheck=False)(fn)
        except RuntimeError:  # "cannot cache function ...: no locator available"
            return numba.njit(nogil=True, cache=False, boundscheck=False)(fn)

    @_njit
    def _forward(  # pragma: no cover - compiled
        pts: np.ndarray,  # (N, 3) float32
        scales: np.ndarray,  # (L,) float32
        max_cell: np.ndarray,  # (L,) float32
        offsets: np.ndarray,  # (L,) int64
        strides: np.ndarray,  # (Ld, 3) int64, Ld = dense levels (a prefix)
        primes: np.ndarray,  # (3,) int64
        mask: np.int64,
        table: np.ndarray,  # (R, F) float32
        out: np.ndarray,  # (N, L * F) float32
    ) -> None:
        n = pts.shape[0]
        levels = scales.shape[0]
        nd = strides.shape[0]
        feat = table.shape[1]
        one = np.float32(1.0)
        half = np.float32(0.5)
        zero = np.float32(0.0)
        w = np.empty((3, 2), np.float32)
        ci = np.empty(3, np.int64)
        acc = np.empty(feat, np.float32)
        for i in range(n):
            for lev in range(levels):
                s = scales[lev]
                mc = max_cell[lev]
                for a in range(3):
                    v = pts[i, a]
                    v = min(max(v, zero), one)
                    p = v * s + half
                    c = min(np.float32(np.floor(p)), mc)
                    f = p - c
                    w[a, 0] = one - f
                    w[a, 1] = f
                    ci[a] = np.int64(c)
                for k in range(feat):
                    acc[k] = zero
                off = offsets[lev]
                for dz in range(2):
                    for dy in range(2):
                        wyx0 = w[1, dy] * w[0, 0]
                        wyx1 = w[1, dy] * w[0, 1]
                        for dx in range(2):
                            wt = w[2, dz] * (wyx1 if dx else wyx0)
                            if lev < nd:
                                row = (
                                    (ci[0] + dx) * strides[lev, 0]
                                    + (ci[1] + dy) * strides[lev, 1]
                                    + (ci[2] + dz) * strides[lev, 2]
                                    + off
                                )
                            else:
                                h = (
                                    ((ci[0] + dx) * primes[0])
                                    ^ ((ci[1] + dy) * primes[1])
                                    ^ ((ci[2] + dz) * primes[2])
                                )
                                row = (h & mask) + off
                            for k in range(feat):
                                # @intrinsic hides typingctx from calls; numba's stubs do not
                                acc[k] = _fma(wt, table[row, k], acc[k])  # type: ignore[call-arg]
                base = lev * feat
                for k in range(feat):
                    out[i, base + k] = acc[k]


def _get_pool(workers: int) -> ThreadPoolExecutor:
    global _pool, _pool_workers
    with _pool_lock:
        # only ever grows; an older, smaller pool is left to its callers (never shut down
        # under a caller that is submitting to it) and exits once it is unreferenced
        if _pool is None or _pool_workers < workers:
            _pool = ThreadPoolExecutor(workers, thread_name_prefix="hashgrid-kernel")
            _pool_workers = workers
        return _pool


def hashgrid_forward(
    pts: np.ndarray,
    scales: np.ndarray,
    max_cell: np.ndarray,
    offsets: np.ndarray,
    strides: np.ndarray,
    primes: np.ndarray,
    mask: int,
    table: np.ndarray,
    threads: int = 1,
) -> np.ndarray:
    """The hash-grid forward of ``(N, 3)`` float32 points in ``[0, 1]^3`` -> ``(N, L * F)``.

    ``threads`` > 1 splits the points in up to that many shares of at least :data:`MIN_SHARE`
    points, run on a thread pool (this thread takes the first)."""
    if not _HAVE_NUMBA:
        raise RuntimeError("the compiled hash-grid kernel needs numba")
    pts = np.ascontiguousarray(pts, dtype=np.float32)
    n = pts.shape[0]
    out = np.empty((n, scales.shape[0] * table.shape[1]), dtype=np.float32)
    args = (scales, max_cell, offsets, strides, primes, np.int64(mask), table)
    parts = min(threads, n // MIN_SHARE)
    if parts <= 1:
        _forward(pts, *args, out)
        return out
    # `parts` contiguous shares of about equal size, one per thread
    edges = [n * i // parts for i in range(parts + 1)]
    bounds = list(itertools.pairwise(edges))
    pool = _get_pool(threads)
    futures = [pool.submit(_forward, pts[a:b], *args, out[a:b]) for a, b in bounds[1:]]
    a, b = bounds[0]
    _forward(pts[a:b], *args, out[a:b])  # this thread takes the first share
    for fut in futures:
        fut.result()
    return out


def warm_up() -> bool:
    """Compile (or load from numba's cache) the kernel now, so the first query does not pay
    for it; returns whether the kernel is available."""
    if not available():
        return False
    hashgrid_forward(
        np.zeros((1, 3), np.float32),
        np.ones(1, np.float32),
        np.zeros(1, np.float32),
        np.zeros(1, np.int64),
        np.zeros((1, 3), np.int64),
        np.ones(3, np.int64),
        0,
        np.zeros((1, 1), np.float32),
    )
    return True
