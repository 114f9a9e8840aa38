"""Text embeddings of the scene's vocabularies in every head's space.

Region inference compares the field's outputs with the region names embedded in the region head's
space (CLIP text or SBERT) and the semantic head's space (SBERT); object inference likewise with
object labels. Computed once per scene and stored in its bundle.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from topofield.errors import BundleError
from topofield.perception.protocols import TextEncoder
from topofield.targets.types import Head

__all__ = ["Vocabulary"]

_EMPTY = "empty"
"""Placeholder tensor of a vocabulary without embeddings (safetensors needs one tensor)."""


@dataclass
class Vocabulary:
    """Region and object names with their embeddings per head (rows L2-normalised)."""

    region_labels: list[str]
    object_labels: list[str]
    region: dict[str, np.ndarray] = field(default_factory=dict)
    """Head name -> (R, D) embeddings of the region names in that head's space."""
    object: dict[str, np.ndarray] = field(default_factory=dict)
    """Head name -> (O, D) embeddings of the object labels in that head's space."""
    object_in_region: np.ndarray | None = None
    """(O, R, D_semantic) embeddings of "<object> in the <region>" (Topo-Field prompts)."""
    prompt: str = "{label} in the {region}"

    @classmethod
    def build(
        cls,
        region_labels: list[str],
        object_labels: list[str],
        semantic: TextEncoder,
        region_text: TextEncoder | None,
        visual_text: TextEncoder | None,
        heads: list[str],
        prompt: str = "{label} in the {region}",
    ) -> Vocabulary:
        """Embed the names for each trained head.

        Args:
            semantic: the sentence encoder of the semantic head.
            region_text: the region head's text encoder (None when the field has no region head).
            visual_text: a text tower in the visual head's space (CLIP), or None.
            heads: the heads the field has.
        """
        voc = cls(list(region_labels), list(object_labels), prompt=prompt)
        sem = Head.SEMANTIC.value
        if sem in heads:
            if region_labels:
                voc.region[sem] = semantic.encode_texts(region_labels)
            if object_labels:
                voc.object[sem] = semantic.encode_texts(object_labels)
                if region_labels:
                    texts = [
                        prompt.format(label=o, region=r)
                        for o in object_labels
                        for r in region_labels
                    ]
                    voc.object_in_region = semantic.encode_texts(texts).reshape(
                        len(object_labels), len(region_labels), -1
                    )
        if Head.REGION.value in heads and region_text is not None and region_labels:
            voc.region[Head.REGION.value] = region_text.encode_texts(region_labels)
        if Head.VISUAL.value in heads and visual_text is not None:
            if region_labels:
                voc.region[Head.VISUAL.value] = visual_text.encode_texts(region_labels)
            if object_labels:
                voc.object[Head.VISUAL.value] = visual_text.encode_texts(object_labels)
        return voc

    def tensors(self) -> dict[str, np.ndarray]:
        out = {f"region.{k}": v for k, v in self.region.items()}
        out.update({f"object.{k}": v for k, v in self.object.items()})
        if self.object_in_region is not None:
            out["object_in_region"] = self.object_in_region
        return out

    def meta(self) -> dict[str, Any]:
        return {
            "region_labels": self.region_labels,
            "object_labels": self.object_labels,
            "prompt": self.prompt,
        }

    @classmethod
    def from_parts(cls, meta: dict[str, Any], tensors: dict[str, np.ndarray]) -> Vocabulary:
        voc = cls(
            list(meta["region_labels"]),
            list(meta["object_labels"]),
            prompt=str(meta.get("prompt", cls.prompt)),
        )
        for k, v in tensors.items():
            if k.startswith("region."):
                voc.region[k[len("region.") :]] = v
            elif k.startswith("object."):
                voc.object[k[len("object.") :]] = v
            elif k == "object_in_region":
                voc.object_in_region = v
        return voc

    def to_bytes(self) -> bytes:
        """safetensors: the embeddings as float32 tensors, labels and prompt in the metadata."""
        from safetensors.numpy import save

        tensors = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in self.tensors().items()}
        return save(
            tensors or {_EMPTY: np.zeros(1, np.float32)},
            metadata={"vocab": json.dumps(self.meta())},
        )

    @classmethod
    def from_bytes(cls, data: bytes) -> Vocabulary:
        """The inverse of :meth:`to_bytes`; raises :class:`BundleError` on unreadable data."""
        import safetensors
        from safetensors.numpy import load

        try:
            tensors = load(data)
            # safetensors.numpy.load does not return the metadata: read the header directly
            n = int.from_bytes(data[:8], "little")
            header = json.loads(data[8 : 8 + n])
            meta = json.loads(header["__metadata__"]["vocab"])
            tensors.pop(_EMPTY, None)
            return cls.from_parts(meta, tensors)
        except (KeyError, TypeError, ValueError, safetensors.SafetensorError) as exc:
            raise BundleError(f"cannot read the vocabulary ({exc})") from exc
