"""A trained scene loaded from its bundle: the field, the query engine, the topometric map.

This is what the CLI and the service hold per scene id. Encoders are shared between scenes
through an :class:`EncoderPool` (one sentence-transformers model per process, not per scene).
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from topofield.errors import BundleError
from topofield.perception.protocols import Detector, ImageEncoder, TextEncoder
from topofield.query import QueryConfig, QueryIndex, SceneQuery, Vocabulary
from topofield.query.inference import InferenceConfig
from topofield.query.localize import LocalizeConfig
from topofield.scan.occupancy import OccupancyGrid
from topofield.store import SceneBundle, SceneStore
from topofield.targets.config import TargetConfig

__all__ = [
    "EncoderPool",
    "Scene",
    "embed_fn",
    "query_config_from_dict",
    "vocab_from_bytes",
    "vocab_to_bytes",
]


class EncoderPool:
    """Encoders built once per (kind, name, options, device) and shared by every scene."""

    def __init__(self) -> None:
        self._items: dict[str, Any] = {}
        self._lock = threading.Lock()

    def _get(self, kind: str, name: str, options: dict[str, Any], device: str, factory: Any) -> Any:
        key = json.dumps([kind, name, options, device], sort_keys=True, default=str)
        with self._lock:
            if key not in self._items:
                self._items[key] = factory()
            return self._items[key]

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

    def detector(self, name: str, options: dict[str, Any], min_score: float) -> Detector:
        from topofield.perception import get_detector

        return self._get(
            "detector",
            name,
            {**options, "min_score": min_score},
            "-",
            lambda: get_detector(name, min_score=min_score, **options),
        )

    def encoders(self, config: TargetConfig, device: str = "cpu") -> Any:
        from topofield.targets.build import Encoders

        text = self.text(config.text_encoder, config.text_encoder_options, device)
        image = self.image(config.image_encoder, config.image_encoder_options, device)
        region_text = image if getattr(image, "supports_text", False) else text
        detector = self.detector(config.detector, config.detector_options, config.min_score)
        return Encoders(text=text, image=image, region_text=region_text, detector=detector)  # type: ignore[arg-type]


DEFAULT_POOL = EncoderPool()


def embed_fn(model: Any) -> Any:
    """A numpy-in, numpy-out embedding function of a field model."""

    def embed(points: np.ndarray, heads: list[str] | None = None) -> dict[str, np.ndarray]:
        names = [h for h in heads if h in model.head_names] if heads is not None else None
        return {k: v.cpu().numpy() for k, v in model.embed(points, heads=names).items()}

    return embed


def vocab_to_bytes(vocab: Vocabulary) -> bytes:
    from safetensors.numpy import save

    return save(
        {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in vocab.tensors().items()}
        or {"empty": np.zeros(1, np.float32)},
        metadata={"vocab": json.dumps(vocab.meta())},
    )


def vocab_from_bytes(data: bytes) -> Vocabulary:
    import safetensors
    from safetensors.numpy import load

    try:
        tensors = load(data)
        # metadata is not exposed by safetensors.numpy.load; parse the header directly
        n = int.from_bytes(data[:8], "little")
        header = json.loads(data[8 : 8 + n])
        meta = json.loads(header["__metadata__"]["vocab"])
    except (KeyError, ValueError, safetensors.SafetensorError) as exc:
        raise BundleError(f"cannot read the vocabulary ({exc})") from exc
    tensors.pop("empty", None)
    return Vocabulary.from_parts(meta, tensors)


def query_config_from_dict(d: dict[str, Any] | None) -> QueryConfig:
    d = dict(d or {})
    inf = InferenceConfig(**d.pop("inference", {}))
    loc = LocalizeConfig(**d.pop("localize", {}))
    return QueryConfig(
        inference=inf,
        localize=loc,
        **{k: v for k, v in d.items() if k in QueryConfig.__dataclass_fields__},
    )


@dataclass
class Scene:
    """Everything needed to answer queries about one scene."""

    scene_id: str
    bundle: SceneBundle
    model: Any
    query: SceneQuery
    topomap: Any
    occupancy: OccupancyGrid | None
    target_config: TargetConfig
    device: str = "cpu"
    _planner: Any = field(default=None, repr=False)
    lock: threading.RLock = field(default_factory=threading.RLock, repr=False)
    """Held while the map is being updated (readers of the map take it briefly)."""

    @property
    def manifest(self) -> dict[str, Any]:
        return self.bundle.manifest

    @property
    def revision(self) -> int:
        return int(self.bundle.manifest.get("revision", 0))

    @property
    def memory_bytes(self) -> int:
        """Approximate resident size of what this scene holds (field + index), bytes."""
        params = sum(p.numel() * p.element_size() for p in self.model.parameters())
        return int(params + self.query.index.nbytes)

    @classmethod
    def load(
        cls, store: SceneStore, scene_id: str, device: str = "cpu", pool: EncoderPool | None = None
    ) -> Scene:
        from topofield.field.model import TopoFieldModel
        from topofield.topomap.schema import TopoMap

        pool = pool or DEFAULT_POOL
        bundle = store.open(scene_id)
        m = bundle.manifest
        tcfg = TargetConfig.from_dict(m.get("config", {}).get("targets", {}))
        model = TopoFieldModel.load(bundle.file("field.safetensors"), device=device)
        index = QueryIndex.load(
            bundle.file("index.safetensors"),
            m.get("config", {}).get("index", {}).get("dtype", "auto"),
            device,
        )
        vocab = vocab_from_bytes(bundle.read_bytes("vocab.safetensors"))
        text = pool.text(tcfg.text_encoder, tcfg.text_encoder_options, device)
        image = pool.image(tcfg.image_encoder, tcfg.image_encoder_options, device)
        for role, enc in (("text", text), ("image", image)):
            want = m.get("encoders", {}).get(role, {}).get("name")
            if want and want != enc.name:
                raise BundleError(
                    f"scene {scene_id} was built with {role} encoder {want!r} but {enc.name!r} loaded now"
                )
        query = SceneQuery(
            embed_fn(model),
            index,
            vocab,
            text,
            image,
            query_config_from_dict(m.get("config", {}).get("query")),
        )
        topomap = (
            TopoMap.from_json(bundle.read_bytes("topomap.json"))
            if bundle.has("topomap.json")
            else None
        )
        occupancy = None
        if bundle.has("occupancy.png"):
            occupancy = OccupancyGrid.from_png_bytes(
                bundle.read_bytes("occupancy.png"), bundle.read_json("occupancy.json")
            )
        return cls(scene_id, bundle, model, query, topomap, occupancy, tcfg, device)

    def planner(self) -> Any:
        """The path planner over this scene's map (built on first use)."""
        from topofield.topomap.planning import Planner

        if self.topomap is None or self.occupancy is None:
            raise BundleError(f"scene {self.scene_id} has no topometric map to plan on")
        with self.lock:
            if self._planner is None or self._planner.topomap is not self.topomap:
                self._planner = Planner(
                    self.topomap, self.occupancy, self.query, self.query.text_encoder
                )
            return self._planner
