"""Encoders built once per process and shared by every scene and build.

A sentence-transformers model costs ~90 MB and seconds to load; scenes built with the same
encoder (the usual case) share one instance. The pool is also the one place that turns a
:class:`~topofield.targets.config.TargetConfig` into the encoders of a build.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

from topofield.perception.protocols import Detector, ImageEncoder, TextEncoder

if TYPE_CHECKING:
    from topofield.targets.build import Encoders
    from topofield.targets.config import TargetConfig

__all__ = ["DEFAULT_POOL", "DeferredEncoder", "EncoderPool"]

T = TypeVar("T")


class DeferredEncoder:
    """An encoder built on its first use, not before: a command that never encodes (a region
    query, a map picture) never loads the model (sentence-transformers alone takes seconds).

    ``name`` is the name the scene was built with (its manifest's); the encoder built on first
    use must have it, or :class:`~topofield.errors.BundleError` says which one loaded instead.
    Every other attribute is the built encoder's."""

    def __init__(self, name: str, build: Callable[[], Any]) -> None:
        self.name = name
        self._build = build
        self._encoder: Any = None
        self._lock = threading.Lock()

    def _get(self) -> Any:
        with self._lock:
            if self._encoder is None:
                enc = self._build()
                if enc.name != self.name:
                    from topofield.errors import BundleError

                    raise BundleError(
                        f"the scene was built with encoder {self.name!r} but {enc.name!r} loaded now"
                    )
                self._encoder = enc
            return self._encoder

    def __getattr__(self, attr: str) -> Any:
        if attr.startswith("__") or attr in ("_build", "_encoder", "_lock"):
            raise AttributeError(attr)
        return getattr(self._get(), attr)

    def __repr__(self) -> str:
        state = "loaded" if self._encoder is not None else "not loaded yet"
        return f"DeferredEncoder({self.name!r}, {state})"


class EncoderPool:
    """Encoders built once per (kind, name, options, device) and shared (thread-safe)."""

    def __init__(self) -> None:
        self._items: dict[str, Any] = {}
        self._lock = threading.Lock()

    def _get(
        self, kind: str, name: str, options: dict[str, Any], device: str, factory: Callable[[], T]
    ) -> T:
        key = json.dumps([kind, name, options, device], sort_keys=True, default=str)
        with self._lock:
            if key not in self._items:
                self._items[key] = factory()
            item: T = self._items[key]
            return item

    def text(self, name: str, options: dict[str, Any], device: str = "cpu") -> TextEncoder:
        from topofield.perception import get_text_encoder

        return self._get(
            "text", name, options, device, lambda: get_text_encoder(name, device=device, **options)
        )

    def image(self, name: str, options: dict[str, Any], device: str = "cpu") -> ImageEncoder:
        from topofield.perception import get_image_encoder

        return self._get(
            "image",
            name,
            options,
            device,
            lambda: get_image_encoder(name, device=device, **options),
        )

    def detector(
        self,
        name: str,
        options: dict[str, Any],
        min_score: float,
        *,
        vocabulary: str | None = None,
        labeler: ImageEncoder | None = None,
    ) -> Detector:
        """The detector ``name``; a vocabulary file (``"default"`` or a path) goes to the
        detectors that take one, ``labeler`` (an image encoder with text) to ``geometric``.
        Detectors that hold one scan's state (``geometric``) are built anew on every call."""
        from topofield.perception import get_detector
        from topofield.perception.choice import AUTO, OPEN_VOCABULARY

        if name == AUTO:
            raise ValueError(
                "detector 'auto' depends on the scan: resolve it first with "
                "topofield.perception.choice.choose_detector(scan, ...)"
            )
        if name == "geometric":
            extra: dict[str, Any] = {}
            if labeler is not None and getattr(labeler, "supports_text", False):
                from topofield.perception.vocabulary import load_vocabulary

                extra = {"labeler": labeler, "vocabulary": load_vocabulary(vocabulary or "default")}
            return get_detector(name, min_score=min_score, **options, **extra)
        if name in OPEN_VOCABULARY and "vocabulary" not in options:
            from topofield.perception.vocabulary import load_vocabulary

            options = {**options, "vocabulary": load_vocabulary(vocabulary or "default")}
        return self._get(
            "detector",
            name,
            {**options, "min_score": min_score},
            "-",
            lambda: get_detector(name, min_score=min_score, **options),
        )

    def encoders(self, config: TargetConfig, device: str = "cpu") -> Encoders:
        """The text / image / region-text encoders and the detector of a target config."""
        from topofield.targets.build import Encoders

        text = self.text(config.text_encoder, config.text_encoder_options, device)
        image = self.image(config.image_encoder, config.image_encoder_options, device)
        region_text: TextEncoder = image if getattr(image, "supports_text", False) else text  # type: ignore[assignment]
        detector = self.detector(
            config.detector,
            config.detector_options,
            config.min_score,
            vocabulary=getattr(config, "vocabulary", None),
            labeler=image,
        )
        return Encoders(text=text, image=image, region_text=region_text, detector=detector)

    def deferred_query_encoders(
        self, config: TargetConfig, names: tuple[str, str], device: str = "cpu"
    ) -> tuple[TextEncoder, ImageEncoder]:
        """:meth:`query_encoders`, each built on its first use (:class:`DeferredEncoder`);
        ``names`` are the (text, image) encoder names the scene was built with."""
        text = DeferredEncoder(
            names[0], lambda: self.text(config.text_encoder, config.text_encoder_options, device)
        )
        image = DeferredEncoder(
            names[1],
            lambda: self.image(config.image_encoder, config.image_encoder_options, device),
        )
        return text, image

    def query_encoders(
        self, config: TargetConfig, device: str = "cpu"
    ) -> tuple[TextEncoder, ImageEncoder]:
        """The text and image encoders a built scene answers queries with (no detector)."""
        return (
            self.text(config.text_encoder, config.text_encoder_options, device),
            self.image(config.image_encoder, config.image_encoder_options, device),
        )


DEFAULT_POOL = EncoderPool()
"""The process-wide pool (the CLI, the service and the benchmarks use it)."""
