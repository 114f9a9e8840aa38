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
    "object_label_sets",
    "object_scores",
    "objects_from_cosines",
    "region_scores",
    "region_weights",
    "regions_from_cosines",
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


def region_weights(heads: object, vocab: Vocabulary, config: InferenceConfig) -> dict[str, float]:
    """The heads (of those in ``heads``) region inference compares, with their fusion weights;
    raises :class:`InputError` when none can be compared with region names."""
    avail = {h: vocab.region[h] for h in heads if h in vocab.region}  # type: ignore[attr-defined]
    weights = _weights(avail, config)
    if not weights:
        raise InputError("the field has no head that can be compared with region names")
    return weights


def region_scores(
    features: dict[str, np.ndarray], vocab: Vocabulary, config: InferenceConfig | None = None
) -> RegionPrediction:
    """Fused region similarities of points from their (normalised) head outputs.

    Args:
        features: head name -> (N, D) L2-normalised field outputs.
        vocab: the scene's vocabularies.
    """
    config = config or InferenceConfig()
    weights = region_weights(features, vocab, config)
    cosines = {h: features[h].astype(np.float32) @ vocab.region[h].T for h in weights}
    return regions_from_cosines(cosines, vocab, config)


def regions_from_cosines(
    cosines: dict[str, np.ndarray], vocab: Vocabulary, config: InferenceConfig | None = None
) -> RegionPrediction:
    """The region prediction from each compared head's (N, R) cosines with the region names."""
    config = config or InferenceConfig()
    weights = region_weights(cosines, vocab, config)
    n = len(next(iter(cosines.values())))
    scores = np.zeros((n, len(vocab.region_labels)), dtype=np.float32)
    for head, w in weights.items():
        scores += w * cosines[head]
    z = config.temperature * (scores - scores.max(axis=1, keepdims=True))
    p = np.exp(z)
    p /= p.sum(axis=1, keepdims=True)
    return RegionPrediction(
        scores.argmax(axis=1).astype(np.int64),
        list(vocab.region_labels),
        scores,
        p.astype(np.float32),
    )


def object_label_sets(
    heads: object, vocab: Vocabulary, config: InferenceConfig
) -> dict[str, tuple[str, np.ndarray]]:
    """What object inference compares: key -> (head, (K, D) label embeddings). Keys:
    ``object`` (semantic head: "<object> in the <region>" as (O*R) rows in Topo-Field mode,
    "<object>" otherwise), ``background`` (semantic head: the region names), ``visual`` (the
    visual head against the object labels, when it is weighted)."""
    if not vocab.object_labels:
        raise InputError("this scene has no object vocabulary")
    sem, vis = Head.SEMANTIC.value, Head.VISUAL.value
    out: dict[str, tuple[str, np.ndarray]] = {}
    if sem in heads:  # type: ignore[operator]
        if vocab.object_in_region is not None:
            o, r, d = vocab.object_in_region.shape
            out["object"] = (sem, vocab.object_in_region.reshape(o * r, d))
        else:
            out["object"] = (sem, vocab.object[sem])
        if sem in vocab.region:
            out["background"] = (sem, vocab.region[sem])
    if vis in heads and vis in vocab.object and config.visual_weight > 0:  # type: ignore[operator]
        out["visual"] = (vis, vocab.object[vis])
    if not out or ("object" not in out and "visual" not in out):
        raise InputError("the field has no head that can be compared with object labels")
    return out


def object_scores(
    features: dict[str, np.ndarray], vocab: Vocabulary, config: InferenceConfig | None = None
) -> ObjectPrediction:
    """Best object label per point, or background when a region name explains it better.

    In Topo-Field mode the semantic head learned "<object> in the <region>", so an object's
    score is its best match over the regions; in CLIP-Field mode it learned "<object>".
    """
    config = config or InferenceConfig()
    sets = object_label_sets(features, vocab, config)
    cosines = {k: features[h].astype(np.float32) @ v.T for k, (h, v) in sets.items()}
    return objects_from_cosines(cosines, vocab, config)


def objects_from_cosines(
    cosines: dict[str, np.ndarray], vocab: Vocabulary, config: InferenceConfig | None = None
) -> ObjectPrediction:
    """The object prediction from the cosines of :func:`object_label_sets`' keys."""
    config = config or InferenceConfig()
    n = len(next(iter(cosines.values())))
    scores = np.zeros((n, len(vocab.object_labels)), dtype=np.float32)
    background = np.full(n, -np.inf, dtype=np.float32)
    if "object" in cosines:
        sim = cosines["object"]
        if vocab.object_in_region is not None:
            o, r, _ = vocab.object_in_region.shape
            sim = sim.reshape(n, o, r).max(axis=2)
        scores += sim
        if "background" in cosines:
            background = cosines["background"].max(axis=1)
    if "visual" in cosines:
        scores = scores * (1 - config.visual_weight) + config.visual_weight * cosines["visual"]
    best = scores.argmax(axis=1)
    best_score = scores[np.arange(n), best]
    index = np.where(best_score >= background, best, -1).astype(np.int64)
    return ObjectPrediction(index, list(vocab.object_labels), scores, background)
