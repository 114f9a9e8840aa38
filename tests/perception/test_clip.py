"""CLIP through transformers, on a tiny random checkpoint loaded like a real one."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from topofield.errors import InputError, ModelNotFoundError
from topofield.perception import (
    CachedTextEncoder,
    ClipEncoder,
    ImageEncoder,
    TextEncoder,
    get_image_encoder,
    get_text_encoder,
    save_random_clip,
)


def _images(rng: np.random.Generator) -> list[np.ndarray]:
    shapes = [(8, 8), (3, 3), (240, 320), (480, 640), (17, 5)]
    return [rng.integers(0, 256, (*s, 3), dtype=np.uint8) for s in shapes]


def test_images_dims_and_normalisation(clip: ClipEncoder) -> None:
    assert isinstance(clip, ImageEncoder) and isinstance(clip, TextEncoder)
    assert clip.supports_text and clip.dim == 16
    emb = clip.encode_images(_images(np.random.default_rng(0)))
    assert emb.shape == (5, 16) and emb.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)
    assert clip.encode_images([]).shape == (0, 16)


def test_batches_equal_single_images(clip: ClipEncoder) -> None:
    images = _images(np.random.default_rng(1))
    together = clip.encode_images(images)  # batch_size=2: three forward passes
    alone = np.concatenate([clip.encode_images([im]) for im in images])
    np.testing.assert_allclose(together, alone, atol=1e-5)
    stacked = np.stack([images[2], images[2]])  # one (N, H, W, 3) array is accepted too
    np.testing.assert_allclose(clip.encode_images(stacked), together[[2, 2]], atol=1e-5)


def test_texts_in_the_same_space(clip: ClipEncoder) -> None:
    texts = ["a sink", "a bed in the bedroom", "chair " * 100]  # the last is truncated
    emb = clip.encode_texts(texts)
    assert emb.shape == (3, 16) and emb.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)
    alone = np.concatenate([clip.encode_texts([t]) for t in texts])
    np.testing.assert_allclose(emb, alone, atol=1e-5)
    assert clip.encode_texts([]).shape == (0, 16)
    with pytest.raises(InputError, match="empty"):
        clip.encode_texts([""])


def test_bad_images(clip: ClipEncoder) -> None:
    with pytest.raises(InputError, match="grayscale"):
        clip.encode_images([np.zeros((8, 8), np.uint8)])
    with pytest.raises(InputError, match="uint8"):
        clip.encode_images([np.zeros((8, 8, 3), np.float32)])
    with pytest.raises(InputError, match="RGBA"):
        clip.encode_images([np.zeros((8, 8, 4), np.uint8)])
    with pytest.raises(InputError, match="empty"):
        clip.encode_images([np.zeros((0, 8, 3), np.uint8)])
    with pytest.raises(InputError, match="wrap a single image"):
        clip.encode_images(np.zeros((8, 8, 3), np.uint8))  # type: ignore[arg-type]


def test_text_and_image_encoders_share_one_model(clip: ClipEncoder, tiny_clip_dir: Path) -> None:
    text = get_text_encoder("clip", model=tiny_clip_dir)
    assert isinstance(text, CachedTextEncoder) and text.name == clip.name
    assert text.encoder._clip is clip._clip  # type: ignore[attr-defined]
    np.testing.assert_allclose(
        text.encode_texts(["a lamp"]), clip.encode_texts(["a lamp"]), atol=1e-6
    )


def test_same_seed_same_weights(tmp_path: Path, clip: ClipEncoder) -> None:
    again = ClipEncoder(save_random_clip(tmp_path / "again", size="tiny", seed=0))
    image = [np.full((32, 32, 3), 100, np.uint8)]
    np.testing.assert_allclose(again.encode_images(image), clip.encode_images(image), atol=1e-6)


def test_absent_hub_id_fails_fast(tmp_path: Path) -> None:
    t0 = time.perf_counter()
    with pytest.raises(ModelNotFoundError, match=r"openai/clip-vit-base-patch32.*hf download"):
        get_image_encoder("clip", cache_dir=tmp_path)  # the paper's default, empty hub cache
    assert time.perf_counter() - t0 < 5.0


def test_incomplete_directory(tmp_path: Path, tiny_clip_dir: Path) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(tiny_clip_dir, broken)
    (broken / "preprocessor_config.json").unlink()
    with pytest.raises(ModelNotFoundError, match=r"preprocessor_config\.json"):
        ClipEncoder(broken)
    (broken / "tokenizer.json").unlink()
    with pytest.raises(ModelNotFoundError, match="tokenizer"):
        ClipEncoder(broken)
    with pytest.raises(ModelNotFoundError, match=r"config\.json"):
        ClipEncoder(tmp_path)
