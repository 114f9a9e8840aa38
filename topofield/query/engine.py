"""One object that answers every query about a trained scene."""

from __future__ import annotations

import inspect
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np
import torch

from topofield.errors import InputError
from topofield.perception.protocols import ImageEncoder, TextEncoder, check_images
from topofield.query.factored import HeadCosines, LabelSet
from topofield.query.index import QueryIndex
from topofield.query.inference import (
    InferenceConfig,
    ObjectPrediction,
    RegionPrediction,
    check_points,
    object_label_sets,
    object_scores,
    objects_from_cosines,
    region_scores,
    region_weights,
    regions_from_cosines,
)
from topofield.query.localize import Localization, LocalizeConfig, localize
from topofield.query.vocab import Vocabulary
from topofield.targets.types import Head

if TYPE_CHECKING:
    from topofield.field.model import TopoFieldModel

__all__ = ["QueryConfig", "SceneQuery", "embed_fn"]

EmbedFn = Callable[[np.ndarray], dict[str, np.ndarray]]

NUMPY_POINTS = 32
"""Fewer points than this take the numpy path (features and label cosines without torch ops):
a robot's one-point query pays call overhead, not arithmetic."""

HIDDEN_BATCH = 8192
"""Points per field evaluation of the hidden-feature inference path: its temporaries (the
(B, H) features, the (B, K') label product) stay a few MB, which the allocator reuses instead of
mapping fresh pages per batch (measured, 100k points on 2 cores: 8k per batch 390 ms, 64k
550 ms)."""


def embed_fn(model: TopoFieldModel) -> Callable[..., dict[str, np.ndarray]]:
    """A numpy-in, numpy-out embedding function of a field model (``heads``: a subset)."""

    def embed(points: np.ndarray, heads: list[str] | None = None) -> dict[str, np.ndarray]:
        names = [h for h in heads if h in model.head_names] if heads is not None else None
        return {k: v.cpu().numpy() for k, v in model.embed(points, heads=names).items()}

    return embed


@dataclass
class QueryConfig:
    """Query-time settings of a scene."""

    inference: InferenceConfig = field(default_factory=InferenceConfig)
    localize: LocalizeConfig = field(default_factory=LocalizeConfig)
    text_visual_weight: float = 0.5
    """Weight of the visual head for text queries when a CLIP text tower exists (semantic: 1)."""
    max_points: int = 100_000
    """Most points one inference call accepts."""
    batch_size: int = 65536
    """Points per field evaluation batch."""


class SceneQuery:
    """Position inference and text/image localization for one trained scene.

    Thread-safe: the field is evaluated under a lock (torch modules are not re-entrant across
    threads with autocast state), index reads need none.
    """

    def __init__(
        self,
        embed: EmbedFn,
        index: QueryIndex,
        vocab: Vocabulary,
        text_encoder: TextEncoder,
        image_encoder: ImageEncoder | None,
        config: QueryConfig | None = None,
        model: TopoFieldModel | None = None,
    ) -> None:
        """Args:
        embed: the field's embedding function (:func:`embed_fn`).
        index: the query index.
        vocab: the scene's vocabularies.
        text_encoder: encodes text queries (the semantic head's space).
        image_encoder: encodes image queries (the visual head's space), or None.
        config: query settings.
        model: the field itself; with it, region and object inference compute label cosines
            from the last hidden features (:mod:`topofield.query.factored`) instead of the
            head outputs (the same numbers, fewer operations).
        """
        # called with ``heads`` too when its signature has it (a plugin hook)
        self._embed: Callable[..., dict[str, np.ndarray]] = embed
        self.model = model
        self._cosines: dict[str, HeadCosines] = {}
        self.index = index
        self.vocab = vocab
        self.text_encoder = text_encoder
        self.image_encoder = image_encoder
        self.config = config or QueryConfig()
        self._lock = threading.Lock()
        try:
            self._takes_heads = "heads" in inspect.signature(embed).parameters
        except (TypeError, ValueError):
            self._takes_heads = False

    @property
    def region_labels(self) -> list[str]:
        return self.vocab.region_labels

    def embed(self, points: np.ndarray, heads: list[str] | None = None) -> dict[str, np.ndarray]:
        """Head outputs (normalised float32) of the field at (N, 3) world points (all heads, or
        only ``heads`` when the embedding function accepts that argument)."""
        pts = check_points(points, self.config.max_points)
        out: dict[str, list[np.ndarray]] = {}
        with self._lock:
            for s in range(0, len(pts), self.config.batch_size):
                chunk = pts[s : s + self.config.batch_size]
                res = (
                    self._embed(chunk, heads)
                    if heads is not None and self._takes_heads
                    else self._embed(chunk)
                )
                for k, v in res.items():
                    out.setdefault(k, []).append(v)
        return {k: np.concatenate(v) for k, v in out.items()}

    def _inference_heads(self) -> list[str]:
        heads = [Head.REGION.value, Head.SEMANTIC.value]
        if self.config.inference.visual_weight > 0:
            heads.append(Head.VISUAL.value)
        return heads

    def _label_sets(self, kind: str) -> list[LabelSet]:
        assert self.model is not None
        heads = [h for h in self._inference_heads() if h in self.model.head_names]
        if kind == "region":
            weights = region_weights(heads, self.vocab, self.config.inference)
            return [LabelSet(h, "region", self.vocab.region[h]) for h in weights]
        sets = object_label_sets(heads, self.vocab, self.config.inference)
        return [LabelSet(h, key, v) for key, (h, v) in sets.items()]

    def label_cosines(self, points: np.ndarray, kind: str) -> dict[str, np.ndarray]:
        """Cosines of the field's outputs at (N, 3) points with the labels that ``kind``
        (``region`` or ``object``) inference compares, from the hidden features; needs the
        model. Keys: the head (region) or the label-set key (object)."""
        if self.model is None:
            raise ValueError("label cosines need the field model")
        pts = check_points(points, self.config.max_points)
        with self._lock:  # only the cache: concurrent queries run the field side by side
            hc = self._cosines.get(kind)
            if hc is None:
                # linear heads (the hidden layout)
                heads = {
                    h: cast(torch.nn.Linear, self.model.heads[h]) for h in self.model.head_names
                }
                hc = self._cosines[kind] = HeadCosines(heads, self._label_sets(kind))
        if len(pts) < NUMPY_POINTS:
            h = self.model.features_numpy(pts)
            if h is not None:
                return {
                    (head if kind == "region" else name): v
                    for (head, name), v in hc.numpy(h).items()
                }
        # the hash grid for every point at once (the compiled kernel, on all threads), then
        # the MLP and the label product in batches that stay in the cache
        encoded = self.model.encode_compiled(pts) if len(pts) > HIDDEN_BATCH else None
        parts: dict[str, list[np.ndarray]] = {}
        device = self.model.device
        step = min(self.config.batch_size, HIDDEN_BATCH)
        with torch.no_grad():
            for s in range(0, len(pts), step):
                if encoded is not None:
                    hidden = self.model.mlp(torch.from_numpy(encoded[s : s + step]))
                else:
                    hidden = self.model.features(torch.from_numpy(pts[s : s + step]).to(device))
                for (head, name), v in hc(hidden).items():
                    parts.setdefault(head if kind == "region" else name, []).append(v)
        return {k: np.concatenate(v) if len(v) > 1 else v[0] for k, v in parts.items()}

    # RegionOracle protocol (topomap): scores over the region vocabulary
    def region_scores(self, points: np.ndarray) -> np.ndarray:
        return self.regions(points).scores

    def regions(self, points: np.ndarray) -> RegionPrediction:
        """Region of each point (paper: position attribute inference)."""
        if self.model is not None:
            cos = self.label_cosines(points, "region")
            return regions_from_cosines(cos, self.vocab, self.config.inference)
        return region_scores(
            self.embed(points, self._inference_heads()), self.vocab, self.config.inference
        )

    def objects(self, points: np.ndarray) -> ObjectPrediction:
        """Object label of each point (None = background)."""
        if self.model is not None:
            cos = self.label_cosines(points, "object")
            return objects_from_cosines(cos, self.vocab, self.config.inference)
        return object_scores(
            self.embed(points, self._inference_heads()), self.vocab, self.config.inference
        )

    def localize_text(
        self,
        text: str,
        top_k: int | None = None,
        with_heatmap: bool = False,
        within: np.ndarray | None = None,
    ) -> Localization:
        """Where in the scene is ``text`` (e.g. "sink in the bathroom")? ``within``: (M,) bool
        over the index's points, the only ones ranked (a named room's); None: all."""
        if not isinstance(text, str) or not text.strip():
            raise InputError("text query is empty")
        if len(text) > 1000:
            raise InputError("text query is longer than 1000 characters")
        queries: dict[str, tuple[float, np.ndarray]] = {}
        if self.index.has_head(Head.SEMANTIC.value):
            queries[Head.SEMANTIC.value] = (1.0, self.text_encoder.encode_texts([text])[0])
        enc = self.image_encoder
        if enc is not None and enc.supports_text and self.index.has_head(Head.VISUAL.value):
            queries[Head.VISUAL.value] = (
                self.config.text_visual_weight,
                # supports_text: the encoder is also a TextEncoder (protocols.ImageEncoder)
                cast("TextEncoder", enc).encode_texts([text])[0],
            )
        if not queries:
            raise InputError("this scene's field has no head that text can be compared with")
        return self._localize(queries, text, "text", top_k, with_heatmap, within)

    def localize_image(
        self, image: np.ndarray, top_k: int | None = None, with_heatmap: bool = False
    ) -> Localization:
        """Where was this view taken / what does it show? Visual head against the image."""
        if self.image_encoder is None or not self.index.has_head(Head.VISUAL.value):
            raise InputError("this scene has no visual head / image encoder for image queries")
        (img,) = check_images([image])
        vec = self.image_encoder.encode_images([img])[0]
        loc = self._localize(
            {Head.VISUAL.value: (1.0, vec)},
            f"image {img.shape[1]}x{img.shape[0]}",
            "image",
            top_k,
            with_heatmap,
        )
        votes: dict[str, float] = {}
        if self.index.region is not None:
            for c in loc.clusters:
                if c.region is not None:
                    votes[c.region] = votes.get(c.region, 0.0) + c.weight
        total = sum(votes.values())
        if total > 0:
            loc.region_scores = {
                k: v / total for k, v in sorted(votes.items(), key=lambda kv: -kv[1])
            }
            loc.view_region = next(iter(loc.region_scores))
        return loc

    def _localize(
        self,
        queries: dict[str, tuple[float, np.ndarray]],
        query: str,
        kind: str,
        top_k: int | None,
        with_heatmap: bool,
        within: np.ndarray | None = None,
    ) -> Localization:
        cfg = self.config.localize
        if top_k is not None:
            if not 1 <= top_k <= 10_000:
                raise InputError("top_k must be between 1 and 10000")
            cfg = LocalizeConfig(**{**cfg.__dict__, "top_k": int(top_k)})
        return localize(
            self.index, queries, self.vocab.region_labels, cfg, query, kind, with_heatmap, within
        )
