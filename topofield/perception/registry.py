"""Encoders and detectors by name.

=========== ======================================== ================================
role        name                                     builds
=========== ======================================== ================================
text        ``"sbert"`` (default)                    :class:`SbertTextEncoder`
text        ``"clip"``                               :class:`ClipEncoder` (text tower)
image       ``"appearance"`` (default, weight-free)  :class:`AppearanceEncoder`
image       ``"clip"``                               :class:`ClipEncoder`
detector    ``"annotations"`` (default)              :class:`AnnotationDetector`
detector    ``"none"``                               :class:`NoDetector`
detector    ``"geometric"`` (weight-free)            :class:`GeometricDetector`
detector    ``"owlv2"``, ``"owlvit"``                :class:`OpenVocabDetector`
detector    ``"grounding-dino"``                     :class:`OpenVocabDetector`
=========== ======================================== ================================

``"auto"`` is not a registry entry: :func:`~topofield.perception.choice.choose_detector`
turns it into one of these for a given scan (the build's default).

Keyword arguments go to the factory (``model=``, ``device=``, ``batch_size=``, ``min_score=``...).
An unknown name raises :class:`~topofield.errors.UnknownNameError` listing the known ones;
registering a name twice needs ``replace=True``. Factories import their heavy dependencies
lazily, so building the registry costs nothing.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from topofield.errors import UnknownNameError
from topofield.perception.protocols import Detector, ImageEncoder, TextEncoder

if TYPE_CHECKING:  # torch-heavy: imported when the factory runs
    from topofield.perception.clip import ClipEncoder

__all__ = [
    "Registry",
    "detector_names",
    "get_detector",
    "get_image_encoder",
    "get_text_encoder",
    "image_encoder_names",
    "register_detector",
    "register_image_encoder",
    "register_text_encoder",
    "text_encoder_names",
]

T = TypeVar("T")


class Registry(Generic[T]):
    """Name -> factory, for one role (``kind`` names it in error messages)."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._factories: dict[str, Callable[..., T]] = {}
        self._lock = threading.Lock()

    def register(self, name: str, factory: Callable[..., T], *, replace: bool = False) -> None:
        """Make ``factory(**kwargs)`` available as ``name``; a taken name needs ``replace=True``."""
        if not name or name != name.strip():
            raise ValueError(
                f"{self.kind} name must be non-empty without surrounding spaces: {name!r}"
            )
        with self._lock:
            if name in self._factories and not replace:
                raise ValueError(f"{self.kind} {name!r} is already registered; pass replace=True")
            self._factories[name] = factory

    def names(self) -> list[str]:
        """Registered names, sorted."""
        with self._lock:
            return sorted(self._factories)

    def create(self, name: str, **kwargs: Any) -> T:
        """Build the ``name`` entry with ``kwargs``."""
        with self._lock:
            factory = self._factories.get(name)
        if factory is None:
            raise UnknownNameError(
                f"unknown {self.kind} {name!r}; known: {', '.join(self.names()) or '(none)'}"
            )
        return factory(**kwargs)


def _sbert(**kw: Any) -> TextEncoder:
    from topofield.perception.sbert import SbertTextEncoder

    return SbertTextEncoder(**kw)


def _clip(**kw: Any) -> ClipEncoder:
    from topofield.perception.clip import ClipEncoder

    return ClipEncoder(**kw)


def _appearance(**kw: Any) -> ImageEncoder:
    from topofield.perception.appearance import AppearanceEncoder

    return AppearanceEncoder(**kw)


def _annotations(**kw: Any) -> Detector:
    from topofield.perception.detectors import AnnotationDetector

    return AnnotationDetector(**kw)


def _no_detector(**kw: Any) -> Detector:
    from topofield.perception.detectors import NoDetector

    return NoDetector(**kw)


def _geometric(**kw: Any) -> Detector:
    from topofield.perception.geometric import GeometricDetector

    return GeometricDetector(**kw)


def _open_vocab(family: str) -> Callable[..., Detector]:
    def factory(**kw: Any) -> Detector:
        from topofield.perception.openvocab import OpenVocabDetector

        return OpenVocabDetector(family, **kw)  # type: ignore[arg-type]

    return factory


TEXT_ENCODERS: Registry[TextEncoder] = Registry("text encoder")
IMAGE_ENCODERS: Registry[ImageEncoder] = Registry("image encoder")
DETECTORS: Registry[Detector] = Registry("detector")
TEXT_ENCODERS.register("sbert", _sbert)
TEXT_ENCODERS.register("clip", _clip)
IMAGE_ENCODERS.register("appearance", _appearance)
IMAGE_ENCODERS.register("clip", _clip)
DETECTORS.register("annotations", _annotations)
DETECTORS.register("none", _no_detector)
DETECTORS.register("geometric", _geometric)
for _family in ("owlv2", "owlvit", "grounding-dino"):
    DETECTORS.register(_family, _open_vocab(_family))


def get_text_encoder(
    name: str = "sbert", *, cache: bool = True, max_entries: int = 10_000, **kwargs: Any
) -> TextEncoder:
    """The text encoder ``name`` built with ``kwargs``, wrapped in a
    :class:`~topofield.perception.CachedTextEncoder` (``max_entries`` strings) unless
    ``cache=False``.

    ``get_text_encoder()`` is the bundled all-MiniLM-L6-v2 (384-d) on the CPU;
    ``get_text_encoder("sbert", model="sentence-transformers/all-mpnet-base-v2")`` the paper's.
    """
    encoder = TEXT_ENCODERS.create(name, **kwargs)
    if not cache:
        return encoder
    from topofield.perception.cache import CachedTextEncoder

    return CachedTextEncoder(encoder, max_entries=max_entries)


def get_image_encoder(name: str = "appearance", **kwargs: Any) -> ImageEncoder:
    """The image encoder ``name`` built with ``kwargs`` (``"clip"``: ``model=``, ``device=``)."""
    return IMAGE_ENCODERS.create(name, **kwargs)


def get_detector(name: str = "annotations", **kwargs: Any) -> Detector:
    """The detector ``name`` built with ``kwargs`` (``min_score=``, ``min_pixels=``...)."""
    return DETECTORS.create(name, **kwargs)


def register_text_encoder(
    name: str, factory: Callable[..., TextEncoder], *, replace: bool = False
) -> None:
    """Add a text encoder: ``factory(**kwargs)`` must return a :class:`TextEncoder`."""
    TEXT_ENCODERS.register(name, factory, replace=replace)


def register_image_encoder(
    name: str, factory: Callable[..., ImageEncoder], *, replace: bool = False
) -> None:
    """Add an image encoder: ``factory(**kwargs)`` must return an :class:`ImageEncoder`."""
    IMAGE_ENCODERS.register(name, factory, replace=replace)


def register_detector(
    name: str, factory: Callable[..., Detector], *, replace: bool = False
) -> None:
    """Add a detector: ``factory(**kwargs)`` must return a :class:`Detector`."""
    DETECTORS.register(name, factory, replace=replace)


def text_encoder_names() -> list[str]:
    """Registered text encoder names."""
    return TEXT_ENCODERS.names()


def image_encoder_names() -> list[str]:
    """Registered image encoder names."""
    return IMAGE_ENCODERS.names()


def detector_names() -> list[str]:
    """Registered detector names."""
    return DETECTORS.names()
