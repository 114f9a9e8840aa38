"""The Topo-Field network: hash-grid encoding -> MLP -> one linear head per target space.

``g: R^3 -> R^d`` is the multiresolution hash encoding of the world point after normalising it by
the scan's (padded) bounds to the unit cube; a small MLP and one linear head per target space
(paper: ``h_v`` for vision-language features, ``h_s`` for semantic features, plus the region head)
map the encoding to the embeddings the contrastive loss compares with the LOP targets. Outputs are
keyed by head name (a :class:`topofield.targets.types.Head` value), never by slice offsets.

Weights are stored as safetensors with the config, head dims and bounds in the file's metadata,
so :meth:`TopoFieldModel.load` rebuilds the model without pickles.
"""

from __future__ import annotations

import contextlib
import json
import logging
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np
import torch
import torch.nn.functional as F
from safetensors import safe_open
from safetensors.torch import save as safetensors_save
from torch import Tensor, nn

from topofield.atomic_files import atomic_write_bytes
from topofield.config.records import config_from_dict, config_to_dict
from topofield.errors import BundleError
from topofield.field import kernels
from topofield.field.encoding import HashGridEncoding
from topofield.field.tcnn import TcnnHashGridEncoding, tcnn_unavailable_reason

__all__ = ["FIELD_FORMAT", "FieldConfig", "TopoFieldModel", "build_encoding"]

logger = logging.getLogger(__name__)

FIELD_FORMAT = "topofield-field"
FIELD_VERSION = 1

_ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "gelu": nn.GELU,
    "silu": nn.SiLU,
    "tanh": nn.Tanh,
}


@dataclass
class FieldConfig:
    """Architecture of the field. Defaults are the paper's (Sec. "Training").

    The head output dims are not part of the config: they come from the targets and are passed
    to :class:`TopoFieldModel` when it is built.
    """

    levels: int = 18
    """Hash-grid levels L (paper: 18)."""
    features_per_level: int = 8
    """Features per level F; the encoding has L * F dims (paper: 8, so d = 144)."""
    log2_hashmap_size: int = 20
    """log2 of the table rows per level (paper: 20)."""
    base_resolution: float = 16.0
    """Coarsest grid resolution N_min over the padded scan bounds (CLIP-Field/Topo-Field: 16)."""
    per_level_scale: float | None = 2.0
    """Resolution growth b from one level to the next (paper's code: 2). Set None to derive it
    from ``finest_resolution``."""
    finest_resolution: float | None = None
    """Finest resolution N_max; used only when ``per_level_scale`` is None,
    then ``b = exp((ln N_max - ln N_min) / (L - 1))``."""
    mlp_depth: int = 1
    """Hidden layers of the MLP between the encoding and the heads (paper: 1); 0 puts the heads
    directly on the encoding."""
    mlp_width: int = 600
    """Width of each hidden layer (paper: 600)."""
    activation: Literal["relu", "gelu", "silu", "tanh"] = "relu"
    """Activation after each hidden layer."""
    implementation: Literal["torch", "tcnn"] = "torch"
    """Hash-grid backend: pure PyTorch (CPU and CUDA), or tiny-cuda-nn (CUDA; falls back to
    torch with a logged warning when tinycudann or CUDA is missing)."""
    backward: Literal["buffered", "autograd"] = "buffered"
    """Torch backend's table gradient: "buffered" writes the exact dense gradient through a kept
    buffer, touching only looked-up rows (fast); "autograd" is a plain lookup whose gradient is a
    fresh zero-filled table every step (the slow reference)."""
    bounds_padding: float = 0.1
    """Metres added on every side of the scan bounds before normalising to the unit cube, so
    points slightly outside the scanned volume still land inside the grid."""

    def __post_init__(self) -> None:
        if self.levels < 1 or self.features_per_level < 1:
            raise ValueError("levels and features_per_level must be >= 1")
        if self.mlp_depth < 0 or self.mlp_width < 1:
            raise ValueError("mlp_depth must be >= 0 and mlp_width >= 1")
        if self.activation not in _ACTIVATIONS:
            raise ValueError(
                f"unknown activation {self.activation!r}; known: {', '.join(_ACTIVATIONS)}"
            )
        if self.implementation not in ("torch", "tcnn"):
            raise ValueError(
                f"implementation must be 'torch' or 'tcnn', got {self.implementation!r}"
            )
        if self.per_level_scale is None and self.finest_resolution is None:
            raise ValueError("give per_level_scale or finest_resolution")
        if self.bounds_padding < 0:
            raise ValueError("bounds_padding must be >= 0")

    def resolved_per_level_scale(self) -> float:
        """The growth factor b, derived from ``finest_resolution`` when ``per_level_scale`` is None."""
        if self.per_level_scale is not None:
            return float(self.per_level_scale)
        assert self.finest_resolution is not None
        if self.levels == 1:
            return 1.0
        return float(
            np.exp(
                (np.log(self.finest_resolution) - np.log(self.base_resolution)) / (self.levels - 1)
            )
        )

    def to_dict(self) -> dict[str, Any]:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FieldConfig:
        return config_from_dict(cls, data)


def read_tensors(path: str | Path, what: str) -> tuple[dict[str, Tensor], dict[str, str]]:
    """Every tensor (on the CPU) and the metadata of a safetensors file; a missing or unreadable
    file is a :class:`BundleError` naming it as ``what``."""
    path = Path(path)
    if not path.is_file():
        raise BundleError(f"{path}: no such {what}")
    try:
        with safe_open(str(path), framework="pt", device="cpu") as fh:
            metadata = fh.metadata() or {}
            tensors = {k: fh.get_tensor(k) for k in fh.keys()}  # noqa: SIM118 -- safe_open API
    except Exception as exc:  # safetensors raises its own error types
        raise BundleError(f"{path}: not a readable safetensors file ({exc})") from exc
    return tensors, metadata


def write_tensors(path: str | Path, tensors: dict[str, Tensor], metadata: dict[str, str]) -> Path:
    """Write a safetensors file atomically."""
    path = Path(path)
    atomic_write_bytes(path, safetensors_save(tensors, metadata=metadata))
    return path


def build_encoding(config: FieldConfig, device: torch.device) -> nn.Module:
    """The hash-grid encoding of ``config`` for ``device``; tcnn falls back to torch with a warning."""
    scale = config.resolved_per_level_scale()
    if config.implementation == "tcnn":
        reason = tcnn_unavailable_reason(device)
        if reason is None:
            return TcnnHashGridEncoding(
                config.levels,
                config.features_per_level,
                config.log2_hashmap_size,
                config.base_resolution,
                scale,
            )
        logger.warning("hash grid: tcnn backend unavailable (%s); using the torch backend", reason)
    return HashGridEncoding(
        levels=config.levels,
        features_per_level=config.features_per_level,
        log2_hashmap_size=config.log2_hashmap_size,
        base_resolution=config.base_resolution,
        per_level_scale=scale,
        backward=config.backward,
    )


@contextlib.contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """Seed torch's CPU RNG inside the block and restore it afterwards."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def _as_bounds(bounds: tuple[Any, Any]) -> tuple[np.ndarray, np.ndarray]:
    lo = np.asarray(bounds[0], dtype=np.float64).reshape(-1)
    hi = np.asarray(bounds[1], dtype=np.float64).reshape(-1)
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError(
            f"bounds must be two 3-vectors (lo, hi), got shapes {lo.shape}, {hi.shape}"
        )
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("bounds must be finite")
    if np.any(hi < lo):
        raise ValueError(f"bounds hi < lo: lo={lo.tolist()}, hi={hi.tolist()}")
    return lo, hi


class TopoFieldModel(nn.Module):
    """Hash-grid field with one linear head per target space.

    Args:
        config: the architecture.
        head_dims: head name -> output dim, in the order the heads are built (e.g.
            ``targets.head_dims()``).
        bounds: ``(lo, hi)`` world-frame corners of the scan in metres, each a 3-vector; points are
            normalised to the unit cube by these bounds padded by ``config.bounds_padding``.
        device: where the parameters live (chosen once by the caller).
        seed: seed of the parameter initialisation (deterministic; the global RNG is untouched).
    """

    # buffers (register_buffer in __init__), typed for mypy: nn.Module.__getattr__ is not
    _origin: Tensor  # (3,) float32 world metres
    _inv_extent: Tensor  # (3,) float32 1 / metres

    def __init__(
        self,
        config: FieldConfig,
        head_dims: Mapping[str, int],
        bounds: tuple[Any, Any],
        device: torch.device | str = "cpu",
        seed: int = 0,
    ) -> None:
        super().__init__()
        if not head_dims:
            raise ValueError("a field needs at least one head")
        for name, dim in head_dims.items():
            if not isinstance(name, str) or not name or int(dim) < 1:
                raise ValueError(f"bad head {name!r}: {dim}")
        self.config = config
        self.head_dims: dict[str, int] = {str(k): int(v) for k, v in head_dims.items()}
        lo, hi = _as_bounds(bounds)
        self._bounds_lo, self._bounds_hi = lo, hi
        device = torch.device(device)

        pad = config.bounds_padding
        origin = lo - pad
        extent = np.maximum(hi - lo + 2 * pad, 1e-6)
        with _seeded(seed):
            self.encoding = build_encoding(config, device)
            act = _ACTIVATIONS[config.activation]
            layers: list[nn.Module] = []
            width_in = cast(int, self.encoding.out_dim)  # every encoding has an int out_dim
            for _ in range(config.mlp_depth):
                layers += [nn.Linear(width_in, config.mlp_width), act()]
                width_in = config.mlp_width
            self.mlp = nn.Sequential(*layers)
            self.heads = nn.ModuleDict(
                {name: nn.Linear(width_in, dim) for name, dim in self.head_dims.items()}
            )
        self.register_buffer(
            "_origin", torch.tensor(origin, dtype=torch.float32), persistent=False
        )  # (3,)
        self.register_buffer(
            "_inv_extent", torch.tensor(1.0 / extent, dtype=torch.float32), persistent=False
        )
        self.to(device)

    # ----------------------------------------------------------------------------- properties

    @property
    def device(self) -> torch.device:
        return self._origin.device

    @property
    def head_names(self) -> list[str]:
        return list(self.head_dims)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The unpadded ``(lo, hi)`` scan bounds in metres."""
        return self._bounds_lo.copy(), self._bounds_hi.copy()

    @property
    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    # ----------------------------------------------------------------------------- compute

    def normalise(self, xyz: Tensor) -> Tensor:
        """(N, 3) world metres -> (N, 3) unit-cube coordinates (clamped to [0, 1])."""
        return ((xyz.float() - self._origin) * self._inv_extent).clamp(0.0, 1.0)

    def features(self, xyz: Tensor) -> Tensor:
        """(N, 3) world metres -> (N, W) last hidden features (the input of every head).

        The encoding always runs in float32 (autocast off); under an autocast context the MLP
        runs in its lower precision.
        """
        with torch.autocast(device_type=self.device.type, enabled=False):
            enc = self.encoding(self.normalise(xyz))  # (N, L * F)
        return cast(Tensor, self.mlp(enc))

    @torch.no_grad()
    def features_numpy(self, xyz: np.ndarray) -> np.ndarray | None:
        """:meth:`features` in numpy for a few points on the CPU (what a robot's one-point
        query costs is call overhead: ~1 us per numpy call against ~20 us per torch op), or
        None where it does not apply (another device, the tcnn encoding). Equal to
        :meth:`features` within float32 rounding."""
        if self.device.type != "cpu" or not isinstance(self.encoding, HashGridEncoding):
            return None
        unit = self.unit_numpy(xyz)
        if kernels.available():
            h = self.encoding.lookup_compiled(unit, threads=1)  # (N, L * F)
        else:
            h = self.encoding.lookup_numpy(unit)
        return self.mlp_numpy(h)

    def unit_numpy(self, xyz: np.ndarray) -> np.ndarray:
        """(N, 3) world metres -> (N, 3) float32 in the unit cube (:meth:`normalise`, clamped)."""
        origin, inv = self._origin.cpu().numpy(), self._inv_extent.cpu().numpy()
        return cast(
            np.ndarray, np.clip((np.asarray(xyz, dtype=np.float32) - origin) * inv, 0.0, 1.0)
        )

    @torch.no_grad()
    def encode_compiled(self, xyz: np.ndarray) -> np.ndarray | None:
        """(N, 3) world metres -> (N, L * F) encodings through the compiled CPU kernel on all
        of torch's threads, or None where it does not apply (no numba, another device, the tcnn
        encoding, a non-float32 table)."""
        if (
            self.device.type != "cpu"
            or not isinstance(self.encoding, HashGridEncoding)
            or self.encoding.table.dtype != torch.float32
            or not kernels.available()
        ):
            return None
        return self.encoding.lookup_compiled(self.unit_numpy(xyz))

    def mlp_numpy(self, h: np.ndarray) -> np.ndarray | None:
        """The MLP in numpy (a few rows), or None for a layer it does not know."""
        for layer in self.mlp:
            if isinstance(layer, nn.Linear):
                h = h @ layer.weight.detach().numpy().T + layer.bias.detach().numpy()
            elif isinstance(layer, nn.ReLU):
                h = np.maximum(h, 0.0)
            elif isinstance(layer, nn.Tanh):
                h = np.tanh(h)
            elif isinstance(layer, nn.SiLU):
                h = h / (1.0 + np.exp(-h))
            elif isinstance(layer, nn.GELU):
                from scipy.special import erf

                h = 0.5 * h * (1.0 + erf(h / np.float32(np.sqrt(2.0))))
            else:
                return None
        return np.asarray(h, dtype=np.float32)

    def forward(self, xyz: Tensor, heads: Sequence[str] | None = None) -> dict[str, Tensor]:
        """Raw (unnormalised) head outputs.

        Args:
            xyz: (N, 3) world points, metres, on the model's device.
            heads: the heads to compute (default: all).

        Returns:
            head name -> (N, D_head) tensor (float32, or bf16 under autocast).
        """
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise ValueError(f"xyz must be (N, 3), got {tuple(xyz.shape)}")
        names = self._check_heads(heads)
        h = self.features(xyz)
        return {name: self.heads[name](h) for name in names}

    @torch.no_grad()
    def embed(
        self,
        xyz: Tensor | np.ndarray,
        batch_size: int = 65536,
        normalise: bool = True,
        heads: Sequence[str] | None = None,
        out_device: torch.device | str | None = None,
    ) -> dict[str, Tensor]:
        """Batched inference without gradients.

        Args:
            xyz: (N, 3) world points, metres (tensor or array; any device).
            batch_size: points per forward pass.
            normalise: L2-normalise every output row (the space the loss compares in).
            heads: the heads to compute (default: all).
            out_device: where the outputs go (default: the model's device).

        Returns:
            head name -> (N, D_head) float32 tensor.
        """
        if batch_size < 1:
            raise ValueError("batch_size must be >= 1")
        pts = torch.as_tensor(np.asarray(xyz) if not isinstance(xyz, Tensor) else xyz)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"xyz must be (N, 3), got {tuple(pts.shape)}")
        names = self._check_heads(heads)
        dest = torch.device(out_device) if out_device is not None else self.device
        out = {
            name: torch.empty(len(pts), self.head_dims[name], dtype=torch.float32, device=dest)
            for name in names
        }
        was_training = self.training
        self.eval()
        try:
            for start in range(0, len(pts), batch_size):
                chunk = pts[start : start + batch_size].to(self.device, dtype=torch.float32)
                res = self.forward(chunk, names)
                for name in names:
                    y = res[name].float()
                    if normalise:
                        y = F.normalize(y, dim=-1)
                    out[name][start : start + len(chunk)] = y.to(dest)
        finally:
            self.train(was_training)
        return out

    def _check_heads(self, heads: Sequence[str] | None) -> list[str]:
        if heads is None:
            return self.head_names
        names = [str(getattr(h, "value", h)) for h in heads]
        unknown = [h for h in names if h not in self.head_dims]
        if unknown:
            raise KeyError(f"unknown heads {unknown}; this field has {self.head_names}")
        return names

    # ----------------------------------------------------------------------------- persistence

    def metadata(self) -> dict[str, str]:
        """What :meth:`load` needs to rebuild the model (safetensors metadata is str -> str)."""
        return {
            "format": FIELD_FORMAT,
            "version": str(FIELD_VERSION),
            "config": json.dumps(self.config.to_dict()),
            "head_dims": json.dumps([[k, v] for k, v in self.head_dims.items()]),
            "bounds": json.dumps([self._bounds_lo.tolist(), self._bounds_hi.tolist()]),
            "encoding": type(self.encoding).__name__,
        }

    def tensors(self) -> dict[str, Tensor]:
        """The state dict as contiguous CPU tensors (what :meth:`save` writes)."""
        return {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}

    def save(self, path: str | Path) -> Path:
        """Write weights + metadata to ``path`` (safetensors, atomically)."""
        return write_tensors(path, self.tensors(), self.metadata())

    @classmethod
    def from_metadata(
        cls,
        metadata: Mapping[str, str],
        device: torch.device | str = "cpu",
        source: str = "metadata",
    ) -> TopoFieldModel:
        """An (untrained) model with the architecture, heads and bounds recorded in ``metadata``."""
        if metadata.get("format") != FIELD_FORMAT:
            raise BundleError(
                f"{source}: not a TopoField field (format {metadata.get('format')!r})"
            )
        if metadata.get("version") != str(FIELD_VERSION):
            raise BundleError(
                f"{source}: field version {metadata.get('version')!r}, this code reads {FIELD_VERSION}"
            )
        try:
            config = FieldConfig.from_dict(json.loads(metadata["config"]))
            head_dims = {str(k): int(v) for k, v in json.loads(metadata["head_dims"])}
            lo, hi = json.loads(metadata["bounds"])
        except (KeyError, ValueError, TypeError) as exc:
            raise BundleError(f"{source}: malformed field metadata ({exc})") from exc
        model = cls(config, head_dims, (lo, hi), device=device)
        if metadata.get("encoding") not in (None, type(model.encoding).__name__):
            raise BundleError(
                f"{source}: saved with the {metadata['encoding']} backend, which is not available here "
                f"(got {type(model.encoding).__name__}); the backends' tables are not interchangeable"
            )
        return model

    @classmethod
    def load(cls, path: str | Path, device: torch.device | str = "cpu") -> TopoFieldModel:
        """Rebuild a model saved by :meth:`save` (no pickles) on ``device``."""
        tensors, metadata = read_tensors(path, "field file")
        model = cls.from_metadata(metadata, device=device, source=str(path))
        try:
            model.load_state_dict(tensors, strict=True)
        except RuntimeError as exc:
            raise BundleError(
                f"{path}: weights do not match the recorded architecture ({exc})"
            ) from exc
        return model
