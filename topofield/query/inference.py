"""Position attribute inference (paper: "Position Attributes Inference").

For points P, the field's head outputs F(P) are compared by cosine similarity with the region
names embedded in the region head's space and in the semantic head's space; the two similarity
maps are fused with a weight (the paper's ablation of the vision-language / semantic weight).
Objects likewise, against the object vocabulary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from topofield.errors import InputError
from topofield.query.vocab import Vocabulary
from topofield.targets.types import Head

__all__ = [
    "InferenceConfig",
    "ObjectPrediction",
    "RegionPrediction",
    "check_points",
    "object_scores",
    "region_scores",
]


@dataclass
class InferenceConfig:
    """How head similarities are fused."""

    region_weight: float = 0.5
    """Weight of the region head's similarity (the rest goes to the semantic head) when the
    field has both; 1.0 = region head only, 0.0 = semantic head only."""
    visual_weight: float = 0.0
    """Weight of the visual head's similarity for region/object inference when a CLIP text
    tower exists (the weights are renormalised to sum to 1)."""
    temperature: float = 20.0
    """Softmax temperature turning fused similarities into per-region probabilities."""


@dataclass
class RegionPrediction:
    """Per point: region label index, label and probabilities over the region vocabulary."""

    index: np.ndarray
    """(N,) int64 index into ``labels``."""
    labels: list[str]
    """The region vocabulary."""
    scores: np.ndarray
    """(N, R) float32 fused cosine similarities."""
    probabilities: np.ndarray
    """(N, R) float32 softmax(temperature * scores)."""

    @property
    def label(self) -> list[str]:
        return [self.labels[i] for i in self.index]


@dataclass
class ObjectPrediction:
    """Per point: best object label (None = background / no object) and its score."""

    index: np.ndarray
    """(N,) int64 index into ``labels``, -1 for background."""
    labels: list[str]
    scores: np.ndarray
    """(N, O) float32 similarity to each object label."""
    background_score: np.ndarray
    """(N,) best similarity to a region name (what background points were trained to)."""

    @property
    def label(self) -> list[str | None]:
        return [self.labels[i] if i >= 0 else None for i in self.index]


def check_points(points: object, max_points: int | None = None) -> np.ndarray:
    """Validate query points: (N, 3) finite numbers -> float32 array."""
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"points must be numbers, shaped (N, 3): {exc}") from exc
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"points must have shape (N, 3), got {arr.shape}")
    if arr.shape[0] == 0:
        raise InputError("points is empty: send at least one (x, y, z)")
    if max_points is not None and arr.shape[0] > max_points:
        raise InputError(f"too many points: {arr.shape[0]} > {max_points}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise InputError(f"points must be finite: point {bad} is {arr[bad].tolist()}")
    return arr.astype(np.float32)


def _weights(heads: dict[str, np.ndarray], config: InferenceConfig) -> dict[str, float]:
    w: dict[str, float] = {}
    has_region = Head.REGION.value in heads
    has_sem = Head.SEMANTIC.value in heads
    if has_region and has_sem:
        w[Head.REGION.value] = config.region_weight
        w[Head.SEMANTIC.value] = 1.0 - config.region_weight
    elif has_region:
        w[Head.REGION.value] = 1.0
    elif has_sem:
        w[Head.SEMANTIC.value] = 1.0
    if Head.VISUAL.value in heads and config.visual_weight > 0:
        w[Head.VISUAL.value] = config.visual_weight
    total = sum(w.values())
    return {k: v / total for k, v in w.items() if v > 0} if total > 0 else {}


def region_scores(
    features: dict[str, np.ndarray], vocab: Vocabulary, config: InferenceConfig | None = None
) -> RegionPrediction:
    """Fused region similarities of points from their (normalised) head outputs.

    Args:
        features: head name -> (N, D) L2-normalised field outputs.
        vocab: the scene's vocabularies.
    """
    config = config or InferenceConfig()
    avail = {h: vocab.region[h] for h in features if h in vocab.region}
    weights = _weights(avail, config)
    if not weights:
        raise InputError("the field has no head that can be compared with region names")
    n = len(next(iter(features.values())))
    scores = np.zeros((n, len(vocab.region_labels)), dtype=np.float32)
    for head, w in weights.items():
        scores += w * (features[head].astype(np.float32) @ avail[head].T)
    z = config.temperature * (scores - scores.max(axis=1, keepdims=True))
    p = np.exp(z)
    p /= p.sum(axis=1, keepdims=True)
    return RegionPrediction(
        scores.argmax(axis=1).astype(np.int64),
        list(vocab.region_labels),
        scores,
        p.astype(np.float32),
    )


def object_scores(
    features: dict[str, np.ndarray], vocab: Vocabulary, config: InferenceConfig | None = None
) -> ObjectPrediction:
    """Best object label per point, or background when a region name explains it better.

    In Topo-Field mode the semantic head learned "<object> in the <region>", so an object's
    score is its best match over the regions; in CLIP-Field mode it learned "<object>".
    """
    config = config or InferenceConfig()
    if not vocab.object_labels:
        raise InputError("this scene has no object vocabulary")
    sem = features.get(Head.SEMANTIC.value)
    n = len(next(iter(features.values())))
    scores = np.zeros((n, len(vocab.object_labels)), dtype=np.float32)
    background = np.full(n, -np.inf, dtype=np.float32)
    used = 0.0
    if sem is not None:
        if vocab.object_in_region is not None:
            o, r, d = vocab.object_in_region.shape
            sim = sem.astype(np.float32) @ vocab.object_in_region.reshape(o * r, d).T  # (N, O*R)
            scores += sim.reshape(n, o, r).max(axis=2)
        else:
            scores += sem.astype(np.float32) @ vocab.object[Head.SEMANTIC.value].T
        if Head.SEMANTIC.value in vocab.region:
            background = (sem.astype(np.float32) @ vocab.region[Head.SEMANTIC.value].T).max(axis=1)
        used += 1.0
    vis = features.get(Head.VISUAL.value)
    if vis is not None and Head.VISUAL.value in vocab.object and config.visual_weight > 0:
        scores = scores * (1 - config.visual_weight) + config.visual_weight * (
            vis @ vocab.object[Head.VISUAL.value].T
        )
        used += 1.0
    if used == 0:
        raise InputError("the field has no head that can be compared with object labels")
    best = scores.argmax(axis=1)
    best_score = scores[np.arange(n), best]
    index = np.where(best_score >= background, best, -1).astype(np.int64)
    return ObjectPrediction(index, list(vocab.object_labels), scores, background)
