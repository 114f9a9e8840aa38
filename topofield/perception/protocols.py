"""What every encoder and detector promises at its boundary, and the checks that enforce it.

Three roles (docs/architecture.md, module map: `perception/`):

- :class:`TextEncoder` — strings to unit vectors (SBERT, CLIP's text tower).
- :class:`ImageEncoder` — RGB images to unit vectors (CLIP's image tower, the weight-free
  appearance descriptor). When ``supports_text`` is true the object is also a
  :class:`TextEncoder` whose vectors live in the same space as its image vectors.
- :class:`Detector` — a frame to object masks with labels and scores.

Every embedding that leaves an encoder is ``float32``, shape ``(n, dim)`` and L2-normalised
row by row; an empty input list gives a ``(0, dim)`` array. Bad input raises
:class:`~topofield.errors.InputError` before any model runs. Implementations call
:func:`check_texts`, :func:`check_images` and :func:`l2_normalise` so they all agree.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, cast, runtime_checkable

import numpy as np

from topofield.errors import InputError

if TYPE_CHECKING:
    from topofield.scan.frame import Frame
    from topofield.scan.instances import InstanceTable

__all__ = [
    "Detection",
    "Detector",
    "ImageEncoder",
    "TextEncoder",
    "TextNotSupportedError",
    "check_images",
    "check_texts",
    "filter_detections",
    "l2_normalise",
]


class TextNotSupportedError(InputError):
    """A text query was sent to an image encoder that has no text tower (``supports_text`` false)."""


@runtime_checkable
class TextEncoder(Protocol):
    """Strings -> unit vectors."""

    # read-only properties: a plain attribute satisfies them, and so does CachedTextEncoder's
    @property
    def name(self) -> str:
        """Identifies the encoder *and its weights* (e.g. ``"sbert:sentence-transformers/all-MiniLM-L6-v2"``);
        vectors from encoders with different names are not comparable."""
        ...

    @property
    def dim(self) -> int:
        """Length of each embedding."""
        ...

    def encode_texts(self, texts: list[str]) -> np.ndarray:
        """``(len(texts), dim)`` float32, L2-normalised rows, in input order."""
        ...


@runtime_checkable
class ImageEncoder(Protocol):
    """RGB images -> unit vectors.

    When ``supports_text`` is true the encoder also has ``encode_texts`` (it is a
    :class:`TextEncoder` too) and its text vectors are comparable with its image vectors; when
    false, ``encode_texts`` (if present) raises :class:`TextNotSupportedError`.
    """

    name: str
    """Identifies the encoder and its weights (e.g. ``"clip:openai/clip-vit-base-patch32"``)."""
    dim: int
    """Length of each embedding."""
    supports_text: bool
    """Whether text queries can be embedded into the same space."""

    def encode_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Images, each (H, W, 3) uint8 RGB of any size -> ``(n, dim)`` float32 L2-normalised."""
        ...


@dataclass(frozen=True, eq=False)
class Detection:
    """One detected object in one frame."""

    mask: np.ndarray
    """(H, W) bool, the object's pixels (same grid as the frame)."""
    bbox: tuple[int, int, int, int]
    """``(x0, y0, x1, y1)`` integer pixels, ``x1``/``y1`` exclusive: the mask's tight box."""
    label: str
    """Object class, e.g. ``"sink"``."""
    score: float
    """Confidence in [0, 1] (annotations: 1.0)."""
    instance_id: int | None = None
    """The scan's instance id when the detection comes from annotations, else None."""

    def __post_init__(self) -> None:
        if self.mask.ndim != 2 or self.mask.dtype != np.bool_:
            raise InputError(
                f"detection mask must be (H, W) bool, got {self.mask.shape} {self.mask.dtype}"
            )
        x0, y0, x1, y1 = self.bbox
        h, w = self.mask.shape
        if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
            raise InputError(f"detection bbox {self.bbox} is empty or outside a {w}x{h} image")
        if not (0.0 <= self.score <= 1.0):
            raise InputError(f"detection score must be in [0, 1], got {self.score}")
        if not self.label.strip():
            raise InputError("detection label must be a non-empty string")

    @property
    def area(self) -> int:
        """Number of mask pixels."""
        return int(np.count_nonzero(self.mask))

    def crop(self, image: np.ndarray, pad: float = 0.0) -> np.ndarray:
        """The (h, w, C) part of ``image`` inside the box, grown by ``pad`` x the box size per side.

        ``image`` is on the same pixel grid as the mask (a frame's ``rgb``). The crop is clipped
        to the image and is a copy.
        """
        h, w = self.mask.shape
        if image.shape[:2] != (h, w):
            raise InputError(f"image is {image.shape[:2]} but the detection mask is {(h, w)}")
        x0, y0, x1, y1 = self.bbox
        dx, dy = round(pad * (x1 - x0)), round(pad * (y1 - y0))
        return image[max(0, y0 - dy) : min(h, y1 + dy), max(0, x0 - dx) : min(w, x1 + dx)].copy()


@runtime_checkable
class Detector(Protocol):
    """A frame -> objects in it.

    ``min_score`` is the confidence below which detections are dropped (the paper keeps map
    vertices at 0.6). Annotation-based detectors read ``frame.instances`` and the scan's
    ``instance_table``; an open-vocabulary detector ignores the table and returns
    ``instance_id=None``.
    """

    name: str
    """Identifies the detector (and its weights, if any)."""
    min_score: float
    """Detections scoring below this are not returned."""

    def detect(self, frame: Frame, instance_table: InstanceTable | None = None) -> list[Detection]:
        """The detections of ``frame`` with ``score >= min_score``, largest first."""
        ...


def filter_detections(detections: Sequence[Detection], min_score: float) -> list[Detection]:
    """Detections with ``score >= min_score``, largest mask first (ties: higher score first)."""
    kept = [d for d in detections if d.score >= min_score]
    return sorted(kept, key=lambda d: (-d.area, -d.score))


def check_texts(texts: object) -> list[str]:
    """Validate a batch of texts: a list (or tuple) of non-blank strings.

    Raises :class:`InputError` naming the offending entry. A bare string is refused (iterating
    it would encode single characters).
    """
    if isinstance(texts, str):
        raise InputError("texts must be a list of strings, got a single string; wrap it: [text]")
    if not isinstance(texts, Sequence):
        raise InputError(f"texts must be a list of strings, got {type(texts).__name__}")
    out = list(texts)
    for i, t in enumerate(out):
        if not isinstance(t, str):
            raise InputError(f"texts[{i}] must be a string, got {type(t).__name__}")
        if not t.strip():
            raise InputError(f"texts[{i}] is empty or whitespace; every text needs words")
    return out


def check_images(images: object) -> list[np.ndarray]:
    """Validate a batch of images: each an (H, W, 3) uint8 RGB array with H, W >= 1.

    Accepts a list/tuple of arrays or one (N, H, W, 3) uint8 array. Raises :class:`InputError`
    naming the offending entry and what it should be.
    """
    if isinstance(images, np.ndarray):
        if images.ndim == 4:
            images = list(images)
        else:
            raise InputError(
                f"images must be a list of (H, W, 3) uint8 arrays or one (N, H, W, 3) array, "
                f"got an array of shape {images.shape}; wrap a single image: [image]"
            )
    if not isinstance(images, Sequence) or isinstance(images, str | bytes):
        raise InputError(
            f"images must be a list of (H, W, 3) uint8 arrays, got {type(images).__name__}"
        )
    out = list(images)
    for i, im in enumerate(out):
        if not isinstance(im, np.ndarray):
            raise InputError(f"images[{i}] must be a numpy array, got {type(im).__name__}")
        if im.ndim != 3 or im.shape[2] != 3:
            hint = " (grayscale? stack it to 3 channels)" if im.ndim == 2 else ""
            hint = " (RGBA? drop the alpha channel)" if im.ndim == 3 and im.shape[2] == 4 else hint
            raise InputError(f"images[{i}] must be (H, W, 3) RGB, got shape {im.shape}{hint}")
        if im.dtype != np.uint8:
            raise InputError(f"images[{i}] must be uint8 (0..255), got {im.dtype}")
        if im.shape[0] < 1 or im.shape[1] < 1:
            raise InputError(f"images[{i}] is empty: shape {im.shape}")
    return out


def l2_normalise(x: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Rows of ``x`` (n, d) scaled to unit L2 norm, as float32 (an all-zero row stays zero)."""
    x = np.asarray(x, dtype=np.float32)
    norms = np.linalg.norm(x, axis=-1, keepdims=True)
    return cast(np.ndarray, (x / np.maximum(norms, eps)).astype(np.float32, copy=False))
