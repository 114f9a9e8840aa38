"""The targets' memory budget: a stratified reservoir over the sampled pixels (issue 27, item 4).

A scan of thousands of frames samples tens of millions of pixels; holding all of them (and the
arrays made from them) is what made a build's memory grow with the scan. The builder streams
the frames' samples through :class:`SampleReservoir`, which keeps at most
``TargetConfig.max_points`` of them, chosen so that:

- every region keeps its share: the budget is split over the regions max-min fairly (water
  filling: a region with fewer samples than the level keeps all of them, the others are cut to
  the level), so a room seen in few frames keeps what it has while a room the camera lingered
  in gives up its repeats;
- every object keeps its first ``TargetConfig.min_object_points`` samples (by random key)
  whatever its region's level, so an object seen in few frames is not thinned away;
- within a region the kept samples are a uniform random subset (the smallest random keys),
  so objects and background keep their proportions there.

Each sample gets a random key when it is offered. The kept set is *the same whatever the
moment of each compaction*: a region's level only falls as samples arrive and a sample's rank
among its region's keys only rises, so a sample dropped once would be dropped at the end too.
The result depends only on the seed, the samples and the budget, and a scan whose samples fit
the budget keeps every sample in its order (the targets are exactly those of an unbounded
build).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["KeptSamples", "SampleReservoir", "water_level"]


def water_level(counts: np.ndarray, budget: int) -> int | None:
    """The largest integer level q with ``sum(min(counts, q)) <= budget``; None when every
    count fits (``sum(counts) <= budget``: no cut)."""
    c = np.sort(np.asarray(counts, dtype=np.int64))
    if int(c.sum()) <= budget:
        return None
    budget = max(0, int(budget))
    n = len(c)
    prefix = np.concatenate([[0], np.cumsum(c)])
    totals = prefix[:-1] + (n - np.arange(n)) * c  # the kept total at q = c[k]
    k = int(np.flatnonzero(totals > budget)[0])
    return int((budget - prefix[k]) // (n - k))


def _ranks(group: np.ndarray, key: np.ndarray) -> np.ndarray:
    """(N,) the rank of each sample's key among the samples of its group (0 = smallest)."""
    order = np.lexsort((key, group))
    g = group[order]
    starts = np.searchsorted(g, g, side="left")
    ranks = np.empty(len(group), dtype=np.int64)
    ranks[order] = np.arange(len(group)) - starts
    return ranks


@dataclass
class KeptSamples:
    """What the budget kept of the sampled pixels: totals and per region."""

    max_points: int | None
    """The budget (None: unbounded)."""
    sampled: int
    """Pixels sampled from the frames."""
    kept: int
    """Samples kept (the targets before any voxel merge)."""
    per_region: dict[int, tuple[int, int]] = field(default_factory=dict)
    """Region id (-1: outside every region) -> (kept, sampled)."""
    objects: int = 0
    """Objects (instance ids) among the samples."""

    @property
    def complete(self) -> bool:
        """Every sampled pixel was kept."""
        return self.kept == self.sampled

    def to_dict(self, region_names: dict[int, str] | None = None) -> dict[str, Any]:
        """JSON form for a build's metrics; regions by ``region_names`` where given."""
        names = region_names or {}
        return {
            "max_points": self.max_points,
            "sampled": self.sampled,
            "kept": self.kept,
            "objects": self.objects,
            "per_region": {
                names.get(rid, str(rid)): {"kept": k, "sampled": s}
                for rid, (k, s) in sorted(self.per_region.items())
            },
        }

    def to_text(self) -> str:
        """One line: "kept 2.0 M of 9.1 M samples (budget 2.0 M), per region ..."."""

        def m(n: int) -> str:
            return f"{n / 1e6:.1f} M" if n >= 100_000 else str(n)

        budget = "no budget" if self.max_points is None else f"budget {m(self.max_points)}"
        least = min(
            ((k / s, rid) for rid, (k, s) in self.per_region.items() if s), default=(1.0, -1)
        )
        return (
            f"kept {m(self.kept)} of {m(self.sampled)} samples ({budget}); "
            f"{len(self.per_region)} regions, least kept share {least[0]:.2f} (region {least[1]})"
        )


class SampleReservoir:
    """A stratified reservoir of per-pixel samples (see the module doc).

    The caller offers each frame's samples (:meth:`offer`: their region and instance ids, in
    order) and keeps them in its own buffers; when :meth:`due` says so it compacts them with
    the mask :meth:`keep` returns, and once more at the end."""

    def __init__(self, max_points: int | None, min_object_points: int = 0, seed: int = 0) -> None:
        if max_points is not None and max_points < 1:
            raise ValueError("max_points must be >= 1 (or None: no budget)")
        self.max_points = max_points
        self.min_object_points = max(0, int(min_object_points))
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 27]))
        self._keys: list[np.ndarray] = []
        self._region: list[np.ndarray] = []
        self._object: list[np.ndarray] = []
        self.buffered = 0
        """Samples offered and not dropped yet."""
        self.seen_region: dict[int, int] = {}
        """Region id -> samples offered so far."""
        self.seen_object: dict[int, int] = {}
        """Instance id (> 0) -> samples offered so far."""

    @property
    def sampled(self) -> int:
        return sum(self.seen_region.values())

    def offer(self, region_id: np.ndarray, instance_id: np.ndarray) -> None:
        """Count a frame's (n,) samples and draw their keys (only when there is a budget)."""
        for counts, ids in ((self.seen_region, region_id), (self.seen_object, instance_id)):
            u, c = np.unique(ids, return_counts=True)
            for i, k in zip(u.tolist(), c.tolist(), strict=True):
                if counts is self.seen_region or i > 0:
                    counts[i] = counts.get(i, 0) + k
        self.buffered += len(region_id)
        if self.max_points is None:
            return
        self._keys.append(self._rng.random(len(region_id)))
        self._region.append(np.asarray(region_id, dtype=np.int64))
        self._object.append(np.asarray(instance_id, dtype=np.int64))

    def due(self) -> bool:
        """Whether the buffered samples have grown past twice the budget (time to compact)."""
        return self.max_points is not None and self.buffered > 2 * self.max_points

    def keep(self) -> np.ndarray | None:
        """The (buffered,) mask of the buffered samples to keep, in offer order; the
        reservoir forgets the dropped ones. None when nothing is dropped (everything fits)."""
        if self.max_points is None or self.sampled <= self.max_points:
            return None
        key = np.concatenate(self._keys)
        region = np.concatenate(self._region)
        obj = np.concatenate(self._object)
        floor = self.min_object_points
        floors = sum(min(c, floor) for c in self.seen_object.values())
        level = water_level(np.array(list(self.seen_region.values())), self.max_points - floors)
        mask = np.ones(len(key), dtype=bool)
        if level is not None:
            mask = _ranks(region, key) < level
            if floor > 0:
                is_obj = obj > 0
                mask[is_obj] |= _ranks(obj[is_obj], key[is_obj]) < floor
        self._keys, self._region, self._object = [key[mask]], [region[mask]], [obj[mask]]
        self.buffered = int(mask.sum())
        return mask

    def report(self, kept_region_id: np.ndarray) -> KeptSamples:
        """What was kept, given the kept samples' region ids."""
        u, c = np.unique(kept_region_id, return_counts=True)
        kept = dict(zip(u.tolist(), c.tolist(), strict=True))
        return KeptSamples(
            max_points=self.max_points,
            sampled=self.sampled,
            kept=len(kept_region_id),
            per_region={r: (kept.get(r, 0), s) for r, s in self.seen_region.items()},
            objects=len(self.seen_object),
        )
