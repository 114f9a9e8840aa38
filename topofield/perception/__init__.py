"""Foundation-model adapters: text encoders, image encoders and detectors behind small protocols.

Everything works offline (docs/architecture.md, module map: `perception/`):

>>> from topofield.perception import get_text_encoder, get_image_encoder, get_detector
>>> text = get_text_encoder()                  # bundled all-MiniLM-L6-v2, 384-d, cached
>>> image = get_image_encoder("appearance")    # weight-free colour + texture descriptor, 350-d
>>> detector = get_detector("annotations", min_score=0.6)

``get_image_encoder("clip")`` uses OpenAI's ViT-B/32 when it is in the local hub cache (or pass
``model=<directory>``); a missing model raises :class:`~topofield.errors.ModelNotFoundError`
saying how to provide it. Importing this package loads no model and no torch.
"""

from __future__ import annotations

from topofield.perception.appearance import APPEARANCE_DIM, AppearanceEncoder, appearance_descriptor
from topofield.perception.cache import CachedTextEncoder, CacheInfo
from topofield.perception.clip import DEFAULT_CLIP_MODEL, ClipEncoder, save_random_clip
from topofield.perception.detectors import AnnotationDetector, mask_bbox
from topofield.perception.models import ModelIntegrityError, resolve_model_dir, verify_sha256
from topofield.perception.protocols import (
    Detection,
    Detector,
    ImageEncoder,
    TextEncoder,
    TextNotSupportedError,
    check_images,
    check_texts,
    filter_detections,
    l2_normalise,
)
from topofield.perception.registry import (
    detector_names,
    get_detector,
    get_image_encoder,
    get_text_encoder,
    image_encoder_names,
    register_detector,
    register_image_encoder,
    register_text_encoder,
    text_encoder_names,
)
from topofield.perception.sbert import BUNDLED_MODEL_ID, BUNDLED_SHA256, SbertTextEncoder

__all__ = [
    "APPEARANCE_DIM",
    "BUNDLED_MODEL_ID",
    "BUNDLED_SHA256",
    "DEFAULT_CLIP_MODEL",
    "AnnotationDetector",
    "AppearanceEncoder",
    "CacheInfo",
    "CachedTextEncoder",
    "ClipEncoder",
    "Detection",
    "Detector",
    "ImageEncoder",
    "ModelIntegrityError",
    "SbertTextEncoder",
    "TextEncoder",
    "TextNotSupportedError",
    "appearance_descriptor",
    "check_images",
    "check_texts",
    "detector_names",
    "filter_detections",
    "get_detector",
    "get_image_encoder",
    "get_text_encoder",
    "image_encoder_names",
    "l2_normalise",
    "mask_bbox",
    "register_detector",
    "register_image_encoder",
    "register_text_encoder",
    "resolve_model_dir",
    "save_random_clip",
    "text_encoder_names",
    "verify_sha256",
]
