"""Trainer: presets, determinism, checkpoints and resume, lazy Adam, learnability."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.field.toy import apartment_targets, region_accuracy, tiny_field_config
from topofield.config.build import PRESETS
from topofield.errors import UnknownNameError
from topofield.field import (
    BF16_ENV,
    FieldConfig,
    TopoFieldModel,
    TrainConfig,
    Trainer,
    TrainProgress,
    bf16_supported,
    get_preset,
    resolve_bf16,
    train_field,
)
from topofield.targets.types import Head, LOPTargets

SMALL_DIMS = {Head.VISUAL.value: 24, Head.REGION.value: 16, Head.SEMANTIC.value: 16}


@pytest.fixture(scope="module")
def tiny_targets() -> LOPTargets:
    return apartment_targets(3000, grid=(2, 2), frames_per_room=4, dims=SMALL_DIMS, seed=0)


def tiny_field() -> FieldConfig:
    return tiny_field_config(mlp_width=16)


def tiny_train(**kw: object) -> TrainConfig:
    base = dict(
        epochs=2,
        samples_per_epoch=192,
        batch_size=64,
        lr=1e-2,
        weight_decay=1e-3,
        lr_decay=0.5,
        progress=False,
        log_every=0,
    )
    base.update(kw)
    return TrainConfig(**base)  # type: ignore[arg-type]


def make_trainer(targets: LOPTargets, model_seed: int = 0, **kw: object) -> Trainer:
    lo, hi = targets.xyz.min(0), targets.xyz.max(0)
    model = TopoFieldModel(tiny_field(), targets.head_dims(), (lo, hi), seed=model_seed)
    return Trainer(model, targets, tiny_train(**kw), device="cpu")


def params(trainer: Trainer) -> dict[str, torch.Tensor]:
    out = {k: v.detach().clone() for k, v in trainer.model.state_dict().items()}
    out["loss.log_temperature"] = trainer.loss.log_temperature.detach().clone()
    return out


def test_get_preset_lists_known_names() -> None:
    with pytest.raises(UnknownNameError, match="cpu") as err:
        get_preset("huge")
    assert "paper" in str(err.value)
    fc, _ = get_preset("paper")
    fc.levels = 3  # copies: the preset itself is untouched
    assert PRESETS["paper"].field.levels == 18


def test_paper_preset_is_the_papers() -> None:
    fc, tc = get_preset("paper")
    assert (fc.levels, fc.features_per_level, fc.log2_hashmap_size, fc.mlp_depth, fc.mlp_width) == (
        18,
        8,
        20,
        1,
        600,
    )
    assert fc.levels * fc.features_per_level == 144  # d = 144
    assert (tc.batch_size, tc.epochs, tc.samples_per_epoch, tc.lr, tc.weight_decay) == (
        12544,
        100,
        3_000_000,
        1e-4,
        3e-3,
    )
    assert tc.steps_per_epoch == math.ceil(3e6 / 12544)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_trains_two_steps(preset: str, tiny_targets: LOPTargets) -> None:
    overrides: dict[str, object] = dict(
        batch_size=64, samples_per_epoch=128, epochs=1, progress=False, max_seconds=None
    )
    if preset == "paper":
        overrides["log2_hashmap_size"] = 12  # the paper's 2^20 rows x 18 levels is 513 MB
    model, result = train_field(tiny_targets, preset=preset, device="cpu", **overrides)
    assert result.steps == 2 and result.step == 2 and result.stop_reason == "completed"
    assert len(result.losses) == 2 and all(math.isfinite(v) for v in result.losses)
    assert set(result.head_losses) == set(tiny_targets.heads)
    assert result.samples == 128 and result.samples_per_second > 0
    assert list(model.head_dims) == list(tiny_targets.heads)
    fc, _ = get_preset(preset)
    assert model.config.levels == fc.levels and model.config.mlp_width == fc.mlp_width


def test_training_is_deterministic(tiny_targets: LOPTargets) -> None:
    a = make_trainer(tiny_targets, model_seed=1, seed=3)
    ra = a.fit()
    b = make_trainer(tiny_targets, model_seed=1, seed=3)
    rb = b.fit()
    assert ra.steps == 6 and ra.losses == rb.losses
    pa, pb = params(a), params(b)
    for k in pa:
        assert torch.equal(pa[k], pb[k]), k


def test_different_seed_different_weights(tiny_targets: LOPTargets) -> None:
    a = make_trainer(tiny_targets, model_seed=1, seed=3)
    a.fit()
    b = make_trainer(tiny_targets, model_seed=1, seed=7)  # same init, other batches
    b.fit()
    assert not torch.equal(a.model.heads["region"].weight, b.model.heads["region"].weight)


@pytest.mark.parametrize("lazy", [False, True])
def test_resume_from_checkpoint_continues_identically(
    tiny_targets: LOPTargets, tmp_path: Path, lazy: bool
) -> None:
    full = make_trainer(tiny_targets, lazy_table_adam=lazy)
    full_result = full.fit()
    assert full_result.steps == 6

    ckpt = tmp_path / "ckpt.safetensors"
    first = make_trainer(tiny_targets, lazy_table_adam=lazy, checkpoint_path=str(ckpt))
    r1 = first.fit(progress_callback=lambda p: p.step < 3)
    assert r1.steps == 3 and r1.stop_reason == "callback" and r1.checkpoint == ckpt

    # A trainer with a differently initialised model picks up exactly where the first stopped.
    second = make_trainer(tiny_targets, model_seed=99, lazy_table_adam=lazy)
    r2 = second.fit(resume_from=ckpt)
    assert r2.steps == 3 and r2.step == 6
    assert r1.losses + r2.losses == full_result.losses
    pf, ps = params(full), params(second)
    for k in pf:
        assert torch.equal(pf[k], ps[k]), k

    rebuilt = Trainer.from_checkpoint(ckpt, tiny_targets, device="cpu")
    assert rebuilt.step == 3 and rebuilt.config.lazy_table_adam == lazy
    r3 = rebuilt.fit()
    assert r3.losses == r2.losses


def test_checkpoint_every_writes_file(tiny_targets: LOPTargets, tmp_path: Path) -> None:
    ckpt = tmp_path / "sub" / "c.safetensors"
    t = make_trainer(tiny_targets, checkpoint_every=2, checkpoint_path=str(ckpt))
    exists_after: dict[int, bool] = {}

    def record(p: TrainProgress) -> None:
        exists_after[p.step] = ckpt.exists()

    t.fit(progress_callback=record)
    assert exists_after == {1: False, 2: True, 3: True, 4: True, 5: True, 6: True}
    tensors, meta = Trainer.read_checkpoint(ckpt)
    assert meta["step"] == "6" and "rng.sampler" in tensors
    assert any(k.startswith("adam.model.encoding.table.") for k in tensors)


def test_lazy_adam_first_step_equals_dense_and_skips_untouched_rows(
    tiny_targets: LOPTargets,
) -> None:
    dense = make_trainer(tiny_targets, weight_decay=0.0)
    lazy = make_trainer(tiny_targets, weight_decay=0.0, lazy_table_adam=True)
    before = lazy.model.encoding.table.detach().clone()
    dense.train_step()
    lazy.train_step()
    # Step 1 with zero weight decay: untouched rows have zero moments under dense Adam too.
    assert torch.allclose(dense.model.encoding.table, lazy.model.encoding.table, atol=1e-7)
    # Later steps: a row the batch does not touch keeps its value under lazy Adam, while dense
    # Adam moves it on the momentum of earlier steps. Both trainers draw the same batches (same
    # seed), so the rows touched by a step are the lazy trainer's touched_rows().
    moved_untouched = 0
    for _ in range(4):
        lazy_before = lazy.model.encoding.table.detach().clone()
        dense_before = dense.model.encoding.table.detach().clone()
        lazy.train_step()
        dense.train_step()
        touched = torch.zeros(len(lazy_before), dtype=torch.bool)
        touched[lazy.model.encoding.touched_rows()] = True
        assert touched.any() and not touched.all()
        lazy_moved = (lazy.model.encoding.table.detach() != lazy_before).any(1)
        dense_moved = (dense.model.encoding.table.detach() != dense_before).any(1)
        assert lazy_moved.any()
        assert not (lazy_moved & ~touched).any(), "lazy Adam changed a row the step never touched"
        moved_untouched += int((dense_moved & ~touched).sum())
    assert moved_untouched > 0  # where the two differ: dense Adam does move untouched rows
    changed = (lazy.model.encoding.table.detach() != before).any(1)
    assert changed.any() and not changed.all()
    assert lazy.lazy_optimizer is not None and lazy.lazy_optimizer.step_count == 5
    # The two diverge afterwards (different optimizers), which is what the option documents.
    assert not torch.allclose(dense.model.encoding.table, lazy.model.encoding.table)


def test_time_budget_stops(tiny_targets: LOPTargets) -> None:
    t = make_trainer(tiny_targets, max_seconds=0.0)
    r = t.fit()
    assert r.steps == 0 and r.stop_reason == "max_seconds" and math.isnan(r.final_loss)


def test_learning_rate_schedule() -> None:
    tc = tiny_train(lr=1e-2, lr_decay=0.5, samples_per_epoch=640, batch_size=64)
    assert tc.steps_per_epoch == 10 and tc.total_steps == 20
    assert tc.lr_at(0) == pytest.approx(1e-2)
    assert tc.lr_at(10) == pytest.approx(5e-3)
    assert tc.lr_at(5) == pytest.approx(1e-2 * 0.5**0.5)


def test_factored_heads_match_explicit_heads(tiny_targets: LOPTargets) -> None:
    # fp32 on every machine: under bf16 autocast the two orders of the head matmul round
    # differently (seen: 21.2385 vs 21.2415 on an AVX-512 CPU that emulates bf16)
    a = make_trainer(tiny_targets, factored_heads=True, bf16=False)
    b = make_trainer(tiny_targets, factored_heads=False, bf16=False)
    la, _ = a.train_step()
    lb, _ = b.train_step()
    assert la == pytest.approx(lb, rel=1e-5)


def test_bf16_autocast_path_runs(tiny_targets: LOPTargets) -> None:
    t = make_trainer(tiny_targets, bf16=True, epochs=1, samples_per_epoch=64)
    r = t.fit()
    assert r.steps == 1 and math.isfinite(r.final_loss)


def test_bf16_decision_follows_config_then_environment(
    tiny_targets: LOPTargets, monkeypatch: pytest.MonkeyPatch
) -> None:
    for value, expected in (("on", True), ("1", True), ("off", False), ("0", False)):
        monkeypatch.setenv(BF16_ENV, value)
        assert resolve_bf16("cpu") is expected
        assert make_trainer(tiny_targets).bf16 is expected
        # an explicit config wins over the environment
        assert make_trainer(tiny_targets, bf16=not expected).bf16 is (not expected)
    monkeypatch.setenv(BF16_ENV, "auto")
    assert resolve_bf16("cpu") is bf16_supported("cpu")
    monkeypatch.setenv(BF16_ENV, "sometimes")
    with pytest.raises(ValueError, match=BF16_ENV):
        resolve_bf16("cpu")


def test_native_bf16_reads_the_instruction_flags() -> None:
    """Native bf16 on the CPU means the avx512_bf16 / amx_bf16 (x86) or bf16 (Arm) flags;
    oneDNN's answer is True on AVX-512 CPUs that only emulate bf16."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        pytest.skip("no /proc/cpuinfo on this system")
    flags: set[str] = set()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            flags = set(value.split())
            break
    native = bool(flags & {"avx512_bf16", "amx_bf16", "bf16"})
    assert bf16_supported("cpu") is native


def test_argument_errors(tiny_targets: LOPTargets) -> None:
    with pytest.raises(UnknownNameError, match="unknown training options"):
        train_field(tiny_targets, preset="cpu", not_an_option=1)
    lo, hi = tiny_targets.xyz.min(0), tiny_targets.xyz.max(0)
    wrong = TopoFieldModel(tiny_field(), {"region": 5}, (lo, hi))
    with pytest.raises(ValueError, match="dim"):
        Trainer(wrong, tiny_targets, tiny_train())
    other = TopoFieldModel(tiny_field(), {"elsewhere": 5}, (lo, hi))
    with pytest.raises(ValueError, match="none of the model's heads"):
        Trainer(other, tiny_targets, tiny_train())
    with pytest.raises(ValueError, match="checkpoint_path"):
        TrainConfig(checkpoint_every=5)


def test_learns_toy_rooms_to_high_accuracy() -> None:
    """4 rooms in the unit cube, per-room region/semantic/visual targets plus objects."""
    kw = dict(
        grid=(2, 2),
        room_size=(0.5, 1.0, 1.0),
        objects_per_room=2,
        frames_per_room=4,
        dims=SMALL_DIMS,
    )
    train = apartment_targets(40_000, seed=5, **kw)
    held_out = apartment_targets(4000, seed=5, point_seed=6, **kw)
    model, result = train_field(
        train,
        preset="cpu",
        epochs=4,
        samples_per_epoch=50_000,
        batch_size=2048,
        log2_hashmap_size=14,
        finest_resolution=128,
        max_seconds=None,  # all 100 steps: a time budget would train less on a busy machine
        progress=False,
    )
    assert result.steps == 100 and result.losses[-1] < result.losses[0]
    assert region_accuracy(model, held_out) > 0.95
    sem = held_out.heads[Head.SEMANTIC.value]
    emb = model.embed(held_out.xyz, heads=[Head.SEMANTIC.value])[Head.SEMANTIC.value]
    nearest = (emb @ torch.from_numpy(sem.table).T).argmax(1).numpy()
    assert float(np.mean(nearest == sem.index)) > 0.95


def test_presets_are_dataclass_copies() -> None:
    fc, tc = get_preset("cpu")
    assert dataclasses.is_dataclass(fc) and dataclasses.is_dataclass(tc)
    assert tc.max_seconds is not None and tc.max_seconds < 60
