"""One object that answers every query about a trained scene."""

from __future__ import annotations

import inspect
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from topofield.errors import InputError
from topofield.perception.protocols import ImageEncoder, TextEncoder, check_images
from topofield.query.index import QueryIndex
from topofield.query.inference import (
    InferenceConfig,
    ObjectPrediction,
    RegionPrediction,
    check_points,
    object_scores,
    region_scores,
)
from topofield.query.localize import Localization, LocalizeConfig, localize
from topofield.query.vocab import Vocabulary
from topofield.targets.types import Head

if TYPE_CHECKING:
    from topofield.field.model import TopoFieldModel

__all__ = ["QueryConfig", "SceneQuery", "embed_fn"]

EmbedFn = Callable[[np.ndarray], dict[str, np.ndarray]]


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
    ) -> None:
        self._embed = embed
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

    # RegionOracle protocol (topomap): scores over the region vocabulary
    def region_scores(self, points: np.ndarray) -> np.ndarray:
        return self.regions(points).scores

    def regions(self, points: np.ndarray) -> RegionPrediction:
        """Region of each point (paper: position attribute inference)."""
        return region_scores(
            self.embed(points, self._inference_heads()), self.vocab, self.config.inference
        )

    def objects(self, points: np.ndarray) -> ObjectPrediction:
        """Object label of each point (None = background)."""
        return object_scores(
            self.embed(points, self._inference_heads()), self.vocab, self.config.inference
        )

    def localize_text(
        self, text: str, top_k: int | None = None, with_heatmap: bool = False
    ) -> Localization:
        """Where in the scene is ``text`` (e.g. "sink in the bathroom")?"""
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
                enc.encode_texts([text])[0],
            )  # type: ignore[attr-defined]
        if not queries:
            raise InputError("this scene's field has no head that text can be compared with")
        return self._localize(queries, text, "text", top_k, with_heatmap)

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
    ) -> Localization:
        cfg = self.config.localize
        if top_k is not None:
            if not 1 <= top_k <= 10_000:
                raise InputError("top_k must be between 1 and 10000")
            cfg = LocalizeConfig(**{**cfg.__dict__, "top_k": int(top_k)})
        return localize(
            self.index, queries, self.vocab.region_labels, cfg, query, kind, with_heatmap
        )
