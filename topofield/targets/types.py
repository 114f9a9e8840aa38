"""The LOP target set: what the field is trained to reproduce at each sampled 3D point.

Kept small on purpose (docs/architecture.md, "Data flow": targets): a point stores an index into a table of unique
embeddings per head (one row per distinct image crop / view / text), not a copy of a 512-d vector.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from topofield.targets.budget import KeptSamples

__all__ = ["Head", "HeadTargets", "LOPTargets"]


class Head(StrEnum):
    """The field's output heads (paper: vision-language f_v, semantic f_s, plus region)."""

    VISUAL = "visual"
    """Image-encoder space: CLIP (or appearance) embedding of the object crop / whole view."""
    REGION = "region"
    """Text embedding of the point's region name (CLIP text when CLIP is used, else SBERT)."""
    SEMANTIC = "semantic"
    """Sentence embedding of "<label> in the <region>" (objects) or "<region>" (background)."""


@dataclass
class HeadTargets:
    """Targets of one head for N points."""

    table: np.ndarray
    """(U, D) float32, L2-normalised unique target embeddings."""
    index: np.ndarray
    """(N,) int32 row of ``table`` for each point."""
    weight: np.ndarray
    """(N,) float32 per-sample loss weight (visual: exp(-c * distance), semantic: confidence)."""
    label: np.ndarray
    """(N,) int64 label id; two samples with the same id are not negatives of each other."""
    texts: list[str] | None = None
    """For text heads, the text of each table row (same order as ``table``)."""

    def __post_init__(self) -> None:
        n = len(self.index)
        if self.table.ndim != 2:
            raise ValueError(f"table must be (U, D), got {self.table.shape}")
        for name in ("weight", "label"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} rows, index has {n}")
        if n and (self.index.min() < 0 or self.index.max() >= len(self.table)):
            raise ValueError("index points outside the table")
        if self.texts is not None and len(self.texts) != len(self.table):
            raise ValueError("texts must have one entry per table row")

    @property
    def dim(self) -> int:
        return int(self.table.shape[1])

    def subset(self, keep: np.ndarray) -> HeadTargets:
        return HeadTargets(
            self.table, self.index[keep], self.weight[keep], self.label[keep], self.texts
        )


@dataclass
class LOPTargets:
    """Per-point training samples of one scan."""

    xyz: np.ndarray
    """(N, 3) float32 world positions, metres."""
    heads: dict[str, HeadTargets]
    """Head name (a :class:`Head` value) -> its targets; a head absent here is not trained."""
    region_id: np.ndarray
    """(N,) int64 region id of each point from the layout (-1 outside)."""
    instance_id: np.ndarray
    """(N,) int64 instance id (0 = background)."""
    frame_index: np.ndarray
    """(N,) int32 frame the sample came from."""
    region_labels: list[str] = field(default_factory=list)
    """The region vocabulary (distinct region labels)."""
    object_labels: list[str] = field(default_factory=list)
    """The object vocabulary (distinct detected labels)."""
    mode: str = "topofield"
    """"topofield" (with layout) or "clipfield" (the baseline without it)."""
    kept: KeptSamples | None = field(default=None, compare=False, repr=False)
    """What the budget kept of the sampled pixels (set by the builder; None once subset,
    merged or loaded from a file)."""

    def __post_init__(self) -> None:
        n = len(self.xyz)
        if self.xyz.shape != (n, 3):
            raise ValueError(f"xyz must be (N, 3), got {self.xyz.shape}")
        for name, head in self.heads.items():
            if len(head.index) != n:
                raise ValueError(f"head {name} has {len(head.index)} samples, xyz has {n}")
        for name in ("region_id", "instance_id", "frame_index"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} rows, xyz has {n}")

    def __len__(self) -> int:
        return len(self.xyz)

    def subset(self, keep: np.ndarray) -> LOPTargets:
        """The samples selected by a boolean mask or index array."""
        return LOPTargets(
            xyz=self.xyz[keep],
            heads={k: h.subset(keep) for k, h in self.heads.items()},
            region_id=self.region_id[keep],
            instance_id=self.instance_id[keep],
            frame_index=self.frame_index[keep],
            region_labels=list(self.region_labels),
            object_labels=list(self.object_labels),
            mode=self.mode,
        )

    def head_dims(self) -> dict[str, int]:
        return {k: h.dim for k, h in self.heads.items()}

    def nbytes(self) -> int:
        total = (
            self.xyz.nbytes
            + self.region_id.nbytes
            + self.instance_id.nbytes
            + self.frame_index.nbytes
        )
        for h in self.heads.values():
            total += h.table.nbytes + h.index.nbytes + h.weight.nbytes + h.label.nbytes
        return total
