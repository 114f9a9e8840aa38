"""A memoising wrapper for text encoders.

Training targets repeat a handful of strings ("sink in the kitchen", region names) across
millions of pixels, so each distinct string is encoded once: a batch looks every string up,
encodes only the distinct misses in one call to the wrapped encoder, and remembers them
(least recently used entries are evicted beyond ``max_entries``).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from topofield.errors import InputError
from topofield.perception.protocols import TextEncoder, check_texts

__all__ = ["CacheInfo", "CachedEncoderMixin", "CachedTextEncoder"]


class CacheInfo(NamedTuple):
    """Counters of a :class:`CachedTextEncoder` (as ``functools.lru_cache`` reports them)."""

    hits: int
    """Texts answered from the cache (including repeats within one batch)."""
    misses: int
    """Distinct texts that had to be encoded."""
    maxsize: int
    """``max_entries``."""
    currsize: int
    """Entries held now."""


class CachedTextEncoder:
    """A :class:`~topofield.perception.TextEncoder` that encodes each distinct string once.

    Same ``name`` and ``dim`` as the wrapped encoder, so cached and uncached vectors are
    interchangeable. Thread-safe: the table is guarded by a lock; the wrapped encoder runs
    outside it, so two threads missing the same string at once may both encode it (harmless).
    Returned arrays are fresh copies.
    """

    def __init__(self, encoder: TextEncoder, max_entries: int = 10_000) -> None:
        """``max_entries``: most strings kept (each costs ``4 * dim`` bytes, 1.5 kB at 384-d)."""
        if max_entries < 1:
            raise InputError(f"max_entries must be >= 1, got {max_entries}")
        self.encoder = encoder
        self.max_entries = int(max_entries)
        self._table: OrderedDict[str, np.ndarray] = OrderedDict()
        self._lock = threading.Lock()
        self._hits = 0
        self._misses = 0

    @property
    def name(self) -> str:
        return self.encoder.name

    @property
    def dim(self) -> int:
        return self.encoder.dim

    def encode_texts(self, texts: list[str]) -> np.ndarray:
        """``(len(texts), dim)`` float32 L2-normalised, identical to the wrapped encoder's."""
        texts = check_texts(texts)
        out = np.empty((len(texts), self.dim), dtype=np.float32)
        missing: dict[str, list[int]] = {}  # distinct miss -> rows, in first-seen order
        with self._lock:
            for i, t in enumerate(texts):
                row = self._table.get(t)
                if row is not None:
                    self._table.move_to_end(t)
                    out[i] = row
                    self._hits += 1
                elif t in missing:
                    missing[t].append(i)
                    self._hits += 1
                else:
                    missing[t] = [i]
                    self._misses += 1
        if not missing:
            return out
        new = list(missing)
        emb = np.asarray(self.encoder.encode_texts(new), dtype=np.float32)
        if emb.shape != (len(new), self.dim):
            raise RuntimeError(
                f"{self.name} returned {emb.shape} for {len(new)} texts, expected ({len(new)}, {self.dim})"
            )
        with self._lock:
            for t, vec in zip(new, emb, strict=True):
                out[missing[t]] = vec
                stored = vec.copy()
                stored.flags.writeable = False
                self._table[t] = stored
                self._table.move_to_end(t)
            while len(self._table) > self.max_entries:
                self._table.popitem(last=False)
        return out

    def cache_info(self) -> CacheInfo:
        """Hits, misses, capacity and size so far."""
        with self._lock:
            return CacheInfo(self._hits, self._misses, self.max_entries, len(self._table))

    def cache_clear(self) -> None:
        """Forget every entry and reset the counters."""
        with self._lock:
            self._table.clear()
            self._hits = self._misses = 0

    def __repr__(self) -> str:
        return f"CachedTextEncoder({self.encoder!r}, max_entries={self.max_entries})"


def cached(encoder: TextEncoder | None, max_entries: int = 10_000) -> CachedTextEncoder:
    """``encoder`` behind a :class:`CachedTextEncoder` (unchanged when it already is one);
    None gives the default sentence encoder (``get_text_encoder("sbert")``, cached)."""
    if encoder is None:
        from topofield.perception.registry import get_text_encoder

        encoder = get_text_encoder("sbert")
    if isinstance(encoder, CachedTextEncoder):
        return encoder
    return CachedTextEncoder(encoder, max_entries=max_entries)


class CachedEncoderMixin:
    """Base of the classes that embed texts with the encoder they were given: they set
    ``self._encoder`` (None: the default sentence encoder, loaded when a text first needs it)
    and embed through :attr:`encoder`, behind a :class:`CachedTextEncoder`."""

    _encoder: TextEncoder | None

    @property
    def encoder(self) -> TextEncoder:
        """The sentence encoder (loaded on first use when none was given), behind a cache."""
        if not isinstance(self._encoder, CachedTextEncoder):
            self._encoder = cached(self._encoder)
        return self._encoder

    def _embed(self, texts: Sequence[str]) -> np.ndarray:
        return self.encoder.encode_texts(list(texts))
