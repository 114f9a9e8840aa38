"""The masked, weighted symmetric contrastive loss."""

from __future__ import annotations

import math

import pytest
import torch

from topofield.field.loss import (
    ContrastiveLoss,
    HeadBatch,
    LinearHeadInput,
    contrastive_loss,
    dense_contrastive_loss,
)

BOTH = [contrastive_loss, dense_contrastive_loss]


@pytest.mark.parametrize("fn", BOTH)
def test_masking_hand_computed_3x3(fn) -> None:  # type: ignore[no-untyped-def]
    # Targets e_j = one-hot j and predictions f_i = e_i: Sim = tau * I.
    tau = 2.0
    table = torch.eye(3)
    pred = torch.eye(3)
    index = torch.arange(3)
    unmasked = fn(pred, table, index, None, None, tau)
    # Every row/column: logits [tau, 0, 0] -> CE = log(e^tau + 2) - tau.
    want_unmasked = 2 * (math.log(math.exp(tau) + 2) - tau)
    assert unmasked.item() == pytest.approx(want_unmasked, rel=1e-6)

    labels = torch.tensor([7, 7, 3])  # points 0 and 1 share a label: not negatives of each other
    masked = fn(pred, table, index, labels, None, tau)
    # Rows/cols 0, 1: logits [tau, -inf, 0] -> log(e^tau + 1) - tau; row/col 2 unchanged.
    ce_01 = math.log(math.exp(tau) + 1) - tau
    ce_2 = math.log(math.exp(tau) + 2) - tau
    want_masked = (2 * ce_01 + 2 * ce_01 + 2 * ce_2) / 3
    assert masked.item() == pytest.approx(want_masked, rel=1e-6)
    assert masked.item() < unmasked.item()


@pytest.mark.parametrize("fn", BOTH)
def test_weights_scale_per_sample_terms(fn) -> None:  # type: ignore[no-untyped-def]
    torch.manual_seed(0)
    pred, table = torch.randn(12, 8), torch.randn(5, 8)
    index = torch.randint(0, 5, (12,))
    labels = index.clone()
    base = fn(pred, table, index, labels, None, 10.0, reduction="none")
    w = torch.rand(12) * 3
    weighted = fn(pred, table, index, labels, w, 10.0, reduction="none")
    assert torch.allclose(weighted, w * base, atol=1e-5)
    assert fn(pred, table, index, labels, w, 10.0).item() == pytest.approx(
        (w * base).mean().item(), rel=1e-5
    )
    zero = fn(pred, table, index, labels, torch.zeros(12), 10.0)
    assert zero.item() == 0.0


@pytest.mark.parametrize("masking", ["by_target", "coarse", "none", "all_same"])
def test_grouped_equals_dense_with_gradients(masking: str) -> None:
    torch.manual_seed(1)
    b, d, u = 96, 16, 9
    pred = torch.randn(b, d, requires_grad=True)
    table = torch.randn(u, d)
    index = torch.randint(0, u, (b,))
    labels = {
        "by_target": index.clone(),
        "coarse": torch.randint(0, 3, (b,)),
        "none": None,
        "all_same": torch.zeros(b, dtype=torch.long),
    }[masking]
    w = torch.rand(b)
    tau = torch.tensor(14.0, requires_grad=True)
    a = contrastive_loss(pred, table, index, labels, w, tau)
    ga_pred, ga_tau = torch.autograd.grad(a, (pred, tau))
    c = dense_contrastive_loss(pred, table, index, labels, w, tau)
    gc_pred, gc_tau = torch.autograd.grad(c, (pred, tau))
    assert a.item() == pytest.approx(c.item(), rel=1e-5, abs=1e-6)
    assert torch.isfinite(ga_pred).all()
    assert torch.allclose(ga_pred, gc_pred, atol=1e-6)
    assert ga_tau.item() == pytest.approx(gc_tau.item(), rel=1e-4, abs=1e-6)


def test_linear_head_input_equals_explicit_head() -> None:
    torch.manual_seed(2)
    h = torch.randn(40, 6).relu().requires_grad_(True)
    head = torch.nn.Linear(6, 20)
    table = torch.randn(7, 20)
    index = torch.randint(0, 7, (40,))
    labels = torch.randint(0, 4, (40,))
    a = contrastive_loss(head(h), table, index, labels, None, 20.0)
    (ga,) = torch.autograd.grad(a, h)
    b = contrastive_loss(
        LinearHeadInput(h, head.weight, head.bias), table, index, labels, None, 20.0
    )
    (gb,) = torch.autograd.grad(b, h)
    assert a.item() == pytest.approx(b.item(), rel=1e-5)
    assert torch.allclose(ga, gb, atol=1e-5)


def test_minimised_by_the_right_assignment() -> None:
    torch.manual_seed(3)
    u, b = 6, 60
    table = torch.nn.functional.normalize(torch.randn(u, 32), dim=1)
    index = torch.arange(b) % u
    labels = index.clone()
    right = contrastive_loss(table[index], table, index, labels, None, 30.0).item()
    for seed in range(5):
        g = torch.Generator().manual_seed(seed)
        perm = torch.randperm(u, generator=g)
        if torch.equal(perm, torch.arange(u)):
            continue
        wrong = contrastive_loss(table[perm[index]], table, index, labels, None, 30.0).item()
        assert right < wrong
    # And gradient descent from random predictions reaches (near) the right assignment.
    pred = torch.randn(b, 32, requires_grad=True)
    opt = torch.optim.Adam([pred], lr=0.05)
    for _ in range(150):
        opt.zero_grad()
        contrastive_loss(pred, table, index, labels, None, 30.0).backward()
        opt.step()
    nearest = (torch.nn.functional.normalize(pred.detach(), dim=1) @ table.T).argmax(1)
    assert torch.equal(nearest, index)


def test_temperature_is_log_parameterised_and_clamped() -> None:
    loss = ContrastiveLoss(["region"], init_temperature=1 / 0.07, max_temperature=100.0)
    assert loss.temperature().item() == pytest.approx(1 / 0.07, rel=1e-5)
    with torch.no_grad():
        loss.log_temperature.fill_(math.log(1000.0))
    assert loss.temperature().item() == pytest.approx(100.0, rel=1e-5)
    loss.clamp_()
    assert loss.log_temperature.item() == pytest.approx(math.log(100.0), rel=1e-6)
    # Above the clamp, the temperature gets no gradient.
    with torch.no_grad():
        loss.log_temperature.fill_(math.log(200.0))
    loss.temperature().backward()
    assert loss.log_temperature.grad is not None and loss.log_temperature.grad.abs().item() == 0.0
    with pytest.raises(ValueError, match="init_temperature <= max_temperature"):
        ContrastiveLoss(["region"], init_temperature=200.0, max_temperature=100.0)


def test_module_sums_heads() -> None:
    torch.manual_seed(4)
    heads = ["visual", "region"]
    loss = ContrastiveLoss(heads, head_weights={"region": 2.0})
    pred = {h: torch.randn(10, 8) for h in heads}
    batch = {
        h: HeadBatch(torch.randn(4, 8), torch.randint(0, 4, (10,)), None, torch.rand(10))
        for h in heads
    }
    out = loss(pred, batch)
    tau = loss.temperature()
    want = {
        h: contrastive_loss(pred[h], batch[h].table, batch[h].index, None, batch[h].weight, tau)
        for h in heads
    }
    for h in heads:
        assert out.per_head[h].item() == pytest.approx(want[h].item(), rel=1e-6)
    assert out.total.item() == pytest.approx(
        want["visual"].item() + 2 * want["region"].item(), rel=1e-6
    )
    dense = ContrastiveLoss(heads, head_weights={"region": 2.0}, implementation="dense")(
        pred, batch
    )
    assert dense.total.item() == pytest.approx(out.total.item(), rel=1e-5)
    with pytest.raises(KeyError, match="head 'region' missing"):
        loss({"visual": pred["visual"]}, batch)
    per_head_tau = ContrastiveLoss(heads, shared_temperature=False)
    assert per_head_tau.log_temperature.shape == (2,)


def test_shape_errors() -> None:
    with pytest.raises(ValueError, match="table"):
        contrastive_loss(
            torch.randn(4, 8), torch.randn(3, 5), torch.zeros(4, dtype=torch.long), None, None, 1.0
        )
    with pytest.raises(ValueError, match="index"):
        contrastive_loss(
            torch.randn(4, 8), torch.randn(3, 8), torch.zeros(5, dtype=torch.long), None, None, 1.0
        )
