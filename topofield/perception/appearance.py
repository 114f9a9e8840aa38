"""A weight-free image descriptor (registry name ``"appearance"``): the offline image encoder.

When no CLIP weights are on disk the visual head still needs an image-space target, so crops
and views are described by what a few lines of numpy can see:

- **colour**: a soft histogram over hue (12 bins, circular) x brightness (2 bins) for
  coloured pixels, plus 4 lightness bins for grey pixels (a pixel's weight moves from grey to
  colour as its chroma rises from 0.10 to 0.25), on a 1x1 + 2x2 spatial pyramid;
- **texture**: a HOG-like histogram of unsigned gradient orientation (9 bins over 180 degrees,
  soft, weighted by gradient magnitude) plus one "flat" bin holding a fixed magnitude per pixel,
  on a 1x1 + 2x2 + 4x4 pyramid; the flat bin makes a smooth cell differ from a textured one.

Each cell's histogram is L1-normalised and square-rooted (Hellinger), each pyramid level and each
of the two parts is weighted to unit norm, and the concatenation is L2-normalised, so the cosine
of two descriptors is a weighted mean of per-cell Bhattacharyya coefficients (1 = same
histograms). Images whose longer side exceeds :data:`MAX_SIDE` are first box-downsampled to it
(aspect kept), which makes the cost per image bounded and the descriptor mostly scale-free.

It says nothing about words: ``supports_text`` is false and :meth:`AppearanceEncoder.encode_texts`
raises :class:`~topofield.perception.TextNotSupportedError`. Text queries need a CLIP model.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import numpy as np
from PIL import Image

from topofield.perception.protocols import TextNotSupportedError, check_images, l2_normalise

__all__ = ["APPEARANCE_DIM", "MAX_SIDE", "AppearanceEncoder", "appearance_descriptor"]

MAX_SIDE = 128
"""Longer image side, pixels, above which an image is box-downsampled before description."""

HUE_BINS, VALUE_BINS, GREY_BINS = 12, 2, 4
COLOUR_BINS = HUE_BINS * VALUE_BINS + GREY_BINS  # 28
COLOUR_LEVELS = (1, 2)  # cells per side
ORIENT_BINS = 9
GRAD_BINS = ORIENT_BINS + 1  # + the flat bin
GRAD_LEVELS = (1, 2, 4)
FLAT_MAGNITUDE = 0.04
"""Gradient magnitude (intensity in [0, 1] per pixel) each pixel adds to its cell's flat bin."""
CHROMA_GREY, CHROMA_COLOUR = 0.10, 0.25
"""Chroma (max - min of RGB in [0, 1]) below which a pixel is grey / above which it is coloured."""

APPEARANCE_DIM = COLOUR_BINS * sum(n * n for n in COLOUR_LEVELS) + GRAD_BINS * sum(
    n * n for n in GRAD_LEVELS
)
"""Length of the descriptor: 28 x 5 + 10 x 21 = 350."""


def _downsample(img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    if max(h, w) <= MAX_SIDE:
        return img
    scale = MAX_SIDE / max(h, w)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return np.asarray(Image.fromarray(img).resize(size, Image.Resampling.BOX))


def _cell_index(h: int, w: int, n: int) -> np.ndarray:
    """(h, w) intp index of the n x n grid cell of each pixel, row-major."""
    cy = (np.arange(h) * n) // h
    cx = (np.arange(w) * n) // w
    return (cy[:, None] * n + cx[None, :]).astype(np.intp)


def _soft_bins(
    x: np.ndarray, nbins: int, circular: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear split of ``x`` (in bin units, bin centres at integers) between two neighbours.

    Returns ``(lo, hi, frac)``: a value adds ``1 - frac`` to ``lo`` and ``frac`` to ``hi``.
    """
    if circular:  # x in [-1, nbins)
        lo_f = np.floor(x)
        frac = x - lo_f
        lo = lo_f.astype(np.intp)
        lo[lo < 0] += nbins
        hi = lo + 1
        hi[hi == nbins] = 0
    else:
        x = np.clip(x, 0.0, nbins - 1.0)
        lo_f = np.minimum(np.floor(x), nbins - 2.0) if nbins > 1 else np.zeros_like(x)
        frac = x - lo_f
        lo = lo_f.astype(np.intp)
        hi = np.minimum(lo + 1, nbins - 1)
    return lo, hi, frac


def _hist(
    cells: np.ndarray, ncells: int, nbins: int, bins_weights: list[tuple[np.ndarray, np.ndarray]]
) -> np.ndarray:
    """(ncells, nbins) sum of weights per (cell, bin); ``bins_weights`` are (bin, weight) pairs
    of flat per-pixel arrays aligned with ``cells``."""
    out = np.zeros(ncells * nbins, dtype=np.float32)
    base = cells * nbins
    for b, w in bins_weights:  # add.at with matching dtypes beats bincount on numpy 2
        np.add.at(out, base + b, w.astype(np.float32, copy=False))
    return out.reshape(ncells, nbins)


def _pool(hist: np.ndarray, n_from: int, n_to: int) -> np.ndarray:
    """Sum an (n_from^2, B) grid of cell histograms into the coarser (n_to^2, B) grid."""
    f = n_from // n_to
    b = hist.shape[1]
    return cast(
        np.ndarray, hist.reshape(n_to, f, n_to, f, b).sum(axis=(1, 3)).reshape(n_to * n_to, b)
    )


def _hellinger_levels(levels: list[np.ndarray]) -> np.ndarray:
    """Per cell L1 -> sqrt; each level to unit norm (1/sqrt(cells)); the block to unit norm."""
    parts = []
    for hist in levels:
        total = hist.sum(axis=1, keepdims=True)
        cell = np.sqrt(hist / np.maximum(total, 1e-12))
        parts.append(cell.ravel() / np.sqrt(len(hist)))
    return cast(np.ndarray, np.concatenate(parts) / np.sqrt(len(levels)))


def appearance_descriptor(image: np.ndarray) -> np.ndarray:
    """The (APPEARANCE_DIM,) float32 unit descriptor of one (H, W, 3) uint8 RGB image."""
    img = _downsample(image)
    h, w = img.shape[:2]
    planes = np.ascontiguousarray(img.transpose(2, 0, 1), dtype=np.float32)
    planes *= np.float32(1.0 / 255.0)
    r, g, b = planes  # each (h, w) in [0, 1]

    # --- colour: hue x value for coloured pixels, lightness for grey ones -------------------
    mx = np.maximum(np.maximum(r, g), b)
    mn = np.minimum(np.minimum(r, g), b)
    chroma = mx - mn
    safe = np.maximum(chroma, 1e-6)
    hue = np.where(
        mx == r, (g - b) / safe, np.where(mx == g, (b - r) / safe + 2.0, (r - g) / safe + 4.0)
    )
    hue = np.where(hue < 0.0, hue + 6.0, hue)  # [0, 6) sextants: red 0, green 2, blue 4
    colourful = np.clip((chroma - CHROMA_GREY) / (CHROMA_COLOUR - CHROMA_GREY), 0.0, 1.0)
    h_lo, h_hi, h_f = _soft_bins(hue * (HUE_BINS / 6.0) - 0.5, HUE_BINS, circular=True)
    v_lo, v_hi, v_f = _soft_bins(mx * VALUE_BINS - 0.5, VALUE_BINS, circular=False)
    lightness = (r + g + b) * np.float32(1.0 / 3.0)
    g_lo, g_hi, g_f = _soft_bins(lightness * GREY_BINS - 0.5, GREY_BINS, circular=False)
    n2 = COLOUR_LEVELS[-1]
    cells = _cell_index(h, w, n2).ravel()
    col = colourful.ravel()
    grey_w = 1.0 - col
    pairs = []
    for hb, hw in ((h_lo, 1.0 - h_f), (h_hi, h_f)):
        for vb, vw in ((v_lo, 1.0 - v_f), (v_hi, v_f)):
            pairs.append(((vb * HUE_BINS + hb).ravel(), (col * (hw * vw).ravel())))
    base = HUE_BINS * VALUE_BINS
    pairs.append(((base + g_lo).ravel(), grey_w * (1.0 - g_f).ravel()))
    pairs.append(((base + g_hi).ravel(), grey_w * g_f.ravel()))
    colour_fine = _hist(cells, n2 * n2, COLOUR_BINS, pairs)
    colour = _hellinger_levels([_pool(colour_fine, n2, n) for n in COLOUR_LEVELS])

    # --- texture: magnitude-weighted unsigned orientation + flat bin ------------------------
    lum = np.float32(0.299) * r + np.float32(0.587) * g + np.float32(0.114) * b  # (h, w)
    if h >= 3 and w >= 3:  # [1, 2, 1] / 4 blur, separable, edges replicated: tames pixel noise
        p = np.pad(lum, 1, mode="edge")
        p = (p[:-2] + 2.0 * p[1:-1] + p[2:]) * 0.25
        lum = (p[:, :-2] + 2.0 * p[:, 1:-1] + p[:, 2:]) * 0.25
    gx = np.zeros_like(lum)
    gy = np.zeros_like(lum)
    if w >= 2:
        gx = np.gradient(lum, axis=1)
    if h >= 2:
        gy = np.gradient(lum, axis=0)
    mag = np.hypot(gx, gy).ravel()
    # unsigned orientation in [0, pi): arctan of the slope (cheaper than arctan2), folded
    theta = np.arctan(gy / np.where(gx == 0.0, np.float32(1e-12), gx)).ravel()
    theta = np.where(theta < 0.0, theta + np.float32(np.pi), theta)
    o_lo, o_hi, o_f = _soft_bins(theta * (ORIENT_BINS / np.pi) - 0.5, ORIENT_BINS, circular=True)
    n4 = GRAD_LEVELS[-1]
    cells = _cell_index(h, w, n4).ravel()
    flat_bin = np.full_like(o_lo, ORIENT_BINS)
    grad_fine = _hist(
        cells,
        n4 * n4,
        GRAD_BINS,
        [
            (o_lo, mag * (1.0 - o_f)),
            (o_hi, mag * o_f),
            (flat_bin, np.full_like(mag, FLAT_MAGNITUDE)),
        ],
    )
    texture = _hellinger_levels([_pool(grad_fine, n4, n) for n in GRAD_LEVELS])

    desc = np.concatenate([colour, texture]).astype(np.float32)
    return cast(np.ndarray, l2_normalise(desc[None])[0])


class AppearanceEncoder:
    """:func:`appearance_descriptor` as an :class:`~topofield.perception.ImageEncoder`.

    Deterministic, weight-free and CPU-only; ``dim`` = :data:`APPEARANCE_DIM` (350). Crops of
    similar colour and texture score high cosine similarity; it has no notion of object
    classes or words, so it supports image queries only.
    """

    name: str = "appearance:v1"
    """Bump the version when the descriptor's layout or constants change."""
    dim: int = APPEARANCE_DIM
    supports_text: bool = False

    def __init__(self, device: str = "cpu") -> None:
        """``device`` is accepted for a uniform factory signature and ignored (numpy on CPU)."""
        self.device = "cpu"

    def encode_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Images (H, W, 3) uint8 of any size -> ``(n, 350)`` float32 L2-normalised."""
        imgs = check_images(images)
        out = np.empty((len(imgs), self.dim), dtype=np.float32)
        for i, im in enumerate(imgs):
            out[i] = appearance_descriptor(im)
        return out

    def encode_texts(self, texts: list[str]) -> np.ndarray:
        """Always raises: the appearance descriptor has no text space."""
        raise TextNotSupportedError(
            "the 'appearance' image encoder describes colour and texture only and cannot embed "
            "text; text queries need a CLIP model (image encoder 'clip' with local weights, "
            "e.g. openai/clip-vit-base-patch32) or use an image query"
        )

    def __repr__(self) -> str:
        return f"AppearanceEncoder(dim={self.dim})"
