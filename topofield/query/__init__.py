"""Queries of a trained field: position inference, text / image localization, the query index."""

from __future__ import annotations

from topofield.query.engine import QueryConfig, SceneQuery, embed_fn
from topofield.query.index import IndexConfig, QueryIndex
from topofield.query.inference import (
    InferenceConfig,
    ObjectPrediction,
    RegionPrediction,
    check_points,
)
from topofield.query.localize import Cluster, Heatmap, Localization, LocalizeConfig
from topofield.query.vocab import Vocabulary

__all__ = [
    "Cluster",
    "Heatmap",
    "IndexConfig",
    "InferenceConfig",
    "LocalizeConfig",
    "Localization",
    "ObjectPrediction",
    "QueryConfig",
    "QueryIndex",
    "RegionPrediction",
    "SceneQuery",
    "Vocabulary",
    "check_points",
    "embed_fn",
]
