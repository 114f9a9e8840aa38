"""CLIP image and text towers through ``transformers`` (registry name ``"clip"``).

The paper uses OpenAI's ViT-B/32 (``openai/clip-vit-base-patch32``, 512-d). Any CLIP checkpoint
directory that ``CLIPModel.from_pretrained`` reads works, provided it also holds the tokenizer
and ``preprocessor_config.json`` (a hub snapshot does). Nothing is downloaded: a hub id must be
in the local hub cache, else :class:`~topofield.errors.ModelNotFoundError` says how to get it.

:func:`save_random_clip` writes a randomly initialised checkpoint (tiny, or ViT-B/32-sized) with a
byte-level tokenizer, so tests and cost estimates run offline through the same loading path as
real weights. Its embeddings mean nothing.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

from topofield.errors import InputError, ModelNotFoundError
from topofield.perception.models import (
    check_device,
    quiet_transformers,
    resolve_model_dir,
    save_random_model,
    shared_model,
)
from topofield.perception.protocols import check_images, check_texts, l2_normalise

__all__ = ["DEFAULT_CLIP_MODEL", "ClipEncoder", "save_random_clip"]

DEFAULT_CLIP_MODEL = "openai/clip-vit-base-patch32"
"""The paper's CLIP (ViT-B/32)."""

_TOKENIZER_FILES = ("tokenizer.json", "vocab.json")


@dataclass
class _LoadedClip:
    model: Any
    tokenizer: Any
    processor: Any
    lock: threading.Lock


def _features(out: Any) -> Any:
    """The projected embedding from ``get_*_features``: a tensor, or (transformers 5) an output
    object whose ``pooler_output`` is the projection."""
    if hasattr(out, "pooler_output"):
        return out.pooler_output
    if isinstance(out, tuple):
        return out[0]
    return out


class ClipEncoder:
    """A CLIP model as an :class:`~topofield.perception.ImageEncoder` with text support.

    Images and texts map into one space of ``dim`` = the model's projection size. Encoders built
    for the same directory and device share one loaded model in this process.
    """

    supports_text: bool = True

    def __init__(
        self,
        model: str | os.PathLike[str] = DEFAULT_CLIP_MODEL,
        *,
        device: str = "cpu",
        batch_size: int = 32,
        cache_dir: str | os.PathLike[str] | None = None,
    ) -> None:
        """Find and load the checkpoint; raises ``ModelNotFoundError`` if it is not on disk.

        Args:
            model: a hub id in the local hub cache (default: the paper's ViT-B/32) or a local
                checkpoint directory.
            device: torch device, "cpu" or "cuda[:i]".
            batch_size: images or texts per forward pass.
            cache_dir: hub cache to look in instead of the default one.
        """
        if batch_size < 1:
            raise InputError(f"batch_size must be >= 1, got {batch_size}")
        self.batch_size = int(batch_size)
        directory, self.model_id = resolve_model_dir(model, what="CLIP model", cache_dir=cache_dir)
        if not (directory / "config.json").is_file():
            raise ModelNotFoundError(f"CLIP model directory {directory} holds no config.json")
        if not any((directory / f).is_file() for f in _TOKENIZER_FILES):
            raise ModelNotFoundError(
                f"CLIP model directory {directory} holds no tokenizer (tokenizer.json or "
                "vocab.json + merges.txt); save the checkpoint's tokenizer there too"
            )
        if not (directory / "preprocessor_config.json").is_file():
            raise ModelNotFoundError(
                f"CLIP model directory {directory} holds no preprocessor_config.json; save the "
                "checkpoint's CLIPImageProcessor there too"
            )
        self.directory = directory
        self.device = check_device(device)  # after the cheap checks: this imports torch
        self._clip: _LoadedClip = shared_model(
            ("clip", str(directory.resolve()), self.device), self._load
        )
        cfg = self._clip.model.config
        self.dim = int(cfg.projection_dim)
        # tokens per text including start/end; longer texts are truncated
        self.max_text_tokens = int(cfg.text_config.max_position_embeddings)
        self.name = f"clip:{self.model_id}"

    def _load(self) -> _LoadedClip:
        import torch
        from transformers import CLIPModel, CLIPTokenizer
        from transformers.models.clip.image_processing_pil_clip import CLIPImageProcessorPil

        # The PIL image processor: the default one wants torchvision, which is not installed.
        with quiet_transformers():
            try:
                model = CLIPModel.from_pretrained(str(self.directory), local_files_only=True)
            except (OSError, ValueError) as exc:
                raise ModelNotFoundError(
                    f"CLIP model {self.model_id}: cannot load weights from {self.directory}: {exc}"
                ) from exc
            tokenizer = CLIPTokenizer.from_pretrained(str(self.directory), local_files_only=True)
            processor = CLIPImageProcessorPil.from_pretrained(
                str(self.directory), local_files_only=True
            )
        model.to(device=self.device, dtype=torch.float32).eval()  # float32 whatever was stored
        return _LoadedClip(model, tokenizer, processor, threading.Lock())

    def encode_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Images (H, W, 3) uint8 of any size -> ``(n, dim)`` float32 L2-normalised.

        Each image is resized (shortest side) and centre-cropped to the model's input size by
        the checkpoint's image processor.
        """
        return self._encode(check_images(images), self._image_features)

    def encode_texts(self, texts: list[str]) -> np.ndarray:
        """Texts -> ``(n, dim)`` float32 L2-normalised, comparable with :meth:`encode_images`."""
        return self._encode(check_texts(texts), self._text_features)

    def _encode(
        self, items: Sequence[Any], features: Callable[[Sequence[Any]], np.ndarray]
    ) -> np.ndarray:
        """``(len(items), dim)`` float32 L2-normalised: ``features`` of ``batch_size`` items at a
        time."""
        out = np.empty((len(items), self.dim), dtype=np.float32)
        for start in range(0, len(items), self.batch_size):
            batch = items[start : start + self.batch_size]
            out[start : start + len(batch)] = features(batch)
        return l2_normalise(out)

    def _image_features(self, batch: Sequence[np.ndarray]) -> np.ndarray:
        import torch

        clip = self._clip
        # resize + centre crop + normalise: (b, 3, S, S) float32; stateless, so unlocked
        pixels = clip.processor(
            images=batch, return_tensors="pt", input_data_format="channels_last"
        )["pixel_values"]
        with clip.lock, torch.inference_mode():
            feats = _features(clip.model.get_image_features(pixel_values=pixels.to(self.device)))
            return cast(np.ndarray, feats.float().cpu().numpy())

    def _text_features(self, batch: Sequence[str]) -> np.ndarray:
        import torch

        clip = self._clip
        with clip.lock, torch.inference_mode():
            tok = clip.tokenizer(
                list(batch),
                padding=True,
                truncation=True,
                max_length=self.max_text_tokens,
                return_tensors="pt",
            )
            feats = _features(
                clip.model.get_text_features(
                    input_ids=tok["input_ids"].to(self.device),
                    attention_mask=tok["attention_mask"].to(self.device),
                )
            )
            return cast(np.ndarray, feats.float().cpu().numpy())

    def __repr__(self) -> str:
        return f"ClipEncoder({self.model_id!r}, dim={self.dim}, device={self.device!r})"


def _byte_level_tokenizer(max_length: int) -> Any:
    """A CLIP tokenizer whose vocabulary is the 256 byte symbols (plus end-of-word forms) and
    the two special tokens, with no merges: it needs no download and covers any text."""
    from tokenizers.pre_tokenizers import ByteLevel
    from transformers import CLIPTokenizer

    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    alphabet = sorted(ByteLevel.alphabet())
    for suffix in ("", "</w>"):
        for ch in alphabet:
            vocab[ch + suffix] = len(vocab)
    return CLIPTokenizer(vocab=vocab, merges=[], model_max_length=max_length)


def save_random_clip(
    directory: str | os.PathLike[str],
    *,
    size: Literal["tiny", "vit-b-32"] = "tiny",
    seed: int = 0,
) -> Path:
    """Write a randomly initialised CLIP checkpoint (model, tokenizer, image processor).

    ``"tiny"``: 2-layer towers of width 32, 32x32 input, 16-d projection (a few hundred kB) for
    tests. ``"vit-b-32"``: the layer sizes of OpenAI's ViT-B/32 (224x224 input, 512-d) to
    measure the real model's compute cost without its weights; its vocabulary is bytes only
    (514 tokens), so texts tokenise longer than with the real BPE. Returns the directory.
    """
    from transformers import CLIPConfig, CLIPModel
    from transformers.models.clip.image_processing_pil_clip import CLIPImageProcessorPil

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    if size == "tiny":
        max_tokens, image_size = 32, 32
        text = dict(
            hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2
        )
        vision = dict(text, image_size=image_size, patch_size=8)
        projection_dim = 16
    elif size == "vit-b-32":
        max_tokens, image_size = 77, 224
        text, vision = {}, dict(image_size=image_size, patch_size=32)  # CLIPConfig's defaults
        projection_dim = 512
    else:
        raise InputError(f"size must be 'tiny' or 'vit-b-32', got {size!r}")
    tokenizer = _byte_level_tokenizer(max_tokens)
    config = CLIPConfig(
        text_config=dict(
            vocab_size=len(tokenizer),
            max_position_embeddings=max_tokens,
            bos_token_id=0,
            eos_token_id=1,
            pad_token_id=1,
            **text,
        ),
        vision_config=vision,
        projection_dim=projection_dim,
    )
    processor = CLIPImageProcessorPil(
        size={"shortest_edge": image_size}, crop_size={"height": image_size, "width": image_size}
    )
    note = (
        f"Randomly initialised CLIP ({size}, seed {seed}) written by TopoField's save_random_clip;"
        " its embeddings mean nothing.\n"
    )
    return save_random_model(CLIPModel, config, seed, out, (tokenizer, processor), note)
