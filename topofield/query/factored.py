"""Position inference from the field's last hidden features, without the head outputs.

Every head of the field is linear: ``y = W h + b`` on the last hidden features ``h`` (width
``H``, 128 for the ``cpu`` preset) to ``D`` dims (384 for the sentence space). Inference only
needs the cosine of ``y`` with a few label embeddings ``v`` (the region names, the objects), and

    cos(y, v) = (v . y) / ||y|| = ((W^T v) . h + v . b) / ||W h + b||

The numerator is ``h`` against a precomputed ``(H, K)`` matrix for ``K`` labels. The norm too
comes from ``h`` alone: with ``W = Q R`` (thin QR, ``Q`` ``(D, H)`` orthonormal, ``R`` ``(H, H)``),
``||W h + b||^2 = ||R h + Q^T b||^2 + ||b||^2 - ||Q^T b||^2``. So one ``(N, H) x (H, K')``
matrix product (``K'`` = the labels of every head plus ``H`` per head for the norm) replaces
the ``(N, H) x (H, D)`` product per head and the ``(N, D) x (D, K)`` comparison after it — for
the ``cpu`` preset's region + semantic heads 2 x 384 x 128 + 2 x 384 x K multiply-adds per point
become 2 x 128 x 128 + 128 x K. The results equal the head outputs' cosines up to float32
rounding (tested to 1e-5). The same pull-back through the head is what the query index's
``hidden`` layout does for localization.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

__all__ = ["HeadCosines", "LabelSet"]


@dataclass(frozen=True)
class LabelSet:
    """Label embeddings to compare one head's output with."""

    head: str
    """The head whose output is compared."""
    name: str
    """What the labels are (``region``, ``object``, ``object_in_region``, ...)."""
    vectors: np.ndarray
    """(K, D) embeddings in the head's output space."""


class HeadCosines:
    """Cosines of linear heads' outputs with label sets, computed from hidden features.

    Built once per scene and query kind; :meth:`__call__` maps ``(N, H)`` hidden features to
    ``{(head, name): (N, K) float32 cosines}``.
    """

    def __init__(self, heads: Mapping[str, nn.Linear], labels: list[LabelSet]) -> None:
        if not labels:
            raise ValueError("no label sets to compare with")
        used = list(dict.fromkeys(ls.head for ls in labels))
        cols: list[Tensor] = []
        offsets: list[Tensor] = []
        self._slices: dict[tuple[str, str], tuple[str, int, int]] = {}
        self._norm: dict[str, tuple[int, int, float]] = {}
        pos = 0
        with torch.no_grad():
            for name in used:
                head = heads[name]
                w = head.weight.detach().double().cpu()  # (D, H)
                b = (
                    head.bias.detach().double().cpu()
                    if head.bias is not None
                    else torch.zeros(w.shape[0], dtype=torch.float64)
                )
                q, r = torch.linalg.qr(w)  # (D, H), (H, H)
                qb = q.T @ b  # (H,)
                residual = float(b @ b - qb @ qb)  # the part of b outside W's column space
                cols.append(r.T)  # h @ R^T = (R h)^T
                offsets.append(qb)
                self._norm[name] = (pos, pos + r.shape[0], max(residual, 0.0))
                pos += r.shape[0]
                for ls in labels:
                    if ls.head != name:
                        continue
                    v = torch.from_numpy(np.asarray(ls.vectors, dtype=np.float64))  # (K, D)
                    if v.ndim != 2 or v.shape[1] != w.shape[0]:
                        raise ValueError(
                            f"{ls.name} labels of head {name}: shape {tuple(v.shape)}, expected "
                            f"(K, {w.shape[0]})"
                        )
                    cols.append(w.T @ v.T)  # (H, K)
                    offsets.append(v @ b)  # (K,)
                    self._slices[(name, ls.name)] = (name, pos, pos + v.shape[0])
                    pos += v.shape[0]
        device = next(iter(heads.values())).weight.device
        self.matrix = torch.cat(cols, dim=1).float().contiguous().to(device)  # (H, K')
        self.offset = torch.cat(offsets).float().to(device)  # (K',)
        self.width = int(self.matrix.shape[0])
        self._matrix_np = self.matrix.cpu().numpy()
        self._offset_np = self.offset.cpu().numpy()

    @torch.no_grad()
    def __call__(self, hidden: Tensor) -> dict[tuple[str, str], np.ndarray]:
        """(N, H) hidden features -> ``{(head, name): (N, K) cosines}`` (float32 numpy)."""
        if hidden.ndim != 2 or hidden.shape[1] != self.width:
            raise ValueError(
                f"hidden features must be (N, {self.width}), got {tuple(hidden.shape)}"
            )
        z = torch.addmm(self.offset, hidden.float(), self.matrix)  # (N, K')
        inv = {}
        for name, (a, e, residual) in self._norm.items():
            norm = torch.linalg.vector_norm(z[:, a:e], dim=1)  # ||R h + Q^T b||, fused
            if residual:
                norm = torch.sqrt(norm.square_().add_(residual))
            inv[name] = norm.clamp_min_(1e-12).reciprocal_()[:, None]  # 1 / max(||y||, 1e-12)
        out: dict[tuple[str, str], np.ndarray] = {}
        for key, (name, a, e) in self._slices.items():
            out[key] = (z[:, a:e] * inv[name]).cpu().numpy()
        return out

    def numpy(self, hidden: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
        """:meth:`__call__` in numpy (a few points: no torch op overhead)."""
        if hidden.ndim != 2 or hidden.shape[1] != self.width:
            raise ValueError(f"hidden features must be (N, {self.width}), got {hidden.shape}")
        z = hidden.astype(np.float32, copy=False) @ self._matrix_np + self._offset_np
        inv = {}
        for name, (a, e, residual) in self._norm.items():
            sq = np.einsum("ij,ij->i", z[:, a:e], z[:, a:e]) + np.float32(residual)
            inv[name] = (1.0 / np.maximum(np.sqrt(sq), 1e-12))[:, None].astype(np.float32)
        return {key: z[:, a:e] * inv[name] for key, (name, a, e) in self._slices.items()}
