"""The weight-free appearance descriptor: shape, determinism, invariances, class separation."""

from __future__ import annotations

import numpy as np
import pytest

from topofield.errors import InputError
from topofield.perception import (
    APPEARANCE_DIM,
    AppearanceEncoder,
    ImageEncoder,
    TextNotSupportedError,
    get_image_encoder,
)


@pytest.fixture(scope="module")
def enc() -> AppearanceEncoder:
    enc = get_image_encoder("appearance")
    assert isinstance(enc, AppearanceEncoder)
    return enc


def _pattern(
    kind: str,
    size: tuple[int, int],
    period: float,
    fg: tuple[int, int, int],
    bg: tuple[int, int, int],
    rng: np.random.Generator,
    noise: float = 12.0,
    angle: float = 0.35,
) -> np.ndarray:
    """A (h, w, 3) uint8 patch: ``stripes`` at ``angle`` radians or a ``checker`` board, with
    Gaussian pixel noise of ``noise`` grey levels and a random phase."""
    h, w = size
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    x += rng.uniform(0, period)
    y += rng.uniform(0, period)
    if kind == "stripes":
        on = np.floor((x * np.cos(angle) + y * np.sin(angle)) / (period / 2)) % 2 == 1
    else:
        on = (np.floor(x / (period / 2)) + np.floor(y / (period / 2))) % 2 == 1
    img = np.where(on[..., None], np.array(fg, float), np.array(bg, float))
    img += rng.normal(0.0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


# (size, period): the same pattern seen at different distances (crop sizes and texture scales).
VIEWS = [((24, 24), 6), ((40, 56), 8), ((64, 64), 10), ((120, 90), 16), ((300, 240), 30)]


def _class(kind: str, fg: tuple, bg: tuple, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [_pattern(kind, s, p, fg, bg, rng) for s, p in VIEWS]


def _separation(enc: AppearanceEncoder, a: list, b: list) -> tuple[float, float]:
    """(lowest within-class cosine, highest between-class cosine)."""
    ea, eb = enc.encode_images(a), enc.encode_images(b)
    within = min((ea @ ea.T).min(), (eb @ eb.T).min())
    return float(within), float((ea @ eb.T).max())


RED, PINK, BLUE, NAVY, GREEN, MINT = (
    (200, 30, 30),
    (240, 215, 215),
    (30, 50, 210),
    (20, 20, 60),
    (30, 160, 40),
    (215, 240, 215),
)


def test_shape_dtype_norm(enc: AppearanceEncoder) -> None:
    assert isinstance(enc, ImageEncoder) and not enc.supports_text
    assert enc.dim == APPEARANCE_DIM == 350 and enc.name == "appearance:v1"
    emb = enc.encode_images(_class("stripes", RED, PINK, 0))
    assert emb.shape == (len(VIEWS), 350) and emb.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)
    assert (emb >= 0).all()  # square-rooted histograms
    assert enc.encode_images([]).shape == (0, 350)


@pytest.mark.parametrize(
    "shape", [(1, 1), (1, 7), (2, 2), (8, 8), (8, 30), (31, 17), (64, 64), (240, 320), (480, 640)]
)
def test_any_crop_size(enc: AppearanceEncoder, shape: tuple[int, int]) -> None:
    img = np.random.default_rng(3).integers(0, 256, (*shape, 3), dtype=np.uint8)
    emb = enc.encode_images([img])
    assert emb.shape == (1, 350) and np.isfinite(emb).all()
    assert np.linalg.norm(emb) == pytest.approx(1.0, abs=1e-5)


def test_deterministic_and_batch_independent(enc: AppearanceEncoder) -> None:
    images = [*_class("checker", BLUE, NAVY, 1), np.zeros((5, 9, 3), np.uint8)]
    first = enc.encode_images(images)
    assert np.array_equal(first, enc.encode_images(images))
    alone = np.concatenate([enc.encode_images([im]) for im in images])
    assert np.array_equal(first, alone)
    assert np.array_equal(first[:2], AppearanceEncoder().encode_images(images[:2]))


def test_separates_classes_under_noise_and_scale(enc: AppearanceEncoder) -> None:
    # Red stripes on pink vs blue checkers on navy: colour and texture both differ.
    within, between = _separation(
        enc, _class("stripes", RED, PINK, 2), _class("checker", BLUE, NAVY, 3)
    )
    assert within > 0.95 and between < 0.6


def test_texture_alone_separates(enc: AppearanceEncoder) -> None:
    within, between = _separation(
        enc, _class("stripes", RED, PINK, 4), _class("checker", RED, PINK, 5)
    )
    assert within > between + 0.05


def test_colour_alone_separates(enc: AppearanceEncoder) -> None:
    within, between = _separation(
        enc, _class("stripes", RED, PINK, 6), _class("stripes", GREEN, MINT, 7)
    )
    assert within > between + 0.15


def test_flat_differs_from_textured(enc: AppearanceEncoder) -> None:
    rng = np.random.default_rng(8)
    flat = np.clip(np.full((64, 64, 3), RED, float) + rng.normal(0, 3, (64, 64, 3)), 0, 255)
    striped = _pattern("stripes", (64, 64), 10, RED, (120, 20, 20), rng, noise=3)
    e = enc.encode_images([flat.astype(np.uint8), striped])
    assert float(e[0] @ e[1]) < 0.9


def test_brightness_change_is_tolerated(enc: AppearanceEncoder) -> None:
    img = _pattern("stripes", (64, 64), 10, RED, PINK, np.random.default_rng(9))
    dimmer = (img.astype(float) * 0.85).astype(np.uint8)
    other = _pattern("checker", (64, 64), 10, BLUE, NAVY, np.random.default_rng(10))
    e = enc.encode_images([img, dimmer, other])
    assert float(e[0] @ e[1]) > float(e[0] @ e[2]) + 0.3


def test_no_text(enc: AppearanceEncoder) -> None:
    with pytest.raises(TextNotSupportedError, match="CLIP"):
        enc.encode_texts(["a sink"])
    assert issubclass(TextNotSupportedError, InputError)


def test_bad_images(enc: AppearanceEncoder) -> None:
    with pytest.raises(InputError, match="grayscale"):
        enc.encode_images([np.zeros((8, 8), np.uint8)])
    with pytest.raises(InputError, match="uint8"):
        enc.encode_images([np.zeros((8, 8, 3), np.float64)])
    with pytest.raises(InputError, match=r"images\[1\] must be a numpy array"):
        enc.encode_images([np.zeros((8, 8, 3), np.uint8), [[1, 2, 3]]])
