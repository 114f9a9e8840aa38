"""Shared fixtures: the real bundled sentence encoder and a tiny random CLIP checkpoint."""

from __future__ import annotations

from pathlib import Path

import pytest

from topofield.perception import ClipEncoder, SbertTextEncoder, get_image_encoder, save_random_clip


@pytest.fixture(scope="session")
def sbert() -> SbertTextEncoder:
    """The bundled all-MiniLM-L6-v2 (sha256-checked), loaded once."""
    return SbertTextEncoder(device="cpu")


@pytest.fixture(scope="session")
def tiny_clip_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A randomly initialised tiny CLIP saved like a real checkpoint directory."""
    return save_random_clip(tmp_path_factory.mktemp("tiny-clip"), size="tiny", seed=0)


@pytest.fixture(scope="module")
def clip(tiny_clip_dir: Path) -> ClipEncoder:
    """The tiny CLIP as the ``clip`` image encoder (batches of 2)."""
    enc = get_image_encoder("clip", model=tiny_clip_dir, batch_size=2)
    assert isinstance(enc, ClipEncoder)
    return enc
