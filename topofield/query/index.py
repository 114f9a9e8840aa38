"""The query index: sampled scene points P* with cached, normalised head outputs.

Queries then cost one matrix-vector product per head over the index instead of evaluating the
field over the whole scene. Features are stored fp16 on disk and held as bf16 in memory where
the device computes bf16 natively, else as fp16 (see :class:`IndexConfig`).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from topofield.errors import BundleError
from topofield.io import atomic_write_bytes

__all__ = ["IndexConfig", "QueryIndex", "voxel_thin"]

EmbedFn = Callable[[np.ndarray], dict[str, np.ndarray]]
"""(N, 3) world points -> head name -> (N, D) L2-normalised float32 outputs."""


@dataclass
class IndexConfig:
    """How P* is chosen and stored."""

    voxel_size: float = 0.08
    """Keep one training point per voxel of this size (metres). Measured on a default synthetic
    apartment: 0.06 m -> 70k points, 119 MB bundle; 0.08 m -> 40k points, 77 MB, the same
    text-query accuracy (1.0) and distance (0.005 m); 0.1 m -> 29k points, text accuracy 0.97."""
    heads: tuple[str, ...] = ("semantic", "visual")
    """Heads whose outputs are cached (text and image queries use these; region inference of
    indexed points is precomputed into ``region``, so the region head need not be stored)."""
    max_points: int = 200_000
    """Upper bound on indexed points (uniform subsample beyond it)."""
    dtype: str = "auto"
    """In-memory feature dtype: "bfloat16", "float16", "float32", or "auto" = bf16 where the
    device computes it natively (AVX512-BF16/AMX CPUs, GPUs), else fp16. Measured on a 2-core
    AVX2 EPYC, 100k x 384 matrix-vector product (``torch.mv``): fp16 6.0 ms, bf16 7.1 ms,
    fp32 12.8 ms (and twice the memory); one read of the fp16 matrix at the measured 20 GB/s
    takes 3.8 ms. Always fp16 on disk."""
    seed: int = 0


def voxel_thin(points: np.ndarray, voxel_size: float, max_points: int, seed: int = 0) -> np.ndarray:
    """Indices of one point per occupied voxel (the first in a random order), at most max_points."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(points))
    vox = np.floor(points[order] / voxel_size).astype(np.int64)
    _, first = np.unique(vox, axis=0, return_index=True)
    keep = np.sort(order[first])
    if len(keep) > max_points:
        keep = np.sort(rng.choice(keep, max_points, replace=False))
    return keep


_DTYPES = {"bfloat16": torch.bfloat16, "float16": torch.float16, "float32": torch.float32}


def resolve_dtype(name: str, device: str = "cpu") -> torch.dtype:
    """The torch dtype of a feature-dtype name ("auto" picks by the device, see IndexConfig)."""
    if name == "auto":
        from topofield.field.train import bf16_supported

        return torch.bfloat16 if bf16_supported(device) else torch.float16
    if name not in _DTYPES:
        raise ValueError(f"unknown index dtype {name!r}; known: auto, {', '.join(_DTYPES)}")
    return _DTYPES[name]


class QueryIndex:
    """Indexed points and their features per head."""

    def __init__(
        self,
        points: np.ndarray,
        features: dict[str, torch.Tensor],
        region: np.ndarray | None = None,
        device: str = "cpu",
    ) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float32)  # (M, 3)
        self.features = features  # head -> (M, D) torch, normalised
        self.region = region  # (M,) int16 predicted region label index, or None
        self.device = device
        for name, f in features.items():
            if f.shape[0] != len(self.points):
                raise ValueError(f"head {name}: {f.shape[0]} rows for {len(self.points)} points")

    def __len__(self) -> int:
        return len(self.points)

    @property
    def heads(self) -> list[str]:
        return list(self.features)

    @property
    def nbytes(self) -> int:
        return self.points.nbytes + sum(
            f.numel() * f.element_size() for f in self.features.values()
        )

    @classmethod
    def build(
        cls,
        embed: EmbedFn,
        candidates: np.ndarray,
        config: IndexConfig | None = None,
        region_fn: Callable[[dict[str, np.ndarray]], np.ndarray] | None = None,
        device: str = "cpu",
        batch: int = 65536,
    ) -> QueryIndex:
        """Thin ``candidates`` (e.g. the training points), embed them, cache the outputs."""
        config = config or IndexConfig()
        keep = voxel_thin(candidates, config.voxel_size, config.max_points, config.seed)
        pts = candidates[keep].astype(np.float32)
        dtype = resolve_dtype(config.dtype, device)
        chunks: dict[str, list[torch.Tensor]] = {}
        regions: list[np.ndarray] = []
        for s in range(0, len(pts), batch):
            feats = embed(pts[s : s + batch])
            for k, v in feats.items():
                if k not in config.heads:
                    continue
                chunks.setdefault(k, []).append(torch.from_numpy(np.ascontiguousarray(v)).to(dtype))
            if region_fn is not None:
                regions.append(region_fn(feats).astype(np.int16))
        features = {k: torch.cat(v).to(device) for k, v in chunks.items()}
        region = np.concatenate(regions) if regions else None
        return cls(pts, features, region, device)

    def similarity(self, head: str, query: np.ndarray) -> torch.Tensor:
        """(Q, M) float32 cosine similarities of Q normalised query vectors with every point."""
        f = self.features[head]
        q = torch.as_tensor(np.atleast_2d(query), dtype=f.dtype, device=f.device)
        if q.shape[0] == 1:  # one query: a matrix-vector product streams f once
            return torch.mv(f, q[0]).float()[None, :]
        return (q @ f.T).float()

    # --- io -----------------------------------------------------------------------------------
    def to_bytes(self) -> bytes:
        from safetensors.torch import save

        tensors = {"points": torch.from_numpy(self.points)}
        for k, v in self.features.items():
            tensors[f"features.{k}"] = v.to(torch.float16).contiguous().cpu()
        if self.region is not None:
            tensors["region"] = torch.from_numpy(self.region.astype(np.int16))
        return save(
            tensors, metadata={"heads": json.dumps(self.heads), "format": "topofield-index-1"}
        )

    def save(self, path: str | Path) -> None:
        atomic_write_bytes(Path(path), self.to_bytes())

    @classmethod
    def from_bytes(cls, data: bytes, dtype: str = "auto", device: str = "cpu") -> QueryIndex:
        from safetensors.torch import load

        try:
            t = load(data)
            heads = [k[len("features.") :] for k in t if k.startswith("features.")]
            dt = resolve_dtype(dtype, device)
            feats = {h: t[f"features.{h}"].to(dt).to(device) for h in heads}
            region = t["region"].numpy().astype(np.int16) if "region" in t else None
            return cls(t["points"].numpy(), feats, region, device)
        except (KeyError, ValueError, RuntimeError) as exc:
            raise BundleError(f"cannot read the query index ({exc})") from exc

    @classmethod
    def load(cls, path: str | Path, dtype: str = "auto", device: str = "cpu") -> QueryIndex:
        return cls.from_bytes(Path(path).read_bytes(), dtype, device)
