"""Optional tiny-cuda-nn backend of the hash-grid encoding (CUDA only).

``tinycudann`` is not a dependency: :func:`tcnn_available` says whether it can be used, and
:func:`topofield.field.model.build_encoding` falls back to the pure-PyTorch encoding with a logged
warning when it cannot. The two backends hash and lay out their tables differently, so a field
trained with one loads only with the same backend.
"""

from __future__ import annotations

import importlib.util
import logging
from typing import cast

import torch
from torch import Tensor, nn

__all__ = ["TcnnHashGridEncoding", "tcnn_available", "tcnn_unavailable_reason"]

logger = logging.getLogger(__name__)


def tcnn_unavailable_reason(device: torch.device) -> str | None:
    """Why the tcnn backend cannot run on ``device``, or None when it can."""
    if device.type != "cuda":
        return f"tiny-cuda-nn needs a CUDA device, got {device}"
    if not torch.cuda.is_available():
        return "CUDA is not available in this torch build"
    if importlib.util.find_spec("tinycudann") is None:
        return "the tinycudann package is not installed"
    return None


def tcnn_available(device: torch.device | str = "cuda") -> bool:
    return tcnn_unavailable_reason(torch.device(device)) is None


class TcnnHashGridEncoding(nn.Module):
    """tiny-cuda-nn ``HashGrid`` encoding with the same interface as ``HashGridEncoding``.

    Inputs ``(N, 3)`` in ``[0, 1]^3``, outputs ``(N, L * F)`` float32 (tcnn computes in fp16).
    """

    def __init__(
        self,
        levels: int,
        features_per_level: int,
        log2_hashmap_size: int,
        base_resolution: float,
        per_level_scale: float,
    ) -> None:
        super().__init__()
        import tinycudann as tcnn  # optional, CUDA only

        if features_per_level not in (1, 2, 4, 8):
            raise ValueError(
                f"tiny-cuda-nn supports 1, 2, 4 or 8 features per level, got {features_per_level}"
            )
        self.levels = levels
        self.features_per_level = features_per_level
        self.log2_hashmap_size = log2_hashmap_size
        self.base_resolution = float(base_resolution)
        self.per_level_scale = float(per_level_scale)
        self.encoding = tcnn.Encoding(
            n_input_dims=3,
            encoding_config={
                "otype": "HashGrid",
                "n_levels": levels,
                "n_features_per_level": features_per_level,
                "log2_hashmap_size": log2_hashmap_size,
                "base_resolution": base_resolution,
                "per_level_scale": per_level_scale,
            },
        )

    @property
    def out_dim(self) -> int:
        return self.levels * self.features_per_level

    def forward(self, x: Tensor) -> Tensor:
        return cast(Tensor, self.encoding(x.clamp(0.0, 1.0)).float())  # tinycudann is untyped
