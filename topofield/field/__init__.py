"""The field: hash-grid encoding, MLP + heads, the contrastive loss, and the trainer.

Paper: "Scene Neural Encoding" (multiresolution hash encoding + MLP heads) and "Training"
(masked, weighted symmetric contrastive loss).
"""

from __future__ import annotations

from topofield.field.encoding import HashGridEncoding
from topofield.field.loss import (
    ContrastiveLoss,
    HeadBatch,
    LinearHeadInput,
    LossOutput,
    contrastive_loss,
    dense_contrastive_loss,
)
from topofield.field.model import FieldConfig, TopoFieldModel, build_encoding
from topofield.field.train import (
    BF16_ENV,
    LazyRowAdam,
    TrainConfig,
    Trainer,
    TrainProgress,
    TrainResult,
    bf16_supported,
    get_preset,
    resolve_bf16,
    train_field,
)

__all__ = [
    "BF16_ENV",
    "ContrastiveLoss",
    "FieldConfig",
    "HashGridEncoding",
    "HeadBatch",
    "LazyRowAdam",
    "LinearHeadInput",
    "LossOutput",
    "TopoFieldModel",
    "TrainConfig",
    "TrainProgress",
    "TrainResult",
    "Trainer",
    "bf16_supported",
    "build_encoding",
    "contrastive_loss",
    "dense_contrastive_loss",
    "get_preset",
    "resolve_bf16",
    "train_field",
]
