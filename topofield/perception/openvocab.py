"""Open-vocabulary detectors through ``transformers``: OWLv2, OWL-ViT and Grounding DINO.

Registry names ``"owlv2"``, ``"owlvit"`` and ``"grounding-dino"``. Each asks a zero-shot
detector for the scene's vocabulary (:mod:`topofield.perception.vocabulary`) and turns every box
into a mask with the frame's depth: the object's connected depth layer inside the box
(:func:`depth_layer_mask`), not the whole box, so the map's back-projected points are the
object's and not the wall behind it.

Weights are never downloaded: ``model`` is a local checkpoint directory or a hub id already in
the local hub cache (``HF_HUB_OFFLINE``, ``local_files_only``); a missing model is one
:class:`~topofield.errors.ModelNotFoundError` naming it and how to get it. A checkpoint
directory holds what ``save_pretrained`` writes for the model, its tokenizer and its image
processor (a hub snapshot does). :func:`save_random_detector` writes tiny randomly initialised
checkpoints that the tests load through exactly this path; their boxes mean nothing.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np
from scipy import ndimage

from topofield.errors import InputError, ModelNotFoundError
from topofield.perception.detectors import mask_bbox
from topofield.perception.models import (
    check_device,
    quiet_transformers,
    resolve_model_dir,
    save_random_model,
    shared_model,
)
from topofield.perception.protocols import Detection, filter_detections

if TYPE_CHECKING:
    from topofield.scan.frame import Frame
    from topofield.scan.instances import InstanceTable

__all__ = [
    "DEFAULT_MODELS",
    "Family",
    "OpenVocabDetector",
    "depth_layer_mask",
    "save_random_detector",
]

Family = Literal["owlv2", "owlvit", "grounding-dino"]

DEFAULT_MODELS: dict[str, str] = {
    "owlv2": "google/owlv2-base-patch16-ensemble",
    "owlvit": "google/owlvit-base-patch32",
    "grounding-dino": "IDEA-Research/grounding-dino-tiny",
}
"""The hub id each family uses when no ``model`` is given (it must be in the local cache)."""

_WHAT = {
    "owlv2": "OWLv2 model",
    "owlvit": "OWL-ViT model",
    "grounding-dino": "Grounding DINO model",
}


def depth_layer_mask(
    depth: np.ndarray,
    box: tuple[int, int, int, int],
    *,
    jump: float = 0.04,
    min_depth: float = 0.1,
) -> np.ndarray:
    """(H, W) bool: the object's connected depth layer inside ``box`` (x0, y0, x1, y1).

    The seed is the median depth of the box's central third; the layer is the piece of the box
    connected to the seed through neighbouring pixels whose depths differ by less than ``jump``
    (relative, at least 3 cm): what the box frames in front of, and not connected to, the
    background. Empty when the box has no valid depth.
    """
    h, w = depth.shape
    x0, y0, x1, y1 = box
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
    out = np.zeros((h, w), bool)
    if x1 <= x0 or y1 <= y0:
        return out
    d = depth[y0:y1, x0:x1].astype(np.float64)
    valid = np.isfinite(d) & (d > min_depth)
    bh, bw = d.shape
    cy0, cy1, cx0, cx1 = (
        bh // 3,
        max(bh // 3 + 1, 2 * bh // 3),
        bw // 3,
        max(bw // 3 + 1, 2 * bw // 3),
    )
    centre = np.zeros_like(valid)
    centre[cy0:cy1, cx0:cx1] = True
    seeds = valid & centre
    if not seeds.any():
        seeds = valid
    if not seeds.any():
        return out
    seed_depth = float(np.median(d[seeds]))
    tol = np.maximum(0.03, jump * np.where(valid, d, seed_depth))
    # pixels are linked to a neighbour when their depths agree; cut the links everywhere else
    link_r = valid[:, 1:] & valid[:, :-1] & (np.abs(d[:, 1:] - d[:, :-1]) < tol[:, 1:])
    link_d = valid[1:, :] & valid[:-1, :] & (np.abs(d[1:, :] - d[:-1, :]) < tol[1:, :])
    from topofield.perception.geometric import _grid_components

    lab, count = _grid_components(valid, link_r, link_d)
    if count == 0:
        return out
    near = seeds & (np.abs(d - seed_depth) < np.maximum(0.05, 0.1 * seed_depth))
    if not near.any():
        near = seeds
    votes = np.bincount(lab[near], minlength=count)
    piece = lab == int(np.argmax(votes))
    out[y0:y1, x0:x1] = ndimage.binary_fill_holes(piece) & valid
    return out


def _nms(boxes: np.ndarray, scores: np.ndarray, iou: float) -> list[int]:
    """Indices kept by greedy non-maximum suppression (class-agnostic), best first."""
    order = np.argsort(-scores)
    keep: list[int] = []
    area = np.prod(np.clip(boxes[:, 2:] - boxes[:, :2], 0, None), axis=1)
    while len(order):
        i = int(order[0])
        keep.append(i)
        rest = order[1:]
        lo = np.maximum(boxes[rest, :2], boxes[i, :2])
        hi = np.minimum(boxes[rest, 2:], boxes[i, 2:])
        inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
        union = area[rest] + area[i] - inter
        order = rest[inter / np.maximum(union, 1e-9) <= iou]
    return keep


@dataclass
class _Loaded:
    model: Any
    tokenizer: Any
    processor: Any
    lock: threading.Lock


class OpenVocabDetector:
    """A zero-shot box detector of one ``family`` as a :class:`~topofield.perception.Detector`.

    Boxes scoring at least ``min_score`` for some class of the vocabulary survive class-agnostic
    non-maximum suppression (``nms_iou``); each becomes the depth layer inside it
    (:func:`depth_layer_mask`) when that holds at least ``min_pixels`` pixels.
    ``instance_id`` is None (the map tells instances apart by geometry).
    """

    def __init__(
        self,
        family: Family,
        model: str | os.PathLike[str] | None = None,
        *,
        vocabulary: Sequence[str] | None = None,
        min_score: float = 0.3,
        nms_iou: float = 0.5,
        min_pixels: int = 50,
        max_queries: int = 64,
        device: str = "cpu",
        cache_dir: str | os.PathLike[str] | None = None,
    ) -> None:
        """Find and load the checkpoint; raises ``ModelNotFoundError`` if it is not on disk.

        Args:
            family: ``"owlv2"``, ``"owlvit"`` or ``"grounding-dino"``.
            model: a checkpoint directory or a hub id in the local hub cache (default:
                :data:`DEFAULT_MODELS` of the family).
            vocabulary: the classes to look for (default: the shipped indoor vocabulary).
            min_score: the lowest box confidence kept.
            nms_iou: boxes overlapping a better one by more than this are dropped.
            min_pixels: smallest mask kept, pixels.
            max_queries: classes per forward pass (Grounding DINO: also no more than fit
                its text length, 256 tokens).
            device: torch device.
            cache_dir: hub cache to look in instead of the default one.
        """
        if family not in DEFAULT_MODELS:
            raise InputError(f"unknown detector family {family!r}; known: {sorted(DEFAULT_MODELS)}")
        if not 0.0 <= min_score <= 1.0:
            raise InputError(f"min_score must be in [0, 1], got {min_score}")
        if max_queries < 1 or min_pixels < 1:
            raise InputError("max_queries and min_pixels must be >= 1")
        self.family = family
        if vocabulary is None:
            from topofield.perception.vocabulary import load_vocabulary

            vocabulary = load_vocabulary()
        self.vocabulary = [str(v) for v in vocabulary]
        if not self.vocabulary or not all(v.strip() for v in self.vocabulary):
            raise InputError("the vocabulary must be a non-empty list of class names")
        self.min_score = float(min_score)
        self.nms_iou = float(nms_iou)
        self.min_pixels = int(min_pixels)
        self.max_queries = int(max_queries)
        what = _WHAT[family]
        directory, self.model_id = resolve_model_dir(
            model or DEFAULT_MODELS[family], what=what, cache_dir=cache_dir
        )
        for f in ("config.json", "preprocessor_config.json"):
            if not (directory / f).is_file():
                raise ModelNotFoundError(
                    f"{what} directory {directory} holds no {f}; save the model, its tokenizer "
                    "and its image processor there (save_pretrained)"
                )
        if not any(
            (directory / f).is_file() for f in ("tokenizer.json", "vocab.json", "vocab.txt")
        ):
            raise ModelNotFoundError(f"{what} directory {directory} holds no tokenizer")
        self.directory = directory
        self.device = check_device(device)
        self._m: _Loaded = shared_model((family, str(directory.resolve()), self.device), self._load)
        self.name = f"{family}:{self.model_id}"

    # --- loading ------------------------------------------------------------------------------
    def _load(self) -> _Loaded:
        import torch
        import transformers as tf

        what = _WHAT[self.family]
        Processor: Any  # one of three image processor classes
        if self.family == "owlv2":
            from transformers.models.owlv2.image_processing_pil_owlv2 import (
                Owlv2ImageProcessorPil as Processor,
            )

            model_cls: Any = tf.Owlv2ForObjectDetection
            tok_cls: Any = tf.CLIPTokenizer
        elif self.family == "owlvit":
            from transformers.models.owlvit.image_processing_pil_owlvit import (
                OwlViTImageProcessorPil as Processor,
            )

            model_cls, tok_cls = tf.OwlViTForObjectDetection, tf.CLIPTokenizer
        else:
            from transformers.models.grounding_dino.image_processing_pil_grounding_dino import (
                GroundingDinoImageProcessorPil as Processor,
            )

            model_cls, tok_cls = tf.GroundingDinoForObjectDetection, tf.BertTokenizer
        d = str(self.directory)
        with quiet_transformers():
            try:
                model = model_cls.from_pretrained(d, local_files_only=True)
                tokenizer = tok_cls.from_pretrained(d, local_files_only=True)
                processor = Processor.from_pretrained(d, local_files_only=True)
            except (OSError, ValueError) as exc:
                raise ModelNotFoundError(
                    f"{what} {self.model_id}: cannot load it from {self.directory}: {exc}"
                ) from exc
        model.to(device=self.device, dtype=torch.float32).eval()
        return _Loaded(model, tokenizer, processor, threading.Lock())

    # --- detection ----------------------------------------------------------------------------
    def boxes(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raw zero-shot boxes of one (H, W, 3) uint8 image over the whole vocabulary:
        ``(boxes (n, 4) x0 y0 x1 y1 pixels, scores (n,), class index (n,))`` before the score
        threshold and suppression (the best class per box)."""
        all_b, all_s, all_c = [], [], []
        for start, chunk in self._chunks():
            fn = self._grounding_dino if self.family == "grounding-dino" else self._owl
            b, s, c = fn(rgb, chunk)
            all_b.append(b)
            all_s.append(s)
            all_c.append(c + start)
        return np.concatenate(all_b), np.concatenate(all_s), np.concatenate(all_c)

    def _chunks(self) -> list[tuple[int, list[str]]]:
        """(first class index, classes) per forward pass: ``max_queries`` classes, and for
        Grounding DINO no more than its text length allows ("a . b . ..." plus two specials)."""
        if self.family != "grounding-dino":
            return [
                (i, self.vocabulary[i : i + self.max_queries])
                for i in range(0, len(self.vocabulary), self.max_queries)
            ]
        limit = int(self._m.model.config.max_text_len) - 2
        out: list[tuple[int, list[str]]] = []
        chunk: list[str]
        start, chunk, used = 0, [], 0
        for i, q in enumerate(self.vocabulary):
            n = len(self._m.tokenizer(q.lower(), add_special_tokens=False)["input_ids"]) + 1
            if chunk and (used + n > limit or len(chunk) >= self.max_queries):
                out.append((start, chunk))
                start, chunk, used = i, [], 0
            chunk.append(q)
            used += n
        out.append((start, chunk))
        return out

    def _pixels(self, rgb: np.ndarray) -> Any:
        return self._m.processor(
            images=[rgb], return_tensors="pt", input_data_format="channels_last"
        )["pixel_values"].to(self.device)

    def _owl(self, rgb: np.ndarray, queries: list[str]) -> tuple[np.ndarray, ...]:
        import torch

        m = self._m
        pixels = self._pixels(rgb)
        h, w = rgb.shape[:2]
        with m.lock, torch.inference_mode():
            tok = m.tokenizer(
                [f"a photo of a {q}" for q in queries],
                padding="max_length",
                truncation=True,
                max_length=int(m.model.config.text_config.max_position_embeddings),
                return_tensors="pt",
            )
            out = m.model(
                input_ids=tok["input_ids"].to(self.device),
                attention_mask=tok["attention_mask"].to(self.device),
                pixel_values=pixels,
            )
            logits = out.logits[0].float().cpu().numpy()  # (patches, queries)
            boxes = out.pred_boxes[0].float().cpu().numpy()  # (patches, 4) cx cy w h in [0, 1]
        # OWLv2 pads the image to a square at the bottom / right: boxes are relative to it
        sx, sy = (max(h, w), max(h, w)) if self.family == "owlv2" else (w, h)
        return self._corners(boxes, sx, sy, w, h), _sigmoid(logits.max(axis=1)), logits.argmax(1)

    def _grounding_dino(self, rgb: np.ndarray, queries: list[str]) -> tuple[np.ndarray, ...]:
        import torch

        m = self._m
        tok = m.tokenizer
        # "cls . cls . ..." with each class's token positions, so scores map back to classes
        ids: list[int] = [tok.cls_token_id]
        spans = []
        dot = tok.convert_tokens_to_ids(".")
        for q in queries:
            piece = tok(q.lower(), add_special_tokens=False)["input_ids"]
            spans.append((len(ids), len(ids) + len(piece)))
            ids += [*piece, dot]
        ids.append(tok.sep_token_id)
        limit = int(m.model.config.max_text_len)
        if len(ids) > limit:
            raise InputError(
                f"{len(queries)} classes need {len(ids)} tokens, over Grounding DINO's {limit}: "
                "lower max_queries"
            )
        input_ids = torch.tensor([ids], device=self.device)
        pixels = self._pixels(rgb)
        h, w = rgb.shape[:2]
        with m.lock, torch.inference_mode():
            out = m.model(
                input_ids=input_ids,
                attention_mask=torch.ones_like(input_ids),
                token_type_ids=torch.zeros_like(input_ids),
                pixel_values=pixels,
                pixel_mask=torch.ones(pixels.shape[0], *pixels.shape[2:], dtype=torch.long),
            )
            probs = torch.sigmoid(out.logits[0]).float().cpu().numpy()  # (queries, tokens)
            boxes = out.pred_boxes[0].float().cpu().numpy()
        per_class = np.stack([probs[:, a:b].max(axis=1) for a, b in spans], axis=1)
        return self._corners(boxes, w, h, w, h), per_class.max(axis=1), per_class.argmax(axis=1)

    @staticmethod
    def _corners(boxes: np.ndarray, sx: float, sy: float, w: int, h: int) -> np.ndarray:
        cx, cy, bw, bh = boxes.T
        out = np.stack(
            [(cx - bw / 2) * sx, (cy - bh / 2) * sy, (cx + bw / 2) * sx, (cy + bh / 2) * sy], 1
        )
        return cast(np.ndarray, np.clip(out, 0, [w, h, w, h]))

    def detect(self, frame: Frame, instance_table: InstanceTable | None = None) -> list[Detection]:
        """Boxes for the vocabulary, each made the depth layer inside it; largest first."""
        boxes, scores, classes = self.boxes(frame.rgb)
        keep = np.flatnonzero(scores >= self.min_score)
        keep = keep[_nms(boxes[keep], scores[keep], self.nms_iou)] if len(keep) else keep
        out = []
        for i in keep.tolist():
            x0, y0, x1, y1 = np.round(boxes[i]).astype(int).tolist()
            mask = depth_layer_mask(frame.depth, (x0, y0, x1, y1))
            if mask.sum() < self.min_pixels:
                continue
            out.append(
                Detection(mask, mask_bbox(mask), self.vocabulary[int(classes[i])], float(scores[i]))
            )
        return filter_detections(out, self.min_score)

    def __repr__(self) -> str:
        return (
            f"OpenVocabDetector({self.family!r}, {self.model_id!r}, classes={len(self.vocabulary)})"
        )


def _sigmoid(x: np.ndarray) -> np.ndarray:
    from scipy.special import expit

    return np.asarray(expit(x), dtype=np.float64)


def _byte_level_bert_tokenizer(directory: Path) -> Any:
    """A BERT WordPiece tokenizer whose vocabulary is the special tokens, the printable ASCII
    characters and their ``##`` continuations: it needs no download and covers plain text."""
    from transformers import BertTokenizer

    chars = [chr(c) for c in range(33, 127)]
    vocab = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", *chars, *(f"##{c}" for c in chars)]
    path = directory / "vocab.txt"
    path.write_text("\n".join(vocab) + "\n")
    return BertTokenizer(str(path), do_lower_case=True)


def save_random_detector(
    directory: str | os.PathLike[str], family: Family, *, seed: int = 0
) -> Path:
    """Write a tiny randomly initialised checkpoint of ``family`` (model, tokenizer, image
    processor) made with transformers' own config classes and ``save_pretrained``: tests load it
    through the same path as real weights. Its boxes mean nothing. Returns the directory."""
    import transformers as tf

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    small = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2)
    if family in ("owlv2", "owlvit"):
        from topofield.perception.clip import _byte_level_tokenizer

        tokenizer = _byte_level_tokenizer(16)
        text = dict(
            vocab_size=len(tokenizer),
            max_position_embeddings=16,
            bos_token_id=0,
            eos_token_id=1,
            pad_token_id=1,
            **small,
        )
        vision = dict(small, image_size=32, patch_size=8)
        if family == "owlv2":
            from transformers.models.owlv2.image_processing_pil_owlv2 import (
                Owlv2ImageProcessorPil,
            )

            config: Any = tf.Owlv2Config(text_config=text, vision_config=vision, projection_dim=32)
            model_cls: Any = tf.Owlv2ForObjectDetection
            processor: Any = Owlv2ImageProcessorPil(size={"height": 32, "width": 32})
        else:
            from transformers.models.owlvit.image_processing_pil_owlvit import (
                OwlViTImageProcessorPil,
            )

            config = tf.OwlViTConfig(text_config=text, vision_config=vision, projection_dim=32)
            model_cls = tf.OwlViTForObjectDetection
            processor = OwlViTImageProcessorPil(
                size={"height": 32, "width": 32}, crop_size={"height": 32, "width": 32}
            )
    elif family == "grounding-dino":
        from transformers.models.grounding_dino.image_processing_pil_grounding_dino import (
            GroundingDinoImageProcessorPil,
        )

        tokenizer = _byte_level_bert_tokenizer(out)
        config = tf.GroundingDinoConfig(
            backbone_config=tf.SwinConfig(
                image_size=64,
                patch_size=4,
                embed_dim=16,
                depths=[1, 1, 1, 1],
                num_heads=[1, 1, 2, 2],
                window_size=4,
                out_indices=[2, 3, 4],  # type: ignore[call-arg]  # the stubs name it _out_indices
            ),
            text_config=tf.BertConfig(
                vocab_size=len(tokenizer),
                hidden_size=32,
                intermediate_size=64,
                num_hidden_layers=1,
                num_attention_heads=2,
                max_position_embeddings=128,
            ),
            d_model=32,
            encoder_layers=1,
            decoder_layers=2,  # shared box heads need a second layer to tie to
            encoder_ffn_dim=64,
            decoder_ffn_dim=64,
            encoder_attention_heads=2,
            decoder_attention_heads=2,
            num_queries=20,
            max_text_len=128,
        )
        model_cls = tf.GroundingDinoForObjectDetection
        processor = GroundingDinoImageProcessorPil(size={"shortest_edge": 64, "longest_edge": 96})
    else:
        raise InputError(f"unknown detector family {family!r}; known: {sorted(DEFAULT_MODELS)}")
    note = (
        f"Randomly initialised {family} (tiny, seed {seed}) written by TopoField's "
        "save_random_detector; its boxes mean nothing.\n"
    )
    return save_random_model(model_cls, config, seed, out, (tokenizer, processor), note)
