"""The query index: sampled scene points P* with cached, normalised head outputs.

Queries then cost one matrix-vector product per head over the index instead of evaluating the
field over the whole scene. Two caches hold the same cosine similarities:

- ``heads``: the normalised head outputs per head, fp16 on disk, bf16 in memory where the device
  computes bf16 natively, else fp16;
- ``hidden``: the field's last hidden features h (the input of every linear head) once, fp32,
  with each head's weight W, bias b and 1 / ||W h + b|| per point. A query q becomes
  s = ((W^T q) . h + q . b) / ||W h + b||: exactly the cosine similarity with the normalised head
  output, from a matrix of width W instead of one of width D per head (the ``cpu`` preset: 128
  against 384 + 350; 3x fewer bytes per point and every head for free).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np
import torch
import torch.nn.functional as F

from topofield.atomic_files import atomic_write_bytes
from topofield.errors import BundleError

if TYPE_CHECKING:
    from topofield.field.model import TopoFieldModel

__all__ = ["IndexConfig", "LinearHead", "QueryIndex", "resolve_cache", "voxel_thin"]

EmbedFn = Callable[[np.ndarray], dict[str, np.ndarray]]
"""(N, 3) world points -> head name -> (N, D) L2-normalised float32 outputs."""


@dataclass
class IndexConfig:
    """How P* is chosen and stored."""

    voxel_size: float = 0.08
    """Keep one training point per voxel of this size (metres). Measured on a default synthetic
    apartment (bundle sizes with the fp16 ``heads`` cache; the ``hidden`` cache halves them):
    0.06 m -> 70k points, 119 MB bundle; 0.08 m -> 40k points, 77 MB, the same text-query
    accuracy (1.0) and distance (0.005 m); 0.1 m -> 29k points, text accuracy 0.97."""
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
    takes 3.8 ms. Always fp16 on disk. (The ``hidden`` cache keeps its features fp32.)"""
    cache: str = "auto"
    """What the index caches per point: "heads" (each cached head's output), "hidden" (the
    MLP's hidden features, heads applied at query time), or "auto" = the one with fewer bytes per point (hidden fp32 against
    the cached heads in ``dtype``; the ``cpu`` preset: hidden 512 B against 1,468 B, the paper
    preset: heads). Measured on a 2-core AVX2 EPYC, 100k points: one text query's
    similarities take 2.6 ms from the hidden cache (128 x fp32, 51 MB, column-major MKL gemv)
    against 5.8 ms from the fp16 semantic head (384 x fp16, 77 MB)."""
    seed: int = 0


def _voxel_keys(vox: np.ndarray) -> np.ndarray:
    """One int64 per (N, 3) voxel coordinate row, equal where the rows are (a sort of one
    int64 column, not of rows: ~10x faster, and numpy sorts it without the GIL); the rows
    themselves when their span does not fit in an int64."""
    if len(vox) == 0:
        return vox
    lo = vox.min(axis=0)
    span = vox.max(axis=0) - lo + 1
    if float(np.prod(span.astype(np.float64))) >= 2.0**62:
        return vox
    rel = vox - lo
    keys: np.ndarray = (rel[:, 0] * span[1] + rel[:, 1]) * span[2] + rel[:, 2]
    return keys


def voxel_thin(points: np.ndarray, voxel_size: float, max_points: int, seed: int = 0) -> np.ndarray:
    """Indices of one point per occupied voxel (the first in a random order), at most max_points."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(points))
    vox = np.floor(points[order] / voxel_size).astype(np.int64)
    _, first = np.unique(_voxel_keys(vox), axis=0, return_index=True)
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


@dataclass
class LinearHead:
    """One linear head of the field, applied to the index's hidden features."""

    weight: torch.Tensor
    """(D, W) float32."""
    bias: torch.Tensor
    """(D,) float32."""
    inv_norm: torch.Tensor
    """(M,) float32: 1 / ||W h_i + b|| per indexed point."""


class QueryIndex:
    """Indexed points and their features per head (``features``), or the field's hidden
    features with the linear heads that map them (``hidden`` + ``linear``); see the module doc."""

    def __init__(
        self,
        points: np.ndarray,
        features: dict[str, torch.Tensor] | None = None,
        region: np.ndarray | None = None,
        device: str = "cpu",
        hidden: torch.Tensor | None = None,
        linear: dict[str, LinearHead] | None = None,
    ) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float32)  # (M, 3)
        self.features = features or {}  # head -> (M, D) torch, normalised
        self.region = region  # (M,) int16 predicted region label index, or None
        self.device = device
        self.linear = linear or {}
        # (W, M) float32, column-major per point: the gemv reads it as one contiguous stream
        self.hidden_t = hidden.float().t().contiguous() if hidden is not None else None
        if (self.hidden_t is None) != (not self.linear):
            raise ValueError("hidden features and linear heads come together")
        for name, f in self.features.items():
            if f.shape[0] != len(self.points):
                raise ValueError(f"head {name}: {f.shape[0]} rows for {len(self.points)} points")
        if self.hidden_t is not None:
            w, m = self.hidden_t.shape
            if m != len(self.points):
                raise ValueError(f"hidden features: {m} rows for {len(self.points)} points")
            for name, lh in self.linear.items():
                if (
                    lh.weight.ndim != 2
                    or lh.weight.shape[1] != w
                    or lh.bias.shape != (lh.weight.shape[0],)
                ):
                    raise ValueError(f"head {name}: weight {tuple(lh.weight.shape)} for width {w}")
                if lh.inv_norm.shape != (m,):
                    raise ValueError(f"head {name}: {lh.inv_norm.shape[0]} norms for {m} points")
            overlap = set(self.features) & set(self.linear)
            if overlap:
                raise ValueError(f"heads {sorted(overlap)} are given twice")

    def __len__(self) -> int:
        return len(self.points)

    @property
    def heads(self) -> list[str]:
        return [*self.features, *self.linear]

    def has_head(self, name: str) -> bool:
        return name in self.features or name in self.linear

    @property
    def cache(self) -> str:
        """What this index caches per point: "hidden" or "heads" (see :attr:`IndexConfig.cache`)."""
        return "hidden" if self.hidden_t is not None else "heads"

    @property
    def nbytes(self) -> int:
        n = self.points.nbytes + sum(f.numel() * f.element_size() for f in self.features.values())
        if self.hidden_t is not None:
            n += self.hidden_t.numel() * 4
            n += sum(
                (h.weight.numel() + h.bias.numel() + h.inv_norm.numel()) * 4
                for h in self.linear.values()
            )
        return n

    @classmethod
    def build(
        cls,
        embed: EmbedFn,
        candidates: np.ndarray,
        config: IndexConfig | None = None,
        region_fn: Callable[[dict[str, np.ndarray]], np.ndarray] | None = None,
        device: str = "cpu",
        batch: int = 65536,
        model: TopoFieldModel | None = None,
    ) -> QueryIndex:
        """Thin ``candidates`` (e.g. the training points), embed them, cache the outputs.

        With ``model`` (a :class:`~topofield.field.model.TopoFieldModel`) the ``hidden`` cache
        is available (see :class:`IndexConfig`); ``embed`` then serves only ``region_fn``."""
        config = config or IndexConfig()
        keep = voxel_thin(candidates, config.voxel_size, config.max_points, config.seed)
        pts = candidates[keep].astype(np.float32)
        dtype = resolve_dtype(config.dtype, device)
        cache = resolve_cache(config, model, dtype)
        if cache == "hidden":
            assert model is not None
            return cls._build_hidden(model, pts, config, region_fn, device, batch)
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

    @classmethod
    @torch.no_grad()
    def _build_hidden(
        cls,
        model: TopoFieldModel,
        pts: np.ndarray,
        config: IndexConfig,
        region_fn: Callable[[dict[str, np.ndarray]], np.ndarray] | None,
        device: str,
        batch: int,
    ) -> QueryIndex:
        heads = [h for h in model.head_names if h in config.heads]
        was_training = model.training
        model.eval()
        hidden: list[torch.Tensor] = []
        norms: dict[str, list[torch.Tensor]] = {h: [] for h in heads}
        regions: list[np.ndarray] = []
        mdev = model.device
        try:
            for s in range(0, len(pts), batch):
                x = torch.from_numpy(pts[s : s + batch]).to(mdev)
                with torch.autocast(device_type=mdev.type, enabled=False):
                    h = model.features(x).float()
                    outs = {n: model.heads[n](h) for n in model.head_names}
                hidden.append(h.to(device))
                for n in heads:
                    norms[n].append(outs[n].norm(dim=1).clamp_min(1e-12).to(device))
                if region_fn is not None:
                    feats = {n: F.normalize(o, dim=1).cpu().numpy() for n, o in outs.items()}
                    regions.append(region_fn(feats).astype(np.int16))
        finally:
            model.train(was_training)
        linear = {
            n: LinearHead(
                # the hidden cache has linear heads (resolve_cache)
                cast(torch.nn.Linear, model.heads[n])
                .weight.detach()
                .float()
                .to(device)
                .contiguous(),
                cast(torch.nn.Linear, model.heads[n]).bias.detach().float().to(device).contiguous(),
                1.0 / torch.cat(norms[n]),
            )
            for n in heads
        }
        region = np.concatenate(regions) if regions else None
        return cls(pts, None, region, device, torch.cat(hidden), linear)

    def similarity(self, head: str, query: np.ndarray) -> torch.Tensor:
        """(Q, M) float32 cosine similarities of Q normalised query vectors with every point."""
        if head in self.linear:
            lh = self.linear[head]
            q = torch.as_tensor(np.atleast_2d(query), dtype=torch.float32, device=lh.weight.device)
            qh = q @ lh.weight  # (Q, W): the query pulled back through the head
            qb = q @ lh.bias  # (Q,)
            assert self.hidden_t is not None
            if self.hidden_t.device.type == "cpu":
                # numpy's BLAS streams the (W, M) matrix with every core (measured on 2 AVX2
                # cores, 100k x 128: 1.8 ms, at the read bandwidth; torch's MKL gemv 2.5 ms);
                # the scaling stays in numpy too (torch's threads would wait on BLAS's)
                h = self.hidden_t.numpy()
                qn, bn = qh.numpy(), qb.numpy()
                out = (qn[0] @ h)[None, :] if len(qn) == 1 else qn @ h
                out += bn[:, None]
                out *= lh.inv_norm.numpy()
                return torch.from_numpy(out)
            s = qh @ self.hidden_t
            return s.add_(qb[:, None]).mul_(lh.inv_norm)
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
        if self.hidden_t is not None:
            tensors["hidden"] = self.hidden_t.t().contiguous().cpu()
            for k, lh in self.linear.items():
                tensors[f"linear.{k}.weight"] = lh.weight.contiguous().cpu()
                tensors[f"linear.{k}.bias"] = lh.bias.contiguous().cpu()
                tensors[f"linear.{k}.inv_norm"] = lh.inv_norm.contiguous().cpu()
        if self.region is not None:
            tensors["region"] = torch.from_numpy(self.region.astype(np.int16))
        fmt = "topofield-index-2" if self.hidden_t is not None else "topofield-index-1"
        return save(tensors, metadata={"heads": json.dumps(self.heads), "format": fmt})

    def save(self, path: str | Path) -> None:
        atomic_write_bytes(Path(path), self.to_bytes())

    @classmethod
    def from_bytes(cls, data: bytes, dtype: str = "auto", device: str = "cpu") -> QueryIndex:
        from safetensors import SafetensorError
        from safetensors.torch import load

        try:
            t = load(data)
            heads = [k[len("features.") :] for k in t if k.startswith("features.")]
            dt = resolve_dtype(dtype, device)
            feats = {h: t[f"features.{h}"].to(dt).to(device) for h in heads}
            linear = [
                k[len("linear.") : -len(".weight")]
                for k in t
                if k.startswith("linear.") and k.endswith(".weight")
            ]
            lin = {
                h: LinearHead(
                    t[f"linear.{h}.weight"].float().to(device),
                    t[f"linear.{h}.bias"].float().to(device),
                    t[f"linear.{h}.inv_norm"].float().to(device),
                )
                for h in linear
            }
            hidden = t["hidden"].to(device) if "hidden" in t else None
            region = t["region"].numpy().astype(np.int16) if "region" in t else None
            return cls(t["points"].numpy(), feats, region, device, hidden, lin or None)
        except (KeyError, ValueError, RuntimeError, SafetensorError) as exc:
            raise BundleError(f"cannot read the query index ({exc})") from exc

    @classmethod
    def load(cls, path: str | Path, dtype: str = "auto", device: str = "cpu") -> QueryIndex:
        return cls.from_bytes(Path(path).read_bytes(), dtype, device)


def resolve_cache(config: IndexConfig, model: TopoFieldModel | None, dtype: torch.dtype) -> str:
    """What an index of ``model`` caches under ``config`` (see :attr:`IndexConfig.cache`)."""
    if config.cache not in ("auto", "heads", "hidden"):
        raise ValueError(f"unknown index cache {config.cache!r}; known: auto, heads, hidden")
    if config.cache == "heads":
        return "heads"
    ok = model is not None and all(
        isinstance(model.heads[h], torch.nn.Linear) for h in model.head_names
    )
    if config.cache == "hidden":
        if not ok:
            raise ValueError("the hidden index cache needs the field model with linear heads")
        return "hidden"
    if not ok:
        return "heads"
    assert model is not None
    width = cast(torch.nn.Linear, model.heads[model.head_names[0]]).in_features  # ok: linear
    heads = [h for h in model.head_names if h in config.heads]
    head_bytes = sum(model.head_dims[h] for h in heads) * dtype.itemsize
    return "hidden" if width * 4 < head_bytes else "heads"
