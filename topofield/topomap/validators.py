"""Edge validation: which candidate edges are reasonable (paper: "filter the unreasonable
relation noise powered by LLM (e.g., it's almost impossible that a bike is in bedroom)").

- :class:`PriorValidator` (offline default) judges object-region pairs with a sentence
  encoder and a small editable table of explicit allow / deny rules that overrides the score.
- :class:`LLMValidator` asks any OpenAI-compatible chat-completions server (vLLM, llama.cpp
  server, Ollama, ...) with a JSON-only prompt in the spirit of the supplement (A.7), parses the
  reply strictly, retries with backoff, and falls back to another validator (the prior by
  default) when the server fails, times out, refuses the connection or answers nonsense; the
  fallback is recorded in each edge's ``validation``.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, Protocol, TypeVar, runtime_checkable

import httpx
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from topofield.perception.cache import CachedEncoderMixin
from topofield.perception.protocols import TextEncoder
from topofield.scan.regions import HOME_ROOM_TYPES
from topofield.topomap.relations import article
from topofield.topomap.schema import Edge, Vertex

__all__ = [
    "DEFAULT_PROMPT",
    "DEFAULT_REGION_VOCABULARY",
    "PLAUSIBILITY_RULES",
    "EdgeDecision",
    "EdgeValidator",
    "KeepAllValidator",
    "LLMEdgeDecision",
    "LLMError",
    "LLMValidator",
    "PriorValidator",
    "ValidatorConfig",
    "build_validator",
    "load_rules",
    "parse_llm_reply",
]

T = TypeVar("T")


@dataclass(frozen=True)
class EdgeDecision:
    """A validator's verdict on one candidate edge."""

    keep: bool
    """Whether the edge goes into the map."""
    reason: str
    """Why, in words."""
    caption: str | None = None
    """A caption that replaces the template one (LLMs write them), or None."""
    source: str = "prior"
    """Which validator decided (``"prior"``, ``"llm:<model>"``, ``"prior (llm fallback: ...)"``)."""
    relationship: str | None = None
    """A relationship that replaces the proposed one, or None."""
    position_relation: str | None = None
    """A position relation that replaces the geometric one, or None."""
    fallback: str | None = None
    """Why a fallback validator decided, or None."""


@runtime_checkable
class EdgeValidator(Protocol):
    """Judges candidate edges; returns one decision per candidate, in order."""

    name: str
    """Short name recorded in ``Edge.validation.source``."""

    def validate(self, candidates: list[Edge], vertices: dict[int, Vertex]) -> list[EdgeDecision]:
        """``vertices`` holds (at least) every endpoint of ``candidates``, by id."""
        ...


class KeepAllValidator:
    """Keeps every candidate (geometry alone decides)."""

    name = "geometry"

    def validate(self, candidates: list[Edge], vertices: dict[int, Vertex]) -> list[EdgeDecision]:
        return [EdgeDecision(True, "kept without validation", source=self.name) for _ in candidates]


# --- the prior ----------------------------------------------------------------------------------

DEFAULT_REGION_VOCABULARY: tuple[str, ...] = (
    *HOME_ROOM_TYPES,
    "garage",
    "closet",
    "balcony",
    "family room",
)
"""Region labels the prior compares against besides the map's own (keeps its score stable in a
map with few regions)."""

PLAUSIBILITY_RULES: dict[str, dict[str, bool]] = {
    # objects that belong almost anywhere indoors
    **{
        o: {"*": True}
        for o in (
            "plant",
            "picture",
            "rug",
            "lamp",
            "cabinet",
            "shelf",
            "chair",
            "table",
            "mirror",
            "basket",
            "clock",
            "curtain",
            "window",
            "door",
            "box",
            "trash can",
            "light",
            "radiator",
            "heater",
            "stool",
            "bench",
            "vase",
            "towel",
        )
    },
    "toilet": {"bathroom": True, "toilet": True, "*": False},
    "bathtub": {"bathroom": True, "*": False},
    "shower": {"bathroom": True, "*": False},
    "bed": {"bedroom": True, "guest room": True, "*": False},
    "nightstand": {"bedroom": True, "guest room": True, "kitchen": False, "bathroom": False},
    "wardrobe": {"bedroom": True, "hallway": True, "kitchen": False, "bathroom": False},
    "stove": {"kitchen": True, "*": False},
    "oven": {"kitchen": True, "*": False},
    "fridge": {"kitchen": True, "bedroom": False, "bathroom": False, "office": False},
    "dishwasher": {"kitchen": True, "*": False},
    "washing machine": {
        "laundry room": True,
        "bathroom": True,
        "kitchen": True,
        "bedroom": False,
        "living room": False,
        "office": False,
        "dining room": False,
    },
    "sink": {
        "kitchen": True,
        "bathroom": True,
        "laundry room": True,
        "bedroom": False,
        "office": False,
        "living room": False,
    },
    **{
        bike: {
            "garage": True,
            "hallway": True,
            "bedroom": False,
            "bathroom": False,
            "kitchen": False,
            "dining room": False,
        }
        for bike in ("bike", "bicycle")
    },
    "car": {"garage": True, "*": False},
    "sofa": {"bathroom": False, "kitchen": False},
    "desk": {"bathroom": False},
    "tv": {"bathroom": False},
    # belong anywhere, but say "hallway" when found (room naming boosts specific rules)
    **{o: {"hallway": True, "*": True} for o in ("coat rack", "shoe rack", "umbrella stand")},
}
"""Object class -> region label (or ``"*"`` for any) -> allowed. Rules override the sentence
encoder's score; edit freely or pass your own (``PriorValidator(rules=...)`` or a JSON file of
the same shape via ``rules_path``)."""


def load_rules(path: str | Path) -> dict[str, dict[str, bool]]:
    """Read rules ``{"<object>": {"<region>" | "*": true | false}}`` from a JSON file."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read plausibility rules: {exc}") from exc
    try:
        return TypeAdapter(dict[str, dict[str, bool]]).validate_python(data, strict=True)
    except ValidationError as exc:
        raise ValueError(
            f'{path}: plausibility rules must be {{"<object>": {{"<region>": true|false}}}}: {exc}'
        ) from exc


def _norm(label: str) -> str:
    return " ".join(label.lower().replace("_", " ").split())


class PriorValidator(CachedEncoderMixin):
    """Offline plausibility of object-region edges; every other edge type passes.

    An explicit rule (object, region) or (object, ``"*"``) decides first. Otherwise the
    sentence encoder scores how much the object belongs to the region compared with the other
    regions: ``margin = cos(obj, region) - max_r cos(obj, r)`` over the map's region labels and
    :data:`DEFAULT_REGION_VOCABULARY`; the edge is rejected when ``margin < min_margin`` (the
    object clearly belongs somewhere else).
    """

    name = "prior"

    def __init__(
        self,
        text_encoder: TextEncoder | None = None,
        rules: Mapping[str, Mapping[str, bool]] | None = None,
        rules_path: str | Path | None = None,
        min_margin: float = -0.25,
        vocabulary: Sequence[str] = DEFAULT_REGION_VOCABULARY,
    ) -> None:
        """Args:
        text_encoder: sentence encoder; None loads the default (``get_text_encoder("sbert")``)
            the first time a score is needed.
        rules: replaces :data:`PLAUSIBILITY_RULES`; ``rules_path`` (JSON) is merged on top.
        min_margin: cosine margin below which an object-region pair is implausible.
        vocabulary: extra region labels to compare against.
        """
        base = PLAUSIBILITY_RULES if rules is None else rules
        self.rules: dict[str, dict[str, bool]] = {
            _norm(o): {_norm(r): bool(v) for r, v in d.items()} for o, d in base.items()
        }
        if rules_path is not None:
            for o, d in load_rules(rules_path).items():
                self.rules.setdefault(_norm(o), {}).update({_norm(r): v for r, v in d.items()})
        self._encoder = text_encoder
        self.min_margin = float(min_margin)
        self.vocabulary = [_norm(v) for v in vocabulary]

    def rule(self, obj: str, region: str) -> bool | None:
        """The explicit rule for the pair, or None."""
        d = self.rules.get(_norm(obj))
        if not d:
            return None
        r = _norm(region)
        if r in d:
            return d[r]
        return d.get("*")

    def plausibility(self, obj: str, region: str, regions: Sequence[str] = ()) -> tuple[bool, str]:
        """``(plausible, reason)`` for "an ``obj`` in the ``region``"."""
        ruled = self.rule(obj, region)
        if ruled is not None:
            verdict = "allows" if ruled else "forbids"
            return ruled, f"rule {verdict} {article(_norm(obj))} in the {_norm(region)}"
        vocab = list(dict.fromkeys([_norm(region), *(_norm(r) for r in regions), *self.vocabulary]))
        emb = self._embed([_norm(obj), *vocab])
        sims = emb[1:] @ emb[0]
        best = int(np.argmax(sims))
        margin = float(sims[0] - sims[best])
        if margin < self.min_margin:
            return False, (
                f"{article(_norm(obj))} belongs in the {vocab[best]} (similarity {sims[best]:.2f}) far more "
                f"than in the {_norm(region)} ({sims[0]:.2f}; margin {margin:.2f} < {self.min_margin:.2f})"
            )
        return (
            True,
            f"plausible: {article(_norm(obj))} in the {_norm(region)} (margin {margin:.2f})",
        )

    def validate(self, candidates: list[Edge], vertices: dict[int, Vertex]) -> list[EdgeDecision]:
        regions = sorted({v.class_name for v in vertices.values() if v.node_type == "region"})
        out = []
        for e in candidates:
            if e.edge_type != "object_region":
                out.append(
                    EdgeDecision(
                        True, f"{e.edge_type} edges follow from geometry", source=self.name
                    )
                )
                continue
            obj, reg = vertices[e.start_node], vertices[e.end_node]
            keep, reason = self.plausibility(obj.class_name, reg.class_name, regions)
            out.append(EdgeDecision(keep, reason, source=self.name))
        return out


# --- the LLM ------------------------------------------------------------------------------------

DEFAULT_PROMPT = """You are an excellent graph managing agent. Given the nodes of a topometric map \
of an indoor environment and candidate edges between them, you judge every candidate edge with \
general knowledge and the nodes' 3D bounding boxes.

Each node is a JSON object with the fields:
1. id: a unique number
2. node_type: region, object or entrance
3. class: an extremely brief description
4. bbox_center: the 3D bounding box center in metres (x points east, y north, z up)
5. bbox_extent: the 3D bounding box size in metres
6. caption: a sentence describing the node

Each candidate edge is a JSON object with the fields id, edge_type ("start type_end type"), \
start_node and end_node (node ids) and a proposed relationship.

For every candidate edge produce one JSON object with exactly these keys:
1. "id": the id of the candidate edge, unchanged
2. "relationship": the relationship that best describes how the start node relates to the end \
node (e.g. "belong", "on", "next to", "connected"). Set "false" if the relation is not \
reasonable (e.g. a toilet in a kitchen, a bike in a bedroom): the edge is refused.
3. "position_relation": the position of the start node a relative to the end node b according \
to their bounding boxes, e.g. "a in the center of b" or "b to the southeast of a".
4. "caption": one sentence explaining why the position_relation is reasonable.

Answer with a JSON list of these objects, one for each candidate edge, and nothing else."""
"""System prompt of :class:`LLMValidator` (supplement A.7, adapted to JSON in / JSON out)."""


class LLMEdgeDecision(BaseModel):
    """One element of the reply list the LLM must produce."""

    model_config = ConfigDict(extra="forbid")

    id: int
    relationship: str = Field(min_length=1)
    position_relation: str
    caption: str
    reason: str | None = None


class _ChatMessage(BaseModel):
    content: str


class _ChatChoice(BaseModel):
    message: _ChatMessage


class _ChatCompletion(BaseModel):
    choices: list[_ChatChoice] = Field(min_length=1)


class LLMError(Exception):
    """The LLM did not give a usable answer (message: why, for the fallback record)."""

    def __init__(self, message: str, retry: bool = True) -> None:
        self.retry = retry
        super().__init__(message)


_FENCE = re.compile(r"^```(?:json|JSON)?\s*\n?(.*?)\n?```$", re.DOTALL)
_DECISIONS = TypeAdapter(list[LLMEdgeDecision])
_REFUSALS = {"false", "no", "none", "refused", "reject", "rejected", ""}


def parse_llm_reply(content: str, expected_ids: Sequence[int]) -> list[LLMEdgeDecision]:
    """Parse the assistant's message strictly.

    Accepted: a JSON list of :class:`LLMEdgeDecision` objects (or ``{"edges": [...]}``),
    optionally inside one Markdown code fence. Every expected edge id exactly once, nothing
    else. Raises :class:`LLMError` saying what is wrong.
    """
    text = content.strip()
    m = _FENCE.match(text)
    if m:
        text = m.group(1).strip()
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LLMError(f"reply is not JSON ({exc.msg} at char {exc.pos})") from exc
    if isinstance(data, dict) and set(data) == {"edges"}:
        data = data["edges"]
    if not isinstance(data, list):
        raise LLMError(f"reply must be a JSON list of decisions, got {type(data).__name__}")
    try:
        decisions = _DECISIONS.validate_python(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(x) for x in err["loc"])
        raise LLMError(f"reply has the wrong shape ({loc}: {err['msg']})") from exc
    ids = [d.id for d in decisions]
    if sorted(ids) != sorted(expected_ids):
        raise LLMError(f"reply covers edges {sorted(ids)}, expected {sorted(expected_ids)}")
    return decisions


class LLMValidator:
    """Edge validation by an LLM behind an OpenAI-compatible ``/chat/completions`` endpoint.

    Candidates go in batches of ``batch_size`` edges per request. A request that times out,
    cannot connect, gets an HTTP error or a reply that :func:`parse_llm_reply` refuses is
    retried up to ``max_retries`` times (waiting ``backoff * 2**attempt`` seconds); then the
    batch goes to ``fallback`` and each decision records ``source = "<fallback> (llm fallback:
    <why>)"``.
    """

    def __init__(
        self,
        base_url: str,
        model: str,
        api_key: str | None = None,
        timeout: float = 30.0,
        max_retries: int = 2,
        batch_size: int = 16,
        fallback: EdgeValidator | None = None,
        backoff: float = 0.5,
        temperature: float = 0.0,
        prompt: str = DEFAULT_PROMPT,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        """Args:
        base_url: e.g. ``http://localhost:8000/v1`` (requests go to ``{base_url}/chat/completions``).
        model: the model name the server expects.
        api_key: sent as ``Authorization: Bearer <api_key>`` when given.
        timeout: seconds per network operation (connect, read, write).
        max_retries: retries after the first attempt of a batch.
        batch_size: candidate edges per request.
        fallback: decides batches the LLM could not; None = :class:`PriorValidator` (the
            default sentence encoder loads on first use).
        backoff: first retry delay, seconds (doubles each retry).
        temperature: sampling temperature sent to the server.
        prompt: the system prompt.
        transport: an httpx transport (tests, proxies).
        """
        if batch_size < 1 or max_retries < 0 or timeout <= 0:
            raise ValueError("batch_size >= 1, max_retries >= 0 and timeout > 0 are required")
        self.base_url = base_url.rstrip("/")
        self.model = model
        self.name = f"llm:{model}"
        self.timeout = float(timeout)
        self.max_retries = int(max_retries)
        self.batch_size = int(batch_size)
        self.fallback: EdgeValidator = fallback if fallback is not None else PriorValidator()
        self.backoff = float(backoff)
        self.temperature = float(temperature)
        self.prompt = prompt
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self._client = httpx.Client(
            timeout=httpx.Timeout(self.timeout), headers=headers, transport=transport
        )
        self.requests = 0
        """HTTP requests sent so far (all attempts)."""
        self.failures: list[str] = []
        """Why each batch that fell back failed."""

    def close(self) -> None:
        self._client.close()

    def __enter__(self) -> LLMValidator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def messages(
        self, batch: Sequence[Edge], vertices: Mapping[int, Vertex]
    ) -> list[dict[str, str]]:
        """The chat messages for one batch: the system prompt and the nodes + candidates JSON."""
        ids = sorted({i for e in batch for i in (e.start_node, e.end_node)})
        payload = {
            "nodes": [vertices[i].summary() for i in ids],
            "candidate_edges": [
                {
                    "id": e.id,
                    "edge_type": e.edge_type,
                    "start_node": e.start_node,
                    "end_node": e.end_node,
                    "relationship": e.relationship,
                }
                for e in batch
            ],
        }
        return [
            {"role": "system", "content": self.prompt},
            {"role": "user", "content": json.dumps(payload)},
        ]

    def _ask(self, batch: Sequence[Edge], vertices: Mapping[int, Vertex]) -> list[LLMEdgeDecision]:
        content = self.chat(self.messages(batch, vertices))
        return parse_llm_reply(content, [e.id for e in batch])

    def chat(self, messages: Sequence[Mapping[str, str]]) -> str:
        """One chat-completions request: the assistant message's text.

        Raises:
            LLMError: timeout, no connection, an HTTP error (``retry`` False for 4xx other than
                408 / 429) or an answer that is not a chat completion.
        """
        body = {"model": self.model, "messages": list(messages), "temperature": self.temperature}
        self.requests += 1
        try:
            resp = self._client.post(f"{self.base_url}/chat/completions", json=body)
        except httpx.TimeoutException as exc:
            raise LLMError(f"timeout after {self.timeout:g} s ({type(exc).__name__})") from exc
        except httpx.ConnectError as exc:
            raise LLMError(f"cannot connect to {self.base_url} ({exc})") from exc
        except httpx.HTTPError as exc:
            raise LLMError(f"request failed ({type(exc).__name__}: {exc})") from exc
        if resp.status_code != 200:
            retry = resp.status_code >= 500 or resp.status_code in (408, 429)
            raise LLMError(
                f"HTTP {resp.status_code} from the server: {resp.text[:200]!r}", retry=retry
            )
        try:
            completion = _ChatCompletion.model_validate_json(resp.content)
        except ValidationError as exc:
            raise LLMError("the server's answer is not a chat completion") from exc
        return completion.choices[0].message.content

    def validate(self, candidates: list[Edge], vertices: dict[int, Vertex]) -> list[EdgeDecision]:
        out: list[EdgeDecision] = []
        for s in range(0, len(candidates), self.batch_size):
            batch = candidates[s : s + self.batch_size]
            out.extend(self._validate_batch(batch, vertices))
        return out

    def ask(self, messages: Sequence[Mapping[str, str]], parse: Callable[[str], T]) -> T | str:
        """:meth:`chat` and ``parse`` the reply, retried up to ``max_retries`` times (waiting
        ``backoff * 2**attempt`` seconds) while the failure is one a retry may cure. Returns the
        parsed reply, or a ``str`` saying why the last attempt failed."""
        why = "no attempt"
        for attempt in range(self.max_retries + 1):
            try:
                return parse(self.chat(messages))
            except LLMError as exc:
                why = str(exc)
                if not exc.retry:
                    break
                if attempt < self.max_retries:
                    time.sleep(self.backoff * 2**attempt)
        return why

    def _validate_batch(self, batch: list[Edge], vertices: dict[int, Vertex]) -> list[EdgeDecision]:
        ids = [e.id for e in batch]
        replies = self.ask(self.messages(batch, vertices), lambda c: parse_llm_reply(c, ids))
        if not isinstance(replies, str):
            by_id = {r.id: r for r in replies}
            decisions = []
            for e in batch:
                r = by_id[e.id]
                keep = r.relationship.strip().lower() not in _REFUSALS
                reason = r.reason or (
                    r.caption if keep else f"the LLM refused the edge: {r.caption}"
                )
                decisions.append(
                    EdgeDecision(
                        keep,
                        reason,
                        caption=r.caption or None,
                        source=self.name,
                        relationship=r.relationship if keep else None,
                        position_relation=r.position_relation or None,
                    )
                )
            return decisions
        why = replies
        self.failures.append(why)
        fb = self.fallback.validate(batch, vertices)
        return [replace(d, source=f"{d.source} (llm fallback: {why})", fallback=why) for d in fb]


@dataclass
class ValidatorConfig:
    """Which edge validator checks the map's edges."""

    kind: Literal["prior", "llm"] = "prior"
    """``prior`` (offline: sentence-encoder plausibility + rules) or ``llm`` (an
    OpenAI-compatible chat-completions server, falling back to the prior when it fails)."""
    llm_url: str | None = None
    """Base URL of the chat-completions server (e.g. ``http://localhost:8080/v1``)."""
    llm_model: str | None = None
    """Model name the server is asked for."""
    llm_api_key: str | None = field(default=None, repr=False)
    """Bearer key of the server (never written to a manifest)."""

    def __post_init__(self) -> None:
        if self.kind not in ("prior", "llm"):
            raise ValueError(f"unknown validator {self.kind!r}; known: prior, llm")
        if self.kind == "llm" and (not self.llm_url or not self.llm_model):
            raise ValueError("validator 'llm' needs llm_url and llm_model")

    def public(self) -> dict[str, Any]:
        """The config without the key (for manifests and logs)."""
        return {"kind": self.kind, "llm_url": self.llm_url, "llm_model": self.llm_model}


def build_validator(config: ValidatorConfig, text_encoder: TextEncoder | None) -> EdgeValidator:
    """The validator of ``config``; the LLM one falls back to the prior with ``text_encoder``."""
    prior = PriorValidator(text_encoder)
    if config.kind == "prior":
        return prior
    assert config.llm_url is not None and config.llm_model is not None  # __post_init__
    return LLMValidator(
        config.llm_url, config.llm_model, api_key=config.llm_api_key, fallback=prior
    )
