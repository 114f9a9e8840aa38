"""The sentence encoder on the real bundled all-MiniLM-L6-v2."""

from __future__ import annotations

import shutil
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from topofield.errors import InputError, ModelNotFoundError
from topofield.perception import (
    BUNDLED_SHA256,
    ModelIntegrityError,
    SbertTextEncoder,
    TextEncoder,
    get_text_encoder,
    verify_sha256,
)
from topofield.perception import models as models_mod
from topofield.perception.sbert import bundled_model_dir


def test_bundled_model_embeds_region_words(sbert: SbertTextEncoder) -> None:
    assert isinstance(sbert, TextEncoder)
    assert sbert.dim == 384
    assert sbert.name == "sbert:sentence-transformers/all-MiniLM-L6-v2"
    emb = sbert.encode_texts(["sink in the kitchen", "sink in the bathroom", "bed in the bedroom"])
    assert emb.shape == (3, 384) and emb.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)
    kitchen_bathroom = float(emb[0] @ emb[1])
    kitchen_bedroom = float(emb[0] @ emb[2])
    assert kitchen_bathroom > kitchen_bedroom + 0.2
    # The reference is sentence-transformers' own encoding of the same bundled model (its
    # weights are checked by sha256 on load): our wrapper must give the library's cosines
    # (about 0.84 for kitchen/bathroom), to float32 rounding of a 384-term dot product.
    from sentence_transformers import SentenceTransformer

    ref_model = SentenceTransformer(str(bundled_model_dir()), device="cpu")
    ref = ref_model.encode(
        ["sink in the kitchen", "sink in the bathroom", "bed in the bedroom"],
        normalize_embeddings=True,
        convert_to_numpy=True,
    )
    tol = 384 * float(np.finfo(np.float32).eps)
    assert kitchen_bathroom == pytest.approx(float(ref[0] @ ref[1]), abs=tol)
    assert kitchen_bedroom == pytest.approx(float(ref[0] @ ref[2]), abs=tol)
    np.testing.assert_allclose(emb, ref, atol=tol)


def test_bundled_directory_by_path_is_the_default(sbert: SbertTextEncoder) -> None:
    enc = SbertTextEncoder(str(bundled_model_dir()))
    assert enc.name == sbert.name
    assert enc._model is sbert._model  # one loaded model per directory and device


def test_batch_equals_one_by_one(sbert: SbertTextEncoder) -> None:
    texts = ["sink", "a very long sentence about the chair next to the window " * 3, "lamp", "bed"]
    together = sbert.encode_texts(texts)
    alone = np.concatenate([sbert.encode_texts([t]) for t in texts])
    np.testing.assert_allclose(together, alone, atol=1e-5)


def test_empty_and_bad_texts(sbert: SbertTextEncoder) -> None:
    empty = sbert.encode_texts([])
    assert empty.shape == (0, 384) and empty.dtype == np.float32
    with pytest.raises(InputError, match=r"texts\[1\] is empty"):
        sbert.encode_texts(["sink", "   "])
    with pytest.raises(InputError, match="single string"):
        sbert.encode_texts("sink")  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"texts\[0\] must be a string"):
        sbert.encode_texts([3])  # type: ignore[list-item]


def test_bad_arguments() -> None:
    with pytest.raises(InputError, match="batch_size"):
        SbertTextEncoder(batch_size=0)
    with pytest.raises(InputError, match="unknown device"):
        SbertTextEncoder(device="toaster")
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match="CUDA is not available"):
            SbertTextEncoder(device="cuda")


def test_tampered_copy_is_refused(tmp_path: Path) -> None:
    copy = tmp_path / "minilm"
    shutil.copytree(bundled_model_dir(), copy)
    weights = copy / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0x01
    weights.write_bytes(bytes(data))
    with pytest.raises(
        ModelIntegrityError, match=r"model\.safetensors has sha256 .* expected 53aa5117"
    ):
        SbertTextEncoder(copy, expected_sha256=BUNDLED_SHA256)
    # A mismatch is a kind of "model not available", so callers catching that see it too.
    assert issubclass(ModelIntegrityError, ModelNotFoundError)


def test_missing_pinned_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ModelIntegrityError, match=r"tokenizer\.json is missing"):
        verify_sha256(tmp_path, {"tokenizer.json": BUNDLED_SHA256["tokenizer.json"]}, what="x")


def test_verification_runs_once_per_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "weights.bin"
    f.write_bytes(b"abc")
    digest = models_mod.file_sha256(f)
    calls = []
    real = models_mod.file_sha256
    monkeypatch.setattr(models_mod, "file_sha256", lambda p: calls.append(p) or real(p))
    for _ in range(3):
        verify_sha256(tmp_path, {"weights.bin": digest}, what="x")
    assert len(calls) == 1


def _in_default_hub_cache(repo_id: str) -> bool:
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import LocalEntryNotFoundError

    try:
        snapshot_download(repo_id, local_files_only=True)
    except LocalEntryNotFoundError:
        return False
    return True


@pytest.mark.parametrize("in_default_cache", [True, False])
def test_absent_hub_id_fails_fast_with_instructions(
    in_default_cache: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The default hub cache (offline, nothing downloaded there) and an empty one given explicitly.
    repo_id = "sentence-transformers/all-mpnet-base-v2"
    if in_default_cache and _in_default_hub_cache(repo_id):
        pytest.skip(f"{repo_id} is in this machine's hub cache")
    kw = {} if in_default_cache else {"cache_dir": tmp_path}
    # fast = without trying the network (no clock: a loaded machine says nothing about speed)
    attempts: list[Any] = []

    def no_network(sock: socket.socket, address: Any) -> None:
        attempts.append(address)
        raise OSError(f"a connection to {address} while loading offline")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    monkeypatch.setattr(socket.socket, "connect_ex", no_network)
    with pytest.raises(
        ModelNotFoundError, match="is not a local directory and not in the local Hugging Face cache"
    ) as info:
        get_text_encoder("sbert", model=repo_id, **kw)
    assert attempts == []
    msg = str(info.value)
    assert "sentence-transformers/all-mpnet-base-v2" in msg
    assert "hf download" in msg and "local" in msg


def test_missing_local_directory(tmp_path: Path) -> None:
    with pytest.raises(ModelNotFoundError, match="does not exist"):
        SbertTextEncoder(tmp_path / "nope" / "model")
    with pytest.raises(ModelNotFoundError, match=r"modules\.json"):
        SbertTextEncoder(tmp_path)


def _fake_hub_cache(root: Path, repo_id: str, files: Path) -> Path:
    """Lay ``files`` out as the hub cache does: models--owner--name/{refs/main,snapshots/<rev>}."""
    revision = "1110a243" + "0" * 32
    repo = root / ("models--" + repo_id.replace("/", "--"))
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(revision)
    (repo / "snapshots").mkdir()
    (repo / "snapshots" / revision).symlink_to(files, target_is_directory=True)
    return root


def test_hub_id_from_local_cache(tmp_path: Path, sbert: SbertTextEncoder) -> None:
    cache = _fake_hub_cache(tmp_path, "sentence-transformers/all-MiniLM-L6-v2", bundled_model_dir())
    # A bare name is tried under sentence-transformers/, as sentence-transformers does.
    enc = SbertTextEncoder("all-MiniLM-L6-v2", cache_dir=cache)
    assert enc.name == "sbert:sentence-transformers/all-MiniLM-L6-v2"
    assert enc.directory.is_relative_to(cache)
    texts = ["towel in the bathroom"]
    np.testing.assert_allclose(enc.encode_texts(texts), sbert.encode_texts(texts), atol=1e-6)
