"""The masked, weighted, symmetric contrastive loss of Topo-Field (paper Sec. "Training").

Per head, over a batch of B points with predicted embeddings ``f`` and target embeddings ``e``:

    Sim = tau * f_hat @ e_hat^T                                   (B, B), cosine similarities
    L   = mean_i  w_i * ( H_row(Sim)_i + H_col(Sim)_i )

where ``H_row`` is the cross-entropy of row i against its diagonal entry (point i should pick its own
target among the batch's targets) and ``H_col`` the same for column i (target i should pick point i).
Pairs ``(i, j)`` whose label ids are equal are not negatives of each other: their logits are
masked to ``-inf``, except the diagonal. ``tau`` is a learned temperature, ``exp`` of a parameter,
clamped at 100 (CLIP). The total loss is the sum over heads.

Targets are indices into a small table of unique embeddings, so the B x B matrix has few distinct
columns. :func:`contrastive_loss` computes exactly the same value without building it: columns
that share a (target row, label) pair share their logits and masks, so each row's log-sum-exp is
taken over those pairs with a ``log(count)`` offset, and each column's over the rows, per pair.
The cost is O(B * P) for P distinct pairs (typically tens to hundreds) instead of O(B^2).
:func:`dense_contrastive_loss` is the literal B x B formulation, kept as the reference.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = [
    "ContrastiveLoss",
    "HeadBatch",
    "LinearHeadInput",
    "LossOutput",
    "contrastive_loss",
    "dense_contrastive_loss",
]

# A finite stand-in for an empty log-sum-exp: exp(-1e4) is exactly 0 next to any logit in
# [-100, 100], and unlike -inf it keeps gradients finite when every entry of a column is masked.
_EMPTY_LSE = -1.0e4


@dataclass
class LinearHeadInput:
    """A linear head's prediction ``f = features @ weight.T + bias``, left unevaluated.

    The loss needs only cosines between ``f`` and a few target rows ``e``; for a linear head
    ``f . e = features . (weight.T e) + bias . e`` and ``|f|^2 = h G h + 2 h . (weight.T bias) + |bias|^2``
    with the Gram matrix ``G = weight.T weight``. When the head's input width W is below its output
    dim D this avoids the (B, D) prediction and its normalisation entirely: O(B W (U + W)) instead
    of O(B D (W + U)). The value is the same up to rounding.
    """

    features: Tensor
    """(B, W) input of the head (the MLP's last hidden layer)."""
    weight: Tensor
    """(D, W) the head's weight."""
    bias: Tensor | None
    """(D,) the head's bias."""

    @property
    def shape(self) -> tuple[int, int]:
        return (self.features.shape[0], self.weight.shape[0])

    def evaluate(self) -> Tensor:
        """(B, D) the prediction itself."""
        f = self.features.float() @ self.weight.float().T
        return f if self.bias is None else f + self.bias.float()


def _cosines(pred: Tensor | LinearHeadInput, e: Tensor) -> Tensor:
    """(B, U) cosine similarities between the predictions and unit rows ``e`` (U, D)."""
    if isinstance(pred, Tensor):
        return F.normalize(pred.float(), dim=-1) @ e.T
    h = pred.features.float()  # (B, W)
    w = pred.weight.float()  # (D, W)
    proj = e @ w  # (U, W)
    dot = h @ proj.T  # (B, U)
    sq = ((h @ (w.T @ w)) * h).sum(1)  # (B,)
    if pred.bias is not None:
        bias = pred.bias.float()
        dot = dot + (e @ bias)[None, :]
        sq = sq + 2.0 * (h @ (w.T @ bias)) + bias.dot(bias)
    # F.normalize's eps: |f| is clamped at 1e-12.
    return dot / sq.clamp(min=1e-24).sqrt()[:, None]


def _prepare(
    pred: Tensor | LinearHeadInput,
    table: Tensor,
    index: Tensor,
    label: Tensor | None,
    weight: Tensor | None,
) -> tuple[Tensor | LinearHeadInput, Tensor, Tensor, Tensor | None, Tensor]:
    if len(pred.shape) != 2:
        raise ValueError(f"pred must be (B, D), got {tuple(pred.shape)}")
    b = pred.shape[0]
    device = pred.features.device if isinstance(pred, LinearHeadInput) else pred.device
    if table.ndim != 2 or table.shape[1] != pred.shape[1]:
        raise ValueError(f"table must be (U, {pred.shape[1]}), got {tuple(table.shape)}")
    index = index.reshape(-1).long()
    if index.shape[0] != b:
        raise ValueError(f"index has {index.shape[0]} rows, pred has {b}")
    if label is not None:
        label = label.reshape(-1).long()
        if label.shape[0] != b:
            raise ValueError(f"label has {label.shape[0]} rows, pred has {b}")
    if weight is None:
        weight = torch.ones(b, dtype=torch.float32, device=device)
    weight = weight.reshape(-1).float()
    if weight.shape[0] != b:
        raise ValueError(f"weight has {weight.shape[0]} rows, pred has {b}")
    return pred, table, index, label, weight


def contrastive_loss(
    pred: Tensor | LinearHeadInput,
    table: Tensor,
    index: Tensor,
    label: Tensor | None,
    weight: Tensor | None,
    temperature: Tensor | float,
    reduction: Literal["mean", "none"] = "mean",
    implementation: Literal["grouped", "dense"] = "grouped",
) -> Tensor:
    """Masked, weighted symmetric contrastive loss, grouped by distinct targets (exact).

    Args:
        pred: (B, D) predicted embeddings (normalised here), or a :class:`LinearHeadInput`.
        table: (U, D) target embeddings (normalised here); the target of point i is
            ``table[index[i]]``. Pass per-sample targets as ``table`` with ``index = arange(B)``.
        index: (B,) int rows of ``table``.
        label: (B,) int label ids; pairs with equal ids are not negatives of each other.
            None: no masking (plain CLIP loss, every other sample is a negative).
        weight: (B,) per-sample weights (None: all 1).
        temperature: tau, a scalar (tensor for a learned one).
        reduction: "mean" over the batch, or "none" for the (B,) per-sample terms.
        implementation: "grouped" (O(B * P), see the module docstring) or "dense" (the literal
            B x B matrix, :func:`dense_contrastive_loss`).

    Returns:
        The scalar loss (or (B,) terms), equal to :func:`dense_contrastive_loss` up to rounding.
    """
    if implementation not in ("grouped", "dense"):
        raise ValueError(f"implementation must be 'grouped' or 'dense', got {implementation!r}")
    f, table, index, label, weight = _prepare(pred, table, index, label, weight)
    if implementation == "dense":
        terms = _dense_terms(_similarities(f, table, index, temperature), label)
    else:
        used, inv = torch.unique(index, return_inverse=True)  # (U_b,), (B,)
        terms = _grouped_terms(_similarities(f, table, used, temperature), inv, label)
    terms = weight * terms  # (B,)
    return terms.mean() if reduction == "mean" else terms


def _similarities(
    f: Tensor | LinearHeadInput, table: Tensor, rows: Tensor, temperature: Tensor | float
) -> Tensor:
    """(B, len(rows)) ``temperature`` x the cosines between the predictions and ``table[rows]``."""
    return temperature * _cosines(f, F.normalize(table[rows].float(), dim=-1))


def _grouped_terms(sim: Tensor, inv: Tensor, label: Tensor | None) -> Tensor:
    """(B,) unweighted per-sample terms from ``sim`` (B, U_b), the logits of the batch's distinct
    targets (point i's target is column ``inv[i]``), grouped by (target, label) pairs."""
    diag = sim.gather(1, inv[:, None]).squeeze(1)  # (B,); Sim[i, j] == sim[i, inv[j]]

    if label is None:
        counts = torch.bincount(inv, minlength=sim.shape[1]).to(
            sim.dtype
        )  # (U_b,) columns per target
        row_lse = torch.logsumexp(sim + counts.log(), dim=1)  # (B,)
        col_lse = torch.logsumexp(sim, dim=0)[inv]  # (B,)
    else:
        labels, lab_inv = torch.unique(label, return_inverse=True)  # (L_b,), (B,)
        n_lab = len(labels)
        keys, pair_inv, counts = torch.unique(
            inv * n_lab + lab_inv, return_inverse=True, return_counts=True
        )
        pair_row, pair_lab = keys // n_lab, keys % n_lab  # (P,), (P,)
        sim_p = sim[:, pair_row]  # (B, P): the logit of any column of pair p in row i
        same = lab_inv[:, None] == pair_lab[None, :]  # (B, P) masked: same label, not negatives
        neg_inf = torch.tensor(float("-inf"), dtype=sim.dtype, device=sim.device)
        # Row i: its own column (the diagonal) + every column whose label differs, grouped by pair.
        row_terms = torch.where(same, neg_inf, sim_p + counts.to(sim.dtype).log())  # (B, P)
        row_lse = torch.logsumexp(torch.cat((row_terms, diag[:, None]), dim=1), dim=1)  # (B,)
        # Column j (pair p): its own row + every row whose label differs from the pair's label.
        col_terms = torch.where(same, neg_inf, sim_p)  # (B, P)
        floor = torch.full((1, col_terms.shape[1]), _EMPTY_LSE, dtype=sim.dtype, device=sim.device)
        col_lse_p = torch.logsumexp(torch.cat((col_terms, floor), dim=0), dim=0)  # (P,)
        col_lse = torch.logaddexp(col_lse_p[pair_inv], diag)  # (B,)

    return (row_lse - diag) + (col_lse - diag)


def _dense_terms(sim: Tensor, label: Tensor | None) -> Tensor:
    """(B,) unweighted per-sample terms from the literal B x B matrix ``sim`` (point i's target
    is column i)."""
    b = sim.shape[0]
    if label is not None:
        eye = torch.eye(b, dtype=torch.bool, device=sim.device)
        sim = sim.masked_fill((label[:, None] == label[None, :]) & ~eye, float("-inf"))
    target = torch.arange(b, device=sim.device)
    rows = F.cross_entropy(sim, target, reduction="none")  # (B,)
    cols = F.cross_entropy(sim.T, target, reduction="none")  # (B,)
    return rows + cols


dense_contrastive_loss = functools.partial(contrastive_loss, implementation="dense")
"""The literal B x B formulation of :func:`contrastive_loss` (reference; O(B^2) memory): the same
arguments, ``implementation="dense"``."""


@dataclass
class HeadBatch:
    """One head's targets for a batch of B points."""

    table: Tensor
    """(U, D) target embeddings (the head's whole table, or the batch's rows of it)."""
    index: Tensor
    """(B,) int64 row of ``table`` per point."""
    label: Tensor | None
    """(B,) int64 label ids (equal ids are not negatives), or None for no masking."""
    weight: Tensor | None
    """(B,) float32 per-sample weights, or None for all 1."""


@dataclass
class LossOutput:
    """The total loss and its per-head parts (scalars)."""

    total: Tensor
    per_head: dict[str, Tensor]


class ContrastiveLoss(nn.Module):
    """Sum over heads of the masked, weighted symmetric contrastive loss, with learned temperature.

    Args:
        heads: the head names this loss trains.
        init_temperature: tau at the start (CLIP: 1 / 0.07).
        max_temperature: tau is clamped at this (CLIP: 100).
        shared_temperature: one tau for all heads (the paper's single tau, as CLIP-Field) or one each.
        head_weights: optional per-head multipliers of the head losses (default 1).
        implementation: "grouped" (exact, O(B * P)) or "dense" (literal B x B).
    """

    def __init__(
        self,
        heads: Sequence[str],
        init_temperature: float = 1.0 / 0.07,
        max_temperature: float = 100.0,
        shared_temperature: bool = True,
        head_weights: Mapping[str, float] | None = None,
        implementation: Literal["grouped", "dense"] = "grouped",
    ) -> None:
        super().__init__()
        if not heads:
            raise ValueError("the loss needs at least one head")
        if not 0 < init_temperature <= max_temperature:
            raise ValueError("need 0 < init_temperature <= max_temperature")
        if implementation not in ("grouped", "dense"):
            raise ValueError(f"implementation must be 'grouped' or 'dense', got {implementation!r}")
        self.head_names = [str(getattr(h, "value", h)) for h in heads]
        self.max_temperature = float(max_temperature)
        self.shared_temperature = shared_temperature
        self.head_weights = {h: float((head_weights or {}).get(h, 1.0)) for h in self.head_names}
        self.implementation = implementation
        n = 1 if shared_temperature else len(self.head_names)
        self.log_temperature = nn.Parameter(torch.full((n,), math.log(init_temperature)))

    def temperature(self, head: str | None = None) -> Tensor:
        """tau of ``head`` (scalar tensor), ``exp`` of the parameter clamped at ``max_temperature``."""
        i = 0 if self.shared_temperature or head is None else self.head_names.index(head)
        return self.log_temperature[i].clamp(max=math.log(self.max_temperature)).exp()

    @torch.no_grad()
    def clamp_(self) -> None:
        """Clamp the parameter itself (after an optimizer step), as CLIP does."""
        self.log_temperature.clamp_(max=math.log(self.max_temperature))

    def forward(
        self, pred: Mapping[str, Tensor | LinearHeadInput], batch: Mapping[str, HeadBatch]
    ) -> LossOutput:
        """Loss over the heads present in both ``pred`` and ``batch`` (all of this loss's heads)."""
        per_head: dict[str, Tensor] = {}
        for name in self.head_names:
            if name not in pred or name not in batch:
                raise KeyError(f"head {name!r} missing from predictions or batch")
            hb = batch[name]
            per_head[name] = contrastive_loss(
                pred[name],
                hb.table,
                hb.index,
                hb.label,
                hb.weight,
                self.temperature(name),
                implementation=self.implementation,
            )
        total = sum(
            (self.head_weights[n] * v for n, v in per_head.items()),
            torch.zeros((), device=self.log_temperature.device),
        )
        return LossOutput(total=total, per_head=per_head)
