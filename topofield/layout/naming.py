"""Names for proposed rooms, from what the scan shows of them.

Evidence, in order of what is available (several combine: their log-probabilities add):

- ``clip``: an image encoder that embeds text (CLIP) compares the views taken inside a room with
  ``"a photo of a <room type>"``.
- ``objects``: the objects found in the room (any detector, e.g. the scan's annotations) against
  each room type: the edge prior's explicit rules first (a toilet is only in a bathroom), else
  the sentence encoder's similarity of the object's and the room type's names.
- otherwise the room keeps ``room N`` (method ``none``).

Each decision is a :class:`RoomName` (label, method, confidence = the winning type's posterior,
top scores); :func:`name_rooms` writes them into the layout's regions (``name_method``,
``name_confidence``), so they reach ``regions.json``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from topofield.perception.protocols import Detector, ImageEncoder, TextEncoder
from topofield.scan.regions import HOME_ROOM_TYPES, RegionLayout
from topofield.scan.scan import Scan

__all__ = ["NamingConfig", "RoomName", "name_rooms", "objects_by_room"]


@dataclass
class NamingConfig:
    """How proposed rooms get their names."""

    room_types: tuple[str, ...] = HOME_ROOM_TYPES
    """The vocabulary of room names (edit freely: e.g. add "garage", "nursery")."""
    methods: tuple[str, ...] = ("clip", "objects")
    """Evidence to use when available, combined."""
    prompt: str = "a photo of a {}"
    """Text prompt of a room type for the image encoder."""
    temperature: float = 0.05
    """Softmax temperature of the sentence encoder's object -> room type cosines."""
    clip_scale: float = 100.0
    """Logit scale of CLIP's image-text cosines (CLIP's own)."""
    frame_step: int = 2
    """Every ``frame_step``-th frame is looked at."""
    views_per_room: int = 8
    """Most views of a room the image encoder embeds."""
    min_confidence: float = 0.0
    """A room whose best type is less likely than this keeps ``room N``."""
    distinct: bool = False
    """Give every room a different type when there are enough (a one-to-one assignment on the
    scores); off by default: a home may have two bedrooms."""

    def __post_init__(self) -> None:
        types = [" ".join(str(t).split()) for t in self.room_types]
        if not types or any(not t for t in types):
            raise ValueError("room_types must be non-empty names")
        if len(set(types)) != len(types):
            raise ValueError(f"room_types repeat a name: {types}")
        self.room_types = tuple(types)
        unknown = set(self.methods) - {"clip", "objects"}
        if unknown:
            raise ValueError(f"unknown naming methods {sorted(unknown)}; known: clip, objects")


@dataclass
class RoomName:
    """How one room got its name."""

    label: str
    method: str
    """``clip``, ``objects``, ``clip+objects`` or ``none``."""
    confidence: float
    """Posterior of the chosen type under the evidence (0 for ``none``)."""
    scores: dict[str, float] = field(default_factory=dict)
    """The three most likely types and their posteriors."""
    objects: list[str] = field(default_factory=list)
    """The object classes found in the room."""


def objects_by_room(
    scan: Scan, layout: RegionLayout, detector: Detector, frames: Sequence[int]
) -> dict[int, dict[str, float]]:
    """Object classes seen in each region: region id -> class -> weight (instances when the
    detector reports instance ids, else detections / 3 capped at 1 per class and frame run)."""
    seen: dict[tuple[int, str, Any], int] = {}
    for frame in scan.frames(frames):
        dets = detector.detect(frame, scan.instance_table)
        if not dets:
            continue
        for d in dets:
            xyz = _mask_point(frame, d.mask, scan.depth_range)
            if xyz is None:
                continue
            rid = int(layout.region_of(xyz[None])[0])
            if rid < 0:
                continue
            key = (rid, d.label, d.instance_id)
            seen[key] = seen.get(key, 0) + 1
    out: dict[int, dict[str, float]] = {r.id: {} for r in layout}
    for (rid, label, iid), n in seen.items():
        w = 1.0 if iid is not None else min(1.0, n / 3.0)
        out[rid][label] = out[rid].get(label, 0.0) + w
    return out


def _mask_point(
    frame: Any, mask: np.ndarray, depth_range: tuple[float, float]
) -> np.ndarray | None:
    """World position (median of the back-projected pixels) of a detection mask."""
    from topofield.scan.camera import backproject

    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    step = max(1, len(xs) // 400)
    pixels = np.stack([xs[::step], ys[::step]], axis=1)
    pts, valid = backproject(frame.depth, frame.intrinsics, frame.pose, pixels, *depth_range)
    return np.median(pts[valid], axis=0) if valid.any() else None


def _softmax(x: np.ndarray) -> np.ndarray:
    e = np.exp(x - x.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def _object_log_probs(
    objects: dict[str, float], types: Sequence[str], text: TextEncoder, temperature: float
) -> np.ndarray | None:
    """Sum over the room's objects of log p(type | object); None when no object informs."""
    from topofield.topomap.validators import PriorValidator

    prior = PriorValidator(text)
    total = np.zeros(len(types))
    informative = False
    labels = sorted(objects)
    if not labels:
        return None
    emb_t = text.encode_texts(list(types))
    emb_o = text.encode_texts(labels)
    for o, eo in zip(labels, emb_o, strict=True):
        rules = [prior.rule(o, t) for t in types]
        anywhere = prior.rules.get(o.lower(), {}).get("*") is True
        logits = (emb_t @ eo) / temperature
        for i, r in enumerate(rules):
            if r is False:
                logits[i] = -1e3
            elif r is True and not anywhere:
                logits[i] += 2.0
        p = _softmax(logits)
        # an object that belongs anywhere (a picture, a chair) says less about the room
        total += objects[o] * (0.5 if anywhere else 1.0) * np.log(np.maximum(p, 1e-9))
        informative = True
    return total if informative else None


def _clip_log_probs(
    scan: Scan,
    layout: RegionLayout,
    image: ImageEncoder,
    frames: Sequence[int],
    cfg: NamingConfig,
) -> dict[int, np.ndarray]:
    """Per region: log p(type | its views) from the image encoder's text tower."""
    centres = scan.camera_centers[list(frames)]
    rid = layout.region_of(centres[:, :2])
    texts = [cfg.prompt.format(t) for t in cfg.room_types]
    emb_t = image.encode_texts(texts)  # type: ignore[attr-defined]
    out = {}
    for region in layout:
        idx = [int(f) for f, r in zip(frames, rid, strict=True) if r == region.id]
        if not idx:
            continue
        pick = np.linspace(0, len(idx) - 1, min(len(idx), cfg.views_per_room)).round().astype(int)
        views = [scan[idx[k]].rgb for k in pick]
        emb = image.encode_images(views).mean(axis=0)
        emb /= max(float(np.linalg.norm(emb)), 1e-12)
        out[region.id] = np.log(_softmax(cfg.clip_scale * (emb_t @ emb)))
    return out


def name_rooms(
    scan: Scan,
    layout: RegionLayout,
    *,
    text: TextEncoder | None = None,
    image: ImageEncoder | None = None,
    detector: Detector | None = None,
    config: NamingConfig | None = None,
) -> tuple[RegionLayout, list[RoomName]]:
    """Name every region of ``layout`` from the evidence available (module docstring).

    Returns the named layout (same ids and polygons; ``name_method`` / ``name_confidence`` set)
    and one :class:`RoomName` per region, in layout order.
    """
    cfg = config or NamingConfig()
    types = list(cfg.room_types)
    frames = list(range(0, len(scan), max(1, cfg.frame_step)))
    evidence: dict[int, list[tuple[str, np.ndarray]]] = {r.id: [] for r in layout}
    found: dict[int, dict[str, float]] = {r.id: {} for r in layout}
    if "clip" in cfg.methods and image is not None and getattr(image, "supports_text", False):
        for rid, lp in _clip_log_probs(scan, layout, image, frames, cfg).items():
            evidence[rid].append(("clip", lp))
    if "objects" in cfg.methods and detector is not None and text is not None:
        found = objects_by_room(scan, layout, detector, frames)
        for rid, objs in found.items():
            lp = _object_log_probs(objs, types, text, cfg.temperature)
            if lp is not None:
                evidence[rid].append(("objects", lp))
    post = np.zeros((len(layout), len(types)))
    methods = []
    for k, region in enumerate(layout):
        ev = evidence[region.id]
        methods.append("+".join(m for m, _ in ev) if ev else "none")
        post[k] = _softmax(np.sum([lp for _, lp in ev], axis=0)) if ev else 0.0
    choice = post.argmax(axis=1)
    if cfg.distinct and len(types) >= len(layout):
        from scipy.optimize import linear_sum_assignment

        rows, cols = linear_sum_assignment(-np.log(np.maximum(post, 1e-12)))
        choice = np.asarray(cols)[np.argsort(rows)]
    names, regions = [], []
    for k, region in enumerate(layout):
        conf = float(post[k, choice[k]])
        method = methods[k]
        if method == "none" or conf < cfg.min_confidence:
            label, method, conf = f"room {k + 1}", "none", 0.0
        else:
            label = types[int(choice[k])]
        top = np.argsort(-post[k])[:3]
        scores = (
            {types[i]: round(float(post[k, i]), 4) for i in top} if methods[k] != "none" else {}
        )
        names.append(
            RoomName(label, method, round(conf, 4), scores, sorted(found.get(region.id, {})))
        )
        regions.append(
            dataclasses.replace(
                region, label=label, name_method=method, name_confidence=round(conf, 4)
            )
        )
    return RegionLayout(regions, meta=layout.meta), names
