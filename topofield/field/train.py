"""Training the field on LOP targets: the trainer, checkpoints.

The trainer draws batches of points uniformly (with replacement, as the paper's code does) from the
targets, looks up each head's target rows on the fly from the tables of unique embeddings, and
minimises :class:`topofield.field.loss.ContrastiveLoss` with Adam (fused where supported) and an
exponentially decayed learning rate. On the CPU everything is deterministic for a given seed and
thread count; a checkpoint (safetensors: model, loss temperature, optimizer moments, step and the
sampler's RNG) resumes a run exactly where it stopped.

The presets (``paper``: the paper's "Training" section; ``cpu``: well under a minute on two CPU
cores) are whole build configs, :data:`topofield.config.build.PRESETS`; :func:`get_preset` is
their field and training configs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from topofield.config.records import config_from_dict, config_to_dict
from topofield.errors import BundleError, UnknownNameError
from topofield.field.encoding import HashGridEncoding
from topofield.field.loss import ContrastiveLoss, HeadBatch, LinearHeadInput
from topofield.field.model import FieldConfig, TopoFieldModel, read_tensors, write_tensors
from topofield.targets.types import LOPTargets

__all__ = [
    "CHECKPOINT_FORMAT",
    "LazyRowAdam",
    "TrainConfig",
    "TrainProgress",
    "TrainResult",
    "Trainer",
    "BF16_ENV",
    "bf16_supported",
    "resolve_bf16",
    "get_preset",
    "train_field",
]

logger = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "topofield-train-checkpoint"
CHECKPOINT_VERSION = 1


@dataclass
class TrainConfig:
    """How the field is trained. Defaults are the paper's (Sec. "Training")."""

    epochs: int = 100
    """Epochs (paper: 100)."""
    samples_per_epoch: int = 3_000_000
    """Points drawn per epoch (paper: 3e6); steps per epoch = ceil(samples_per_epoch / batch_size)."""
    batch_size: int = 12544
    """Points per step (paper: 12544)."""
    lr: float = 1e-4
    """Adam learning rate at step 0 (paper: 1e-4)."""
    weight_decay: float = 3e-3
    """Adam (L2) weight decay on all network parameters, hash table included; not on the
    temperature. The paper's "3e-3 decay rate" is the released CLIP-Field/Topo-Field config's
    ``weight_decay: 0.003`` beside ``lr: 1e-4``."""
    lr_decay: float = 1.0
    """Learning-rate multiplier per epoch, applied smoothly per step:
    ``lr_t = lr * lr_decay ** (t / steps_per_epoch)``. 1.0 keeps it constant (the released config
    has no schedule)."""
    betas: tuple[float, float] = (0.9, 0.999)
    """Adam betas."""
    eps: float = 1e-8
    """Adam epsilon."""
    seed: int = 0
    """Seed of the batch sampler (and of the model's initialisation in :func:`train_field`)."""
    init_temperature: float = 1.0 / 0.07
    """Initial contrastive temperature tau (CLIP: 1 / 0.07)."""
    max_temperature: float = 100.0
    """tau is clamped at this (CLIP, CLIP-Field: 100)."""
    bf16: bool | None = None
    """bf16 autocast of the MLP and heads (the encoding and the loss stay float32). None: the
    ``TOPOFIELD_BF16`` environment override (on/off/auto), else on where the device computes
    bf16 natively (CUDA with bf16; CPUs with the avx512_bf16/amx_bf16 or Arm bf16 instructions,
    see :func:`bf16_supported`): emulated bf16 is slower than fp32 (~7x on AVX2, about even on
    AVX-512F without bf16)."""
    fused_adam: bool = True
    """Use ``torch.optim.Adam(fused=True)`` (where the device supports it); False is torch's
    default implementation (a per-parameter loop on the CPU)."""
    lazy_table_adam: bool = False
    """Update only the hash-table rows the batch looked up (Instant-NGP skips Adam updates of
    entries with zero gradient). NOT the same optimizer as dense Adam: moments of untouched rows
    neither decay nor move their rows, and weight decay reaches only touched rows. Not faster on
    the CPU at these sizes: a batch touches ~10-20 % of the rows, and gathering/scattering them
    row by row costs more than fused Adam streaming the whole table (see bench_train)."""
    factored_heads: bool | None = None
    """Hand the loss each linear head's input and weights instead of its (B, D) output, so cosines
    are computed in the head's input space (exact; see ``LinearHeadInput``). None: where the
    MLP width is below the head's dim (then it is cheaper)."""
    loss_implementation: Literal["grouped", "dense"] = "grouped"
    """"grouped": exact loss over distinct (target row, label) pairs, O(B * P);
    "dense": the literal B x B similarity matrix (reference; O(B^2) time and memory)."""
    threads: int | None = None
    """torch intra-op threads during ``fit`` (None: leave torch's setting)."""
    max_seconds: float | None = None
    """Stop ``fit`` after this many seconds of training (None: no budget)."""
    log_every: int = 100
    """Log the loss every this many steps (0: never)."""
    checkpoint_every: int = 0
    """Write a checkpoint every this many steps (0: never; needs ``checkpoint_path``)."""
    checkpoint_path: str | None = None
    """Where checkpoints go (one file, replaced atomically); also written at the end of ``fit``
    when set."""
    progress: bool = True
    """Show a tqdm progress bar with the loss and samples/s."""

    def __post_init__(self) -> None:
        if self.epochs < 0 or self.samples_per_epoch < 1 or self.batch_size < 2:
            raise ValueError("need epochs >= 0, samples_per_epoch >= 1 and batch_size >= 2")
        if self.lr <= 0 or self.weight_decay < 0 or not 0 < self.lr_decay <= 1.0:
            raise ValueError("need lr > 0, weight_decay >= 0 and 0 < lr_decay <= 1")
        if self.loss_implementation not in ("grouped", "dense"):
            raise ValueError(
                f"loss_implementation must be 'grouped' or 'dense', got {self.loss_implementation!r}"
            )
        if self.checkpoint_every and not self.checkpoint_path:
            raise ValueError("checkpoint_every needs checkpoint_path")
        self.betas = (float(self.betas[0]), float(self.betas[1]))

    @property
    def steps_per_epoch(self) -> int:
        return math.ceil(self.samples_per_epoch / self.batch_size)

    @property
    def total_steps(self) -> int:
        return self.epochs * self.steps_per_epoch

    def lr_at(self, step: int) -> float:
        """Learning rate of optimizer step ``step`` (0-based)."""
        return float(self.lr * self.lr_decay ** (step / self.steps_per_epoch))

    def to_dict(self) -> dict[str, Any]:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        return config_from_dict(cls, data)


def get_preset(name: str) -> tuple[FieldConfig, TrainConfig]:
    """Copies of the field and training configs of the build preset ``name``
    (:data:`topofield.config.build.PRESETS`, where presets are defined); raises
    :class:`UnknownNameError` listing the known names."""
    from topofield.config.build import preset_config  # it imports this module

    named = preset_config(name)
    return named.field, named.train


BF16_ENV = "TOPOFIELD_BF16"
"""Environment override of the trainer's bf16 autocast when ``TrainConfig.bf16`` is None:
``on``/``1``, ``off``/``0`` or ``auto`` (the default: native bf16 only). The test suite runs
with it both ways."""

_X86_BF16_FLAGS = frozenset({"avx512_bf16", "amx_bf16"})


@functools.cache
def _cpu_flags() -> frozenset[str]:
    """The CPU's feature flags from /proc/cpuinfo (x86 ``flags``, Arm ``Features``); empty
    where there is no such file."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            return frozenset(value.split())
    return frozenset()


def bf16_supported(device: torch.device | str) -> bool:
    """Whether ``device`` computes bf16 matmuls natively (where autocast pays off).

    CUDA: ``torch.cuda.is_bf16_supported()``. CPU: the instruction flags — x86 ``avx512_bf16``
    or ``amx_bf16``, Arm ``bf16``. oneDNN's own answer
    (``torch.ops.mkldnn._is_mkldnn_bf16_supported()``) is not used: it is True on AVX-512 CPUs
    that only emulate bf16 (measured on a 2-core AVX-512F Xeon without those flags: bf16
    autocast 15.2-16.6k samples/s against fp32 16.5-17.0k, and results that differ from fp32
    beyond 1e-5).
    """
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        flags = _cpu_flags()
        return bool(flags & _X86_BF16_FLAGS) or "bf16" in flags
    return False


def resolve_bf16(device: torch.device | str, requested: bool | None = None) -> bool:
    """The trainer's autocast decision: ``requested`` when given, else the ``TOPOFIELD_BF16``
    environment override, else :func:`bf16_supported`."""
    if requested is not None:
        return bool(requested)
    env = os.environ.get(BF16_ENV, "auto").strip().lower()
    if env in ("1", "on", "true", "yes"):
        return True
    if env in ("0", "off", "false", "no"):
        return False
    if env not in ("", "auto"):
        raise ValueError(f"{BF16_ENV} must be on, off or auto, got {env!r}")
    return bf16_supported(device)


class LazyRowAdam:
    """Adam over the rows of one 2-D parameter that the latest batch touched (lazy / sparse Adam).

    The update of a touched row is torch's Adam (L2 weight decay, bias correction by the global
    step); untouched rows and their moments are left as they are. This is the Instant-NGP behaviour
    for hash tables, and differs from dense Adam, where the moments of every row decay every step
    and rows keep moving on their momentum. It pays off only when a step touches a small fraction
    of the rows; on the CPU, random row gathers make it slower than fused dense Adam from ~10 %.
    """

    def __init__(
        self,
        param: Tensor,
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        weight_decay: float = 0.0,
    ) -> None:
        if param.ndim != 2:
            raise ValueError("LazyRowAdam works on (rows, features) parameters")
        self.param = param
        self.lr = lr
        self.betas = betas
        self.eps = eps
        self.weight_decay = weight_decay
        self.step_count = 0
        self.exp_avg = torch.zeros_like(param, memory_format=torch.contiguous_format)
        self.exp_avg_sq = torch.zeros_like(param, memory_format=torch.contiguous_format)

    @torch.no_grad()
    def step(self, rows: Tensor) -> None:
        """Update ``rows`` ((K,) int64, unique) from ``param.grad``."""
        grad = self.param.grad
        if grad is None or rows.numel() == 0:
            return
        self.step_count += 1
        b1, b2 = self.betas
        p = self.param.data.index_select(0, rows)  # (K, F)
        g = grad.index_select(0, rows)
        if self.weight_decay:
            g = g.add(p, alpha=self.weight_decay)
        m = self.exp_avg.index_select(0, rows).mul_(b1).add_(g, alpha=1 - b1)
        v = self.exp_avg_sq.index_select(0, rows).mul_(b2).addcmul_(g, g, value=1 - b2)
        bc1 = 1 - b1**self.step_count
        bc2_sqrt = math.sqrt(1 - b2**self.step_count)
        denom = (v.sqrt() / bc2_sqrt).add_(self.eps)
        p.addcdiv_(m, denom, value=-self.lr / bc1)
        self.exp_avg.index_copy_(0, rows, m)
        self.exp_avg_sq.index_copy_(0, rows, v)
        self.param.data.index_copy_(0, rows, p)

    def state_tensors(self) -> dict[str, Tensor]:
        return {
            "exp_avg": self.exp_avg,
            "exp_avg_sq": self.exp_avg_sq,
            "step": torch.tensor(self.step_count, dtype=torch.int64),
        }

    def load_state_tensors(self, tensors: dict[str, Tensor]) -> None:
        self.exp_avg.copy_(tensors["exp_avg"])
        self.exp_avg_sq.copy_(tensors["exp_avg_sq"])
        self.step_count = int(tensors["step"].item())


@dataclass
class TrainProgress:
    """What a progress callback receives after every step."""

    step: int
    """Optimizer steps done so far (including resumed ones)."""
    total_steps: int
    epoch: float
    """Fractional epoch, step / steps_per_epoch."""
    loss: float
    head_losses: dict[str, float]
    temperature: float
    samples_per_second: float
    """Throughput of this ``fit`` call so far."""
    elapsed_s: float


@dataclass
class TrainResult:
    """What :meth:`Trainer.fit` did."""

    steps: int
    """Optimizer steps taken in this call."""
    step: int
    """The trainer's step counter at the end (resumed steps included)."""
    total_steps: int
    samples: int
    """Points trained on in this call."""
    seconds: float
    """Wall-clock seconds of the training loop."""
    samples_per_second: float
    losses: list[float] = field(default_factory=list)
    """Total loss of every step of this call."""
    head_losses: dict[str, list[float]] = field(default_factory=dict)
    """Per-head loss of every step of this call."""
    temperature: float = float("nan")
    """Final contrastive temperature (the first head's when not shared)."""
    stop_reason: Literal["completed", "max_seconds", "callback"] = "completed"
    checkpoint: Path | None = None
    """The last checkpoint written, if any."""

    @property
    def final_loss(self) -> float:
        return self.losses[-1] if self.losses else float("nan")


@dataclass
class _HeadData:
    """One head's targets on the training device (zero-copy views of the arrays on the CPU)."""

    table: Tensor  # (U, D) float32
    index: Tensor  # (N,) int32
    label: Tensor  # (N,) int64
    weight: Tensor  # (N,) float32


@contextlib.contextmanager
def _num_threads(n: int | None) -> Iterator[None]:
    if n is None:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _to_device(a: np.ndarray, dtype: torch.dtype, device: torch.device) -> Tensor:
    """``a`` as a tensor on ``device``; no copy when it is already there with that dtype."""
    a = np.ascontiguousarray(a)
    if not a.flags.writeable:  # torch.from_numpy warns on read-only arrays (e.g. memory maps)
        a = a.copy()
    return torch.from_numpy(a).to(device=device, dtype=dtype)


class Trainer:
    """Fits a :class:`TopoFieldModel` to LOP targets.

    Args:
        model: the field; its heads present in ``targets`` are trained (dims must match).
        targets: the training samples.
        config: the training configuration.
        device: where training runs; the model and the targets' arrays are moved there.
        loss: the loss module (default: :class:`ContrastiveLoss` over the trained heads, from the
            config's temperature settings and loss implementation).
    """

    def __init__(
        self,
        model: TopoFieldModel,
        targets: LOPTargets,
        config: TrainConfig,
        device: torch.device | str = "cpu",
        loss: ContrastiveLoss | None = None,
    ) -> None:
        self.device = torch.device(device)
        self.config = config
        self.model = model.to(self.device)
        if len(targets) < 2:
            raise ValueError(f"need at least 2 target points, got {len(targets)}")
        self.heads = [h for h in model.head_names if h in targets.heads]
        if not self.heads:
            raise ValueError(
                f"none of the model's heads {model.head_names} is in the targets ({list(targets.heads)})"
            )
        for h in self.heads:
            if targets.heads[h].dim != model.head_dims[h]:
                raise ValueError(
                    f"head {h!r}: model dim {model.head_dims[h]}, target dim {targets.heads[h].dim}"
                )
        untrained = [h for h in model.head_names if h not in targets.heads]
        if untrained:
            logger.warning("heads %s have no targets and are not trained", untrained)

        self._load_targets(targets)
        self.loss = (
            loss
            if loss is not None
            else ContrastiveLoss(
                self.heads,
                init_temperature=config.init_temperature,
                max_temperature=config.max_temperature,
                implementation=config.loss_implementation,
            )
        ).to(self.device)

        self.bf16 = resolve_bf16(self.device, config.bf16)
        width = cast(nn.Linear, model.heads[self.heads[0]]).in_features
        self.factored = {
            h: (model.head_dims[h] > width)
            if config.factored_heads is None
            else bool(config.factored_heads)
            for h in self.heads
        }
        self.step = 0
        self.generator = torch.Generator(device="cpu")
        self.generator.manual_seed(config.seed)
        self._build_optimizers()

    # ----------------------------------------------------------------------------- optimizers

    def _table(self) -> Tensor | None:
        enc = self.model.encoding
        return enc.table if isinstance(enc, HashGridEncoding) else None

    def _build_optimizers(self) -> None:
        cfg = self.config
        table = self._table()
        lazy = cfg.lazy_table_adam and table is not None
        if cfg.lazy_table_adam and table is None:
            logger.warning("lazy_table_adam needs the torch hash grid; using dense Adam")
        named: list[tuple[str, Tensor]] = [
            ("model." + n, p) for n, p in self.model.named_parameters()
        ]
        if lazy:
            named = [(n, p) for n, p in named if p is not table]
        self._param_names = {id(p): n for n, p in named}
        self._param_names[id(self.loss.log_temperature)] = "loss.log_temperature"
        groups = [
            {"params": [p for _, p in named], "weight_decay": cfg.weight_decay},
            {"params": [self.loss.log_temperature], "weight_decay": 0.0},
        ]
        kwargs: dict[str, Any] = {"lr": cfg.lr, "betas": cfg.betas, "eps": cfg.eps}
        if cfg.fused_adam:
            try:
                self.optimizer = torch.optim.Adam(groups, fused=True, **kwargs)
            except RuntimeError as exc:  # device / dtype without a fused kernel
                logger.warning("fused Adam unavailable (%s); using the default Adam", exc)
                self.optimizer = torch.optim.Adam(groups, **kwargs)
        else:
            self.optimizer = torch.optim.Adam(groups, **kwargs)
        self.lazy_optimizer = (
            LazyRowAdam(table, cfg.lr, cfg.betas, cfg.eps, cfg.weight_decay)
            if lazy and table is not None
            else None
        )

    def _load_targets(self, targets: LOPTargets) -> None:
        """Put ``targets`` on the training device: ``n_points``, ``xyz`` (N, 3) and one
        :class:`_HeadData` per trained head."""
        self.n_points = len(targets)
        self.xyz = _to_device(targets.xyz, torch.float32, self.device)  # (N, 3)
        self.data = {
            h: _HeadData(
                table=_to_device(targets.heads[h].table, torch.float32, self.device),
                index=_to_device(targets.heads[h].index, torch.int32, self.device),
                label=_to_device(targets.heads[h].label, torch.int64, self.device),
                weight=_to_device(targets.heads[h].weight, torch.float32, self.device),
            )
            for h in self.heads
        }

    def _set_lr(self, lr: float) -> None:
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        if self.lazy_optimizer is not None:
            self.lazy_optimizer.lr = lr

    # ----------------------------------------------------------------------------- steps

    @property
    def total_steps(self) -> int:
        return self.config.total_steps

    def sample_batch(self) -> tuple[Tensor, dict[str, HeadBatch]]:
        """Draw B points uniformly with replacement; (B, 3) xyz and each head's batch targets."""
        idx = torch.randint(0, self.n_points, (self.config.batch_size,), generator=self.generator)
        idx = idx.to(self.device)
        batch = {
            h: HeadBatch(
                table=d.table, index=d.index[idx].long(), label=d.label[idx], weight=d.weight[idx]
            )
            for h, d in self.data.items()
        }
        return self.xyz[idx], batch

    def _autocast(self) -> contextlib.AbstractContextManager[Any]:
        if not self.bf16:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)

    def train_step(self) -> tuple[float, dict[str, float]]:
        """One optimizer step; returns the total and per-head losses."""
        self.model.train()
        self._set_lr(self.config.lr_at(self.step))
        xyz, batch = self.sample_batch()
        pred: dict[str, Tensor | LinearHeadInput] = {}
        with self._autocast():
            feats = self.model.features(xyz)  # (B, W)
            for h in self.heads:
                if not self.factored[h]:
                    pred[h] = self.model.heads[h](feats).float()
        for h in self.heads:
            if self.factored[h]:
                head = cast(nn.Linear, self.model.heads[h])
                pred[h] = LinearHeadInput(feats, head.weight, head.bias)
        out = self.loss(pred, batch)
        self.optimizer.zero_grad(set_to_none=True)
        table = self._table()
        if self.lazy_optimizer is not None and table is not None:
            table.grad = None
        out.total.backward()
        if self.lazy_optimizer is not None:
            enc = self.model.encoding
            assert isinstance(enc, HashGridEncoding)
            self.lazy_optimizer.step(enc.touched_rows())
        self.optimizer.step()
        self.loss.clamp_()
        self.step += 1
        return float(out.total.detach()), {k: float(v.detach()) for k, v in out.per_head.items()}

    def fit(
        self,
        progress_callback: Callable[[TrainProgress], bool | None] | None = None,
        resume_from: str | Path | None = None,
    ) -> TrainResult:
        """Train until ``total_steps`` (or the time budget, or the callback returns False).

        Args:
            progress_callback: called after every step with a :class:`TrainProgress`; returning
                False stops training (e.g. a cancelled job).
            resume_from: a checkpoint to load first (see :meth:`load_checkpoint`).
        """
        if resume_from is not None:
            self.load_checkpoint(resume_from)
        cfg = self.config
        total = self.total_steps
        losses: list[float] = []
        head_losses: dict[str, list[float]] = {h: [] for h in self.heads}
        stop: Literal["completed", "max_seconds", "callback"] = "completed"
        checkpoint: Path | None = None
        start_step = self.step
        with _num_threads(cfg.threads):
            t0 = time.perf_counter()
            bar = tqdm(
                total=total,
                initial=self.step,
                disable=not cfg.progress,
                desc="field",
                unit="step",
                leave=False,
            )
            try:
                while self.step < total:
                    elapsed = time.perf_counter() - t0
                    if cfg.max_seconds is not None and elapsed >= cfg.max_seconds:
                        stop = "max_seconds"
                        break
                    loss, per_head = self.train_step()
                    losses.append(loss)
                    for h, v in per_head.items():
                        head_losses[h].append(v)
                    elapsed = time.perf_counter() - t0
                    rate = (self.step - start_step) * cfg.batch_size / max(elapsed, 1e-9)
                    bar.update(1)
                    bar.set_postfix(loss=f"{loss:.4f}", samples_s=f"{rate:,.0f}", refresh=False)
                    if cfg.log_every and self.step % cfg.log_every == 0:
                        logger.info(
                            "step %d/%d loss %.4f (%s) tau %.2f, %.0f samples/s",
                            self.step,
                            total,
                            loss,
                            ", ".join(f"{h} {v:.4f}" for h, v in per_head.items()),
                            float(self.loss.temperature().detach()),
                            rate,
                        )
                    if (
                        cfg.checkpoint_every
                        and cfg.checkpoint_path
                        and self.step % cfg.checkpoint_every == 0
                    ):
                        checkpoint = self.save_checkpoint(cfg.checkpoint_path)
                    if progress_callback is not None:
                        progress = TrainProgress(
                            step=self.step,
                            total_steps=total,
                            epoch=self.step / cfg.steps_per_epoch,
                            loss=loss,
                            head_losses=per_head,
                            temperature=float(self.loss.temperature().detach()),
                            samples_per_second=rate,
                            elapsed_s=elapsed,
                        )
                        if progress_callback(progress) is False:
                            stop = "callback"
                            break
            finally:
                bar.close()
            seconds = time.perf_counter() - t0
        if cfg.checkpoint_path and self.step > start_step:
            checkpoint = self.save_checkpoint(cfg.checkpoint_path)
        steps = self.step - start_step
        samples = steps * cfg.batch_size
        return TrainResult(
            steps=steps,
            step=self.step,
            total_steps=total,
            samples=samples,
            seconds=seconds,
            samples_per_second=samples / seconds if seconds > 0 else 0.0,
            losses=losses,
            head_losses=head_losses,
            temperature=float(self.loss.temperature().detach()),
            stop_reason=stop,
            checkpoint=checkpoint,
        )

    # ----------------------------------------------------------------------------- checkpoints

    def _optimizer_params(self) -> list[Tensor]:
        return [p for g in self.optimizer.param_groups for p in g["params"]]

    def checkpoint_tensors(self) -> tuple[dict[str, Tensor], dict[str, str]]:
        """The checkpoint's tensors and metadata (what :meth:`save_checkpoint` writes)."""
        tensors: dict[str, Tensor] = {f"model.{k}": v for k, v in self.model.tensors().items()}
        tensors.update(
            {f"loss.{k}": v.detach().contiguous().cpu() for k, v in self.loss.state_dict().items()}
        )
        state = self.optimizer.state_dict()["state"]
        for i, p in enumerate(self._optimizer_params()):
            for key, value in state.get(i, {}).items():
                if isinstance(value, Tensor):
                    tensors[f"adam.{self._param_names[id(p)]}.{key}"] = (
                        value.detach().contiguous().cpu()
                    )
        if self.lazy_optimizer is not None:
            for key, value in self.lazy_optimizer.state_tensors().items():
                tensors[f"lazy.{key}"] = value.detach().contiguous().cpu()
        tensors["rng.sampler"] = self.generator.get_state()
        metadata = {
            "format": CHECKPOINT_FORMAT,
            "version": str(CHECKPOINT_VERSION),
            "step": str(self.step),
            "field": json.dumps(self.model.metadata()),
            "train_config": json.dumps(self.config.to_dict()),
            "heads": json.dumps(self.heads),
        }
        return tensors, metadata

    def save_checkpoint(self, path: str | Path) -> Path:
        """Write model + optimizer state + step + RNG to ``path`` (safetensors, atomically)."""
        tensors, metadata = self.checkpoint_tensors()
        return write_tensors(path, tensors, metadata)

    @staticmethod
    def read_checkpoint(path: str | Path) -> tuple[dict[str, Tensor], dict[str, str]]:
        tensors, metadata = read_tensors(path, "checkpoint")
        if metadata.get("format") != CHECKPOINT_FORMAT or metadata.get("version") != str(
            CHECKPOINT_VERSION
        ):
            raise BundleError(
                f"{path}: not a TopoField training checkpoint v{CHECKPOINT_VERSION} "
                f"(format {metadata.get('format')!r}, version {metadata.get('version')!r})"
            )
        return tensors, metadata

    def load_checkpoint(self, path: str | Path) -> None:
        """Restore model, loss, optimizer state, step and sampler RNG from ``path``."""
        tensors, metadata = self.read_checkpoint(path)
        if json.loads(metadata["heads"]) != self.heads:
            raise BundleError(
                f"{path}: checkpoint trains heads {metadata['heads']}, this trainer {self.heads}"
            )

        def pick(prefix: str) -> dict[str, Tensor]:
            return {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}

        try:
            self.model.load_state_dict(pick("model."), strict=True)
            self.loss.load_state_dict(pick("loss."), strict=True)
        except RuntimeError as exc:
            raise BundleError(f"{path}: checkpoint does not match this model ({exc})") from exc
        sd = self.optimizer.state_dict()
        adam = pick("adam.")
        state: dict[int, dict[str, Tensor]] = {}
        for i, p in enumerate(self._optimizer_params()):
            name = self._param_names[id(p)]
            entry = {k[len(name) + 1 :]: v for k, v in adam.items() if k.startswith(name + ".")}
            if entry:
                state[i] = entry
        sd["state"] = state
        self.optimizer.load_state_dict(sd)
        if self.lazy_optimizer is not None:
            lazy = pick("lazy.")
            if lazy:
                self.lazy_optimizer.load_state_tensors(
                    {k: v.to(self.device) for k, v in lazy.items()}
                )
        self.generator.set_state(tensors["rng.sampler"])
        self.step = int(metadata["step"])
        enc = self.model.encoding
        if isinstance(enc, HashGridEncoding):
            enc.release_buffers()

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        targets: LOPTargets,
        device: torch.device | str = "cpu",
        config: TrainConfig | None = None,
    ) -> Trainer:
        """A trainer (model rebuilt from the checkpoint's metadata) ready to continue ``fit``."""
        _, metadata = cls.read_checkpoint(path)
        model = TopoFieldModel.from_metadata(
            json.loads(metadata["field"]), device=device, source=str(path)
        )
        cfg = (
            config
            if config is not None
            else TrainConfig.from_dict(json.loads(metadata["train_config"]))
        )
        trainer = cls(model, targets, cfg, device)
        trainer.load_checkpoint(path)
        return trainer


def train_field(
    targets: LOPTargets,
    preset: str = "cpu",
    device: torch.device | str = "cpu",
    progress_callback: Callable[[TrainProgress], bool | None] | None = None,
    **overrides: Any,
) -> tuple[TopoFieldModel, TrainResult]:
    """Build a field for ``targets`` from a preset and train it.

    ``overrides`` are field names of :class:`FieldConfig` or :class:`TrainConfig`
    (e.g. ``log2_hashmap_size=16, max_seconds=20``). The model's bounds are the targets' xyz
    extent; its initialisation is seeded with the training seed.
    """
    fc, tc = get_preset(preset)
    field_keys = {f.name for f in dataclasses.fields(FieldConfig)}
    train_keys = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = set(overrides) - field_keys - train_keys
    if unknown:
        raise UnknownNameError(
            f"unknown training options {sorted(unknown)}; known: {', '.join(sorted(field_keys | train_keys))}"
        )
    fc = dataclasses.replace(fc, **{k: v for k, v in overrides.items() if k in field_keys})
    tc = dataclasses.replace(tc, **{k: v for k, v in overrides.items() if k in train_keys})
    if len(targets) == 0:
        raise ValueError("no target points to train on")
    lo, hi = targets.xyz.min(axis=0), targets.xyz.max(axis=0)
    model = TopoFieldModel(fc, targets.head_dims(), (lo, hi), device=device, seed=tc.seed)
    trainer = Trainer(model, targets, tc, device)
    result = trainer.fit(progress_callback=progress_callback)
    return model, result
