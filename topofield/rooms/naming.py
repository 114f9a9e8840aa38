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
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from topofield.perception.geometric import UNLABELLED
from topofield.perception.protocols import Detector, ImageEncoder, TextEncoder
from topofield.scan.regions import HOME_ROOM_TYPES, RegionLayout
from topofield.scan.scan import Scan

__all__ = [
    "NAMING_METHODS",
    "ROOM_NAMING_PROMPT",
    "NamingConfig",
    "RoomName",
    "name_rooms",
    "objects_by_room",
    "parse_room_names",
]


NAMING_METHODS: tuple[str, ...] = ("clip", "objects", "llm")
"""The kinds of naming evidence, in the order they are gathered."""

ROOM_NAMING_PROMPT = """You name the rooms of a home that a robot scanned. For each room you get
its id, its floor area in square metres, how many doors it has, the ids of the rooms it shares a
door with, the object classes found in it, and the likeliest room types by the other evidence
(with probabilities; may be empty). Choose every room's type from this vocabulary: {types}.
A home usually has one kitchen and one living room; a hallway connects many rooms.

Answer with a JSON object {{"rooms": [{{"id": <room id>, "name": <a type from the vocabulary>,
"confidence": <0..1>, "reason": <a short sentence>}}, ...]}}, one entry for every room, and
nothing else."""
"""System prompt of the LLM naming step (``{types}``: the room-type vocabulary)."""


@dataclass
class NamingConfig:
    """How proposed rooms get their names."""

    room_types: tuple[str, ...] = HOME_ROOM_TYPES
    """The vocabulary of room names (edit freely: e.g. add "garage", "nursery")."""
    methods: tuple[str, ...] = NAMING_METHODS
    """Evidence to use when available, combined (``llm`` only when the build has an LLM)."""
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
    unique_types: tuple[str, ...] = ("kitchen", "living room", "dining room", "laundry room")
    """Types a home rarely has twice: a second room of one costs ``duplicate_penalty``."""
    duplicate_penalty: float = 3.0
    """Log-probability a room pays for being a second room of a ``unique_types`` type (3 nats:
    the evidence must favour the type 20 times over the room's next best to repeat it)."""
    llm_prompt: str | None = None
    """System prompt of the LLM step (None: :data:`ROOM_NAMING_PROMPT`)."""

    def __post_init__(self) -> None:
        types = [" ".join(str(t).split()) for t in self.room_types]
        if not types or any(not t for t in types):
            raise ValueError("room_types must be non-empty names")
        if len(set(types)) != len(types):
            raise ValueError(f"room_types repeat a name: {types}")
        self.room_types = tuple(types)
        unknown = set(self.methods) - set(NAMING_METHODS)
        if unknown:
            raise ValueError(
                f"unknown naming methods {sorted(unknown)}; known: {', '.join(NAMING_METHODS)}"
            )
        if self.duplicate_penalty < 0:
            raise ValueError("duplicate_penalty must be >= 0")


@dataclass
class RoomName:
    """How one room got its name."""

    label: str
    method: str
    """The evidence that decided, joined by ``+`` (``clip``, ``objects``, ``llm``), or
    ``none``."""
    confidence: float
    """Posterior of the chosen type under the evidence (0 for ``none``)."""
    scores: dict[str, float] = field(default_factory=dict)
    """The three most likely types and their posteriors."""
    objects: list[str] = field(default_factory=list)
    """The object classes found in the room."""
    llm_reason: str | None = None
    """The LLM's reason for its choice, or why the LLM step fell back."""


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
            if d.label == UNLABELLED:  # a class-agnostic detection says nothing of the room
                continue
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
    return np.asarray(e / e.sum(axis=-1, keepdims=True), dtype=np.float64)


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
        own = prior.rules.get(" ".join(o.lower().split()), {})
        anywhere = own.get("*") is True
        typical = {t for t in types if own.get(t) is True}  # a rule naming the room type
        logits = (emb_t @ eo) / temperature
        for i, r in enumerate(rules):
            if r is False:
                logits[i] = -1e3
            elif types[i] in typical:
                logits[i] += 3.0
        p = _softmax(logits)
        # an object that belongs anywhere and names no room (a picture, a chair) says little:
        # its name's similarity to a room type is mostly noise
        weak = anywhere and not typical
        total += objects[o] * (0.15 if weak else 1.0) * np.log(np.maximum(p, 1e-9))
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


class _LLMRoom(BaseModel):
    model_config = ConfigDict(extra="ignore")

    id: int
    name: str = Field(min_length=1)
    confidence: float = Field(ge=0.0, le=1.0)
    reason: str | None = None


class _LLMRooms(BaseModel):
    rooms: list[_LLMRoom]


def parse_room_names(content: str, ids: Sequence[int], types: Sequence[str]) -> list[_LLMRoom]:
    """The LLM's reply, strictly: a JSON object ``{"rooms": [...]}`` (optionally in one Markdown
    code fence), every room id once, every name from ``types`` (case and spaces aside).

    Raises:
        LLMError: what is wrong with the reply.
    """
    import re

    from topofield.topomap.validators import LLMError

    text = content.strip()
    fence = re.match(r"^```(?:json|JSON)?\s*\n?(.*?)\n?```$", text, re.DOTALL)
    if fence:
        text = fence.group(1).strip()
    try:
        rooms = _LLMRooms.model_validate_json(text).rooms
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(x) for x in err["loc"])
        raise LLMError(f"room names reply has the wrong shape ({loc}: {err['msg']})") from exc
    if sorted(r.id for r in rooms) != sorted(ids):
        raise LLMError(f"reply names rooms {sorted(r.id for r in rooms)}, expected {sorted(ids)}")
    known = {" ".join(t.lower().split()): t for t in types}
    out = []
    for r in rooms:
        name = known.get(" ".join(r.name.lower().split()))
        if name is None:
            raise LLMError(f"room {r.id}: {r.name!r} is not in the room-type vocabulary")
        out.append(r.model_copy(update={"name": name}))
    return out


def _llm_log_probs(
    llm: Any,
    layout: RegionLayout,
    found: dict[int, dict[str, float]],
    evidence: dict[int, list[tuple[str, np.ndarray]]],
    doors: Sequence[tuple[int, int, tuple[float, float]]],
    cfg: NamingConfig,
) -> tuple[dict[int, np.ndarray], dict[int, str], str | None]:
    """Ask the LLM (an :class:`~topofield.topomap.validators.LLMValidator`: its endpoint,
    retries and back-off) for every room's type. Returns (room id -> log p(type), room id ->
    reason, None) or, when the LLM gave no usable answer after its retries, ({}, {}, why)."""
    import json

    types = list(cfg.room_types)
    neighbours: dict[int, set[int]] = {r.id: set() for r in layout}
    for a, b, _ in doors:
        if a in neighbours and b in neighbours:
            neighbours[a].add(b)
            neighbours[b].add(a)
    rooms = []
    for region in layout:
        ev = evidence[region.id]
        post = _softmax(np.sum([lp for _, lp in ev], axis=0)) if ev else None
        top = (
            {}
            if post is None
            else {types[i]: round(float(post[i]), 3) for i in np.argsort(-post)[:3]}
        )
        rooms.append(
            {
                "id": region.id,
                "area_m2": round(float(region.area), 1),
                "doors": len(neighbours[region.id]),
                "neighbours": sorted(neighbours[region.id]),
                "objects": sorted(found.get(region.id, {})),
                "likely": top,
            }
        )
    prompt = (cfg.llm_prompt or ROOM_NAMING_PROMPT).replace("{types}", ", ".join(types))
    prompt = prompt.replace("{{", "{").replace("}}", "}")
    messages = [
        {"role": "system", "content": prompt},
        {"role": "user", "content": json.dumps({"rooms": rooms})},
    ]
    ids = [r.id for r in layout]
    replies = llm.ask(messages, lambda c: parse_room_names(c, ids, types))
    if isinstance(replies, str):
        return {}, {}, replies
    out, reasons = {}, {}
    k = len(types)
    for r in replies:
        c = min(max(float(r.confidence), 1.0 / k), 0.999)
        lp = np.full(k, np.log((1.0 - c) / max(1, k - 1)))
        lp[types.index(r.name)] = np.log(c)
        out[r.id] = lp
        reasons[r.id] = r.reason or f"the LLM chose {r.name}"
    return out, reasons, None


def _assign(post: np.ndarray, types: Sequence[str], cfg: NamingConfig) -> np.ndarray:
    """Each room's type: the most likely one, except that a second room of a
    ``cfg.unique_types`` type pays ``cfg.duplicate_penalty`` (and, with ``cfg.distinct``, every
    type is used at most once when there are enough): one assignment over all rooms
    (Hungarian on -log p, every type offered once per room, repeats at the penalty)."""
    from scipy.optimize import linear_sum_assignment

    n, k = post.shape
    cost = -np.log(np.maximum(post, 1e-12))
    if cfg.distinct and k >= n:
        rows, cols = linear_sum_assignment(cost)
        return np.asarray(cols)[np.argsort(rows)]
    unique = {" ".join(t.lower().split()) for t in cfg.unique_types}
    extra = np.array([cfg.duplicate_penalty if t.lower() in unique else 0.0 for t in types])
    # column j * n + c: the c-th room that takes type j
    wide = np.concatenate([cost + (extra if c else 0.0) for c in range(n)], axis=1)
    rows, cols = linear_sum_assignment(wide)
    return np.asarray((np.asarray(cols) % k)[np.argsort(rows)], dtype=np.int64)


def name_rooms(
    scan: Scan,
    layout: RegionLayout,
    *,
    text: TextEncoder | None = None,
    image: ImageEncoder | None = None,
    detector: Detector | None = None,
    config: NamingConfig | None = None,
    llm: Any | None = None,
    doors: Sequence[tuple[int, int, tuple[float, float]]] = (),
) -> tuple[RegionLayout, list[RoomName]]:
    """Name every region of ``layout`` from the evidence available (module docstring).

    Args:
        llm: an :class:`~topofield.topomap.validators.LLMValidator` (the build's LLM adapter):
            asked last, with every room's objects, area, doors and the other evidence's
            likeliest types; when it gives no usable answer the other evidence decides and each
            room's ``llm_reason`` says why.
        doors: (room a, room b, (x, y)) where rooms meet (:class:`RoomSegmentation` ``doors``),
            for the LLM's neighbour lists.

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
    use_objects = "objects" in cfg.methods and text is not None
    if detector is not None and (use_objects or ("llm" in cfg.methods and llm is not None)):
        found = objects_by_room(scan, layout, detector, frames)  # evidence, and the LLM's context
    if use_objects:
        assert text is not None
        for rid, objs in found.items():
            lp_obj = _object_log_probs(objs, types, text, cfg.temperature)
            if lp_obj is not None:
                evidence[rid].append(("objects", lp_obj))
    reasons: dict[int, str] = {}
    if "llm" in cfg.methods and llm is not None:
        answers, reasons, failed = _llm_log_probs(llm, layout, found, evidence, doors, cfg)
        for rid, lp in answers.items():
            evidence[rid].append(("llm", lp))
        if failed is not None:
            reasons = {r.id: f"llm fallback: {failed}" for r in layout}
    post = np.zeros((len(layout), len(types)))
    methods = []
    for k, region in enumerate(layout):
        ev = evidence[region.id]
        methods.append("+".join(m for m, _ in ev) if ev else "none")
        post[k] = _softmax(np.sum([lp for _, lp in ev], axis=0)) if ev else 1.0 / len(types)
    choice = _assign(post, types, cfg) if len(layout) else np.zeros(0, np.int64)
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
            RoomName(
                label,
                method,
                round(conf, 4),
                scores,
                sorted(found.get(region.id, {})),
                reasons.get(region.id),
            )
        )
        regions.append(
            dataclasses.replace(
                region, label=label, name_method=method, name_confidence=round(conf, 4)
            )
        )
    return RegionLayout(regions, meta=layout.meta), names
