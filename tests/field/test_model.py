"""TopoFieldModel: outputs, normalisation, bounds, safetensors round trip, backend fallback."""

from __future__ import annotations

import json
import logging
import struct
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.field.toy import tiny_field_config as tiny_config
from topofield.errors import BundleError
from topofield.field import FieldConfig, TopoFieldModel

HEADS = {"visual": 24, "region": 16, "semantic": 12}
BOUNDS = ((-1.0, -2.0, 0.0), (3.0, 2.0, 2.5))


@pytest.fixture
def model() -> TopoFieldModel:
    return TopoFieldModel(tiny_config(), HEADS, BOUNDS, device="cpu", seed=3)


def test_outputs_keyed_by_head(model: TopoFieldModel) -> None:
    xyz = torch.rand(7, 3) * 3
    out = model(xyz)
    assert list(out) == list(HEADS)
    for name, dim in HEADS.items():
        assert out[name].shape == (7, dim)
        assert out[name].dtype == torch.float32
    assert list(model(xyz, heads=["region"])) == ["region"]
    with pytest.raises(KeyError, match="unknown heads"):
        model(xyz, heads=["nope"])


def test_embed_is_normalised_float32_and_batch_independent(model: TopoFieldModel) -> None:
    xyz = np.random.default_rng(0).uniform(-1, 3, (101, 3)).astype(np.float32)
    a = model.embed(xyz, batch_size=1000)
    b = model.embed(torch.from_numpy(xyz), batch_size=7)
    for name, dim in HEADS.items():
        assert a[name].shape == (101, dim) and a[name].dtype == torch.float32
        assert torch.allclose(a[name].norm(dim=1), torch.ones(101), atol=1e-5)
        assert torch.allclose(a[name], b[name], atol=1e-6)
    raw = model.embed(xyz, normalise=False, heads=["visual"])
    assert list(raw) == ["visual"]
    assert torch.allclose(raw["visual"], model(torch.from_numpy(xyz))["visual"].detach(), atol=1e-6)
    assert not torch.is_grad_enabled() or not a["visual"].requires_grad


def test_normalises_by_padded_bounds(model: TopoFieldModel) -> None:
    pad = model.config.bounds_padding
    lo = torch.tensor(BOUNDS[0]) - pad
    hi = torch.tensor(BOUNDS[1]) + pad
    u = model.normalise(torch.stack([lo, hi, (lo + hi) / 2, hi + 5]))
    assert torch.allclose(u[0], torch.zeros(3), atol=1e-6)
    assert torch.allclose(u[1], torch.ones(3), atol=1e-6)
    assert torch.allclose(u[2], torch.full((3,), 0.5), atol=1e-6)
    assert torch.allclose(u[3], torch.ones(3))  # outside: clamped
    lo_b, hi_b = model.bounds
    assert np.allclose(lo_b, BOUNDS[0]) and np.allclose(hi_b, BOUNDS[1])


def test_seeded_initialisation_is_deterministic() -> None:
    state = torch.random.get_rng_state()
    a = TopoFieldModel(tiny_config(), HEADS, BOUNDS, seed=5)
    b = TopoFieldModel(tiny_config(), HEADS, BOUNDS, seed=5)
    c = TopoFieldModel(tiny_config(), HEADS, BOUNDS, seed=6)
    assert torch.equal(torch.random.get_rng_state(), state)  # global RNG untouched
    for (ka, va), (_, vb) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(va, vb), ka
    assert not torch.equal(a.heads["visual"].weight, c.heads["visual"].weight)


def test_save_load_round_trip(model: TopoFieldModel, tmp_path: Path) -> None:
    with torch.no_grad():
        model.encoding.table.uniform_(-1, 1)  # non-trivial table
    path = model.save(tmp_path / "field.safetensors")
    raw = path.read_bytes()
    header_len = struct.unpack("<Q", raw[:8])[0]
    header = json.loads(raw[8 : 8 + header_len])  # a safetensors header, not a pickle
    assert header["__metadata__"]["format"] == "topofield-field"
    loaded = TopoFieldModel.load(path, device="cpu")
    assert loaded.config == model.config
    assert loaded.head_dims == model.head_dims and list(loaded.head_dims) == list(HEADS)
    assert all(np.allclose(a, b) for a, b in zip(loaded.bounds, model.bounds, strict=True))
    xyz = torch.rand(50, 3) * 4 - 1
    a, b = model.embed(xyz), loaded.embed(xyz)
    for name in HEADS:
        assert torch.equal(a[name], b[name])


def test_load_errors(tmp_path: Path, model: TopoFieldModel) -> None:
    with pytest.raises(BundleError, match="no such"):
        TopoFieldModel.load(tmp_path / "missing.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a safetensors file")
    with pytest.raises(BundleError, match="readable"):
        TopoFieldModel.load(junk)
    from safetensors.torch import save_file

    other = tmp_path / "other.safetensors"
    save_file({"x": torch.zeros(2)}, str(other), metadata={"format": "something-else"})
    with pytest.raises(BundleError, match="not a TopoField field"):
        TopoFieldModel.load(other)


def test_paper_field_defaults() -> None:
    cfg = FieldConfig()
    assert (cfg.levels, cfg.features_per_level, cfg.log2_hashmap_size) == (18, 8, 20)
    assert (cfg.mlp_depth, cfg.mlp_width) == (1, 600)
    with pytest.raises(ValueError, match="activation"):
        FieldConfig(activation="swish")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="give per_level_scale or finest_resolution"):
        FieldConfig(per_level_scale=None, finest_resolution=None)


def test_tcnn_falls_back_to_torch_with_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="topofield.field.model"):
        m = TopoFieldModel(tiny_config(implementation="tcnn"), HEADS, BOUNDS, device="cpu")
    assert type(m.encoding).__name__ == "HashGridEncoding"
    assert any("tcnn backend unavailable" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("activation", ["gelu", "silu", "tanh"])
def test_activations_and_depth(activation: str) -> None:
    m = TopoFieldModel(tiny_config(activation=activation, mlp_depth=2), {"region": 8}, BOUNDS)
    assert m(torch.zeros(3, 3))["region"].shape == (3, 8)
    m0 = TopoFieldModel(tiny_config(mlp_depth=0), {"region": 8}, BOUNDS)
    assert m0.heads["region"].in_features == m0.encoding.out_dim


def test_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="at least one head"):
        TopoFieldModel(tiny_config(), {}, BOUNDS)
    with pytest.raises(ValueError, match="bounds"):
        TopoFieldModel(tiny_config(), HEADS, ((0, 0), (1, 1)))
    with pytest.raises(ValueError, match="hi < lo"):
        TopoFieldModel(tiny_config(), HEADS, ((1, 1, 1), (0, 0, 0)))
