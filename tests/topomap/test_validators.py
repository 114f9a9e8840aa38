"""Edge validators: the sentence-encoder prior, and the LLM adapter against a real HTTP server
that speaks the chat-completions protocol on a loopback port."""

from __future__ import annotations

import json
import math
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from tests.local_http import serving
from topofield.topomap import (
    Edge,
    EdgeDecision,
    LLMValidator,
    PriorValidator,
    Vertex,
    parse_llm_reply,
)
from topofield.topomap.validators import LLMError

IMPLAUSIBLE = [
    ("toilet", "kitchen"),
    ("bike", "bedroom"),
    ("bathtub", "living room"),
    ("bed", "kitchen"),
    ("stove", "bathroom"),
    ("washing machine", "bedroom"),
    ("fridge", "bathroom"),
    ("oven", "bedroom"),
    ("shower", "office"),
    ("car", "living room"),
]
PLAUSIBLE = [
    ("sink", "kitchen"),
    ("sink", "bathroom"),
    ("toilet", "bathroom"),
    ("bed", "bedroom"),
    ("sofa", "living room"),
    ("tv", "living room"),
    ("plant", "bathroom"),
    ("chair", "dining room"),
    ("desk", "office"),
    ("coat rack", "hallway"),
    ("cabinet", "laundry room"),
    ("shelf", "office"),
    ("mirror", "hallway"),
    ("nightstand", "bedroom"),
    ("washing machine", "laundry room"),
    ("picture", "kitchen"),
    ("wardrobe", "bedroom"),
    ("basket", "laundry room"),
]


def pair_graph(pairs: list[tuple[str, str]]) -> tuple[list[Edge], dict[int, Vertex]]:
    """One object vertex and one region vertex per pair, and an object-region edge between."""
    vertices: dict[int, Vertex] = {}
    edges = []
    for k, (obj, region) in enumerate(pairs):
        r = Vertex(
            id=2 * k,
            node_type="region",
            class_name=region,
            bbox_center=(2.0 + 5 * k, 2.0, 1.3),
            bbox_extent=(4.0, 4.0, 2.6),
        )
        o = Vertex(
            id=2 * k + 1,
            node_type="object",
            class_name=obj,
            bbox_center=(2.0 + 5 * k, 2.5, 0.5),
            bbox_extent=(0.6, 0.6, 1.0),
        )
        vertices[r.id], vertices[o.id] = r, o
        edges.append(
            Edge(
                id=100 + k,
                edge_type="object_region",
                start_node=o.id,
                end_node=r.id,
                relationship="belong",
            )
        )
    return edges, vertices


# --- the prior ----------------------------------------------------------------------------


def test_prior_rejects_implausible_and_keeps_plausible(prior: PriorValidator) -> None:
    edges, vertices = pair_graph(IMPLAUSIBLE + PLAUSIBLE)
    decisions = prior.validate(edges, vertices)
    assert len(decisions) == len(edges)
    verdict = {
        (vertices[e.start_node].class_name, vertices[e.end_node].class_name): d
        for e, d in zip(edges, decisions, strict=True)
    }
    for pair in IMPLAUSIBLE:
        assert not verdict[pair].keep, (pair, verdict[pair].reason)
    for pair in PLAUSIBLE:
        assert verdict[pair].keep, (pair, verdict[pair].reason)
    assert all(d.source == "prior" and d.reason for d in decisions)


def test_prior_score_alone_catches_the_obvious(text_encoder) -> None:
    """Without any rules the sentence encoder still refuses the clearest cases and keeps every
    pair the synthetic apartments use."""
    from topofield.scan.synthetic.plausibility import FURNITURE, ROOM_TYPES

    bare = PriorValidator(text_encoder, rules={})
    for obj, region in [
        ("toilet", "kitchen"),
        ("bathtub", "kitchen"),
        ("washing machine", "bedroom"),
    ]:
        keep, reason = bare.plausibility(obj, region, ROOM_TYPES)
        assert not keep and "belongs in the" in reason
    for region, table in FURNITURE.items():
        for obj in table:
            assert bare.plausibility(obj, region, ROOM_TYPES)[0], (obj, region)


def test_rules_file_overrides_the_score(text_encoder, tmp_path: Path) -> None:
    path = tmp_path / "rules.json"
    path.write_text(json.dumps({"toilet": {"kitchen": True}, "plant": {"*": False}}))
    v = PriorValidator(text_encoder, rules_path=path)
    assert v.plausibility("toilet", "kitchen")[0]
    assert not v.plausibility("plant", "office")[0]
    assert v.plausibility("toilet", "bathroom")[0]  # the default rules still apply
    path.write_text(json.dumps({"toilet": {"kitchen": "yes"}}))
    with pytest.raises(ValueError, match="plausibility rules must be"):
        PriorValidator(text_encoder, rules_path=path)


def test_prior_passes_other_edge_types(prior: PriorValidator) -> None:
    _, vertices = pair_graph([("toilet", "kitchen"), ("sink", "hallway")])
    e = Edge(id=1, edge_type="region_region", start_node=0, end_node=2, relationship="connected")
    (d,) = prior.validate([e], vertices)
    assert d.keep and "geometry" in d.reason


# --- a chat-completions server -------------------------------------------------------------


class FakeLLM(ThreadingHTTPServer):
    """``POST /v1/chat/completions``; the ``model`` field picks the behaviour."""

    daemon_threads = True

    def __init__(self) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        self.requests: dict[str, int] = {}
        self.bodies: list[dict] = []
        self.lock = threading.Lock()
        self.release_slow = threading.Event()
        """Model "slow" holds its reply until this is set (or 60 s pass)."""
        self.slow_replied = 0

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/v1"

    def handle_error(self, request, client_address) -> None:  # a client that gave up
        pass


def _decide(payload: dict) -> list[dict]:
    nodes = {n["id"]: n for n in payload["nodes"]}
    out = []
    for e in payload["candidate_edges"]:
        a, b = nodes[e["start_node"]]["class"], nodes[e["end_node"]]["class"]
        refuse = (a, b) in IMPLAUSIBLE
        out.append(
            {
                "id": e["id"],
                "relationship": "false" if refuse else "belong",
                "position_relation": "a in the center of b",
                "caption": f"The {a} {'cannot be' if refuse else 'is'} in the {b}.",
            }
        )
    return out


class _Handler(BaseHTTPRequestHandler):
    server: FakeLLM

    def log_message(self, *args) -> None:
        pass

    def _reply(self, status: int, body: bytes) -> None:
        try:
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)
        except (BrokenPipeError, ConnectionResetError):
            pass

    def do_POST(self) -> None:
        if self.path != "/v1/chat/completions":
            self._reply(404, b'{"error": "not found"}')
            return
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        model = body["model"]
        with self.server.lock:
            self.server.requests[model] = self.server.requests.get(model, 0) + 1
            self.server.bodies.append(body)
        payload = json.loads(body["messages"][1]["content"])
        decisions = _decide(payload)
        if model == "slow":
            self.server.release_slow.wait(60)
            with self.server.lock:
                self.server.slow_replied += 1
        if model == "malformed":
            content = "Sure! Here are the edges you asked for: toilet -> kitchen is false."
        elif model == "wrong-keys":
            content = json.dumps([{"edge": d["id"], "rel": d["relationship"]} for d in decisions])
        elif model == "missing-edge":
            content = json.dumps(decisions[:-1])
        else:
            content = "```json\n" + json.dumps(decisions, indent=1) + "\n```"
        if model == "broken":
            self._reply(500, b'{"error": "internal"}')
            return
        if model == "unknown-model":
            self._reply(404, b'{"error": "model not found"}')
            return
        completion = {
            "id": "cmpl-1",
            "object": "chat.completion",
            "choices": [
                {
                    "index": 0,
                    "message": {"role": "assistant", "content": content},
                    "finish_reason": "stop",
                }
            ],
        }
        self._reply(200, json.dumps(completion).encode())


@pytest.fixture(scope="module")
def llm_server():
    with serving(FakeLLM()) as server:
        yield server


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def llm(server: FakeLLM | None, model: str, prior: PriorValidator, **kw) -> LLMValidator:
    base = server.base_url if server is not None else f"http://127.0.0.1:{free_port()}/v1"
    kw.setdefault("timeout", 2.0)
    kw.setdefault("backoff", 0.01)
    kw.setdefault("max_retries", 2)
    return LLMValidator(base, model, fallback=prior, **kw)


def test_good_reply(llm_server: FakeLLM, prior: PriorValidator) -> None:
    edges, vertices = pair_graph([("toilet", "kitchen"), ("sink", "kitchen")])
    with llm(llm_server, "good", prior, api_key="secret") as v:
        toilet, sink = v.validate(edges, vertices)
    assert not toilet.keep and toilet.source == "llm:good" and toilet.fallback is None
    assert "cannot be" in toilet.reason
    assert sink.keep and sink.relationship == "belong"
    assert sink.position_relation == "a in the center of b"
    assert sink.caption == "The sink is in the kitchen."
    body = llm_server.bodies[-1]
    assert body["messages"][0]["role"] == "system" and "JSON" in body["messages"][0]["content"]
    payload = json.loads(body["messages"][1]["content"])
    assert {n["class"] for n in payload["nodes"]} == {"toilet", "sink", "kitchen"}


def test_slow_reply_falls_back(llm_server: FakeLLM, prior: PriorValidator) -> None:
    edges, vertices = pair_graph([("toilet", "kitchen"), ("sink", "kitchen")])
    v = llm(llm_server, "slow", prior, timeout=0.3, max_retries=1)
    llm_server.release_slow.clear()
    try:
        # the server holds both replies until released: validate returns on its own timeouts
        toilet, sink = v.validate(edges, vertices)
        assert llm_server.slow_replied == 0  # it gave up before any reply came
    finally:
        llm_server.release_slow.set()
    assert llm_server.requests["slow"] == 2
    for d in (toilet, sink):
        assert d.source.startswith("prior (llm fallback: timeout after 0.3 s")
        assert d.fallback is not None and "timeout" in d.fallback
    assert not toilet.keep and sink.keep  # the prior decided
    assert v.failures and "timeout" in v.failures[0]


@pytest.mark.parametrize("model", ["malformed", "wrong-keys", "missing-edge", "broken"])
def test_bad_replies_retry_then_fall_back(
    llm_server: FakeLLM, prior: PriorValidator, model: str
) -> None:
    edges, vertices = pair_graph([("toilet", "kitchen"), ("sink", "kitchen")])
    v = llm(llm_server, model, prior, max_retries=2)
    decisions = v.validate(edges, vertices)
    assert llm_server.requests[model] == 3  # first attempt + 2 retries
    assert all(d.source.startswith("prior (llm fallback: ") for d in decisions)
    why = decisions[0].fallback
    expected = {
        "malformed": "not JSON",
        "wrong-keys": "wrong shape",
        "missing-edge": "covers edges",
        "broken": "HTTP 500",
    }[model]
    assert expected in why
    assert [d.keep for d in decisions] == [False, True]


def test_client_errors_are_not_retried(llm_server: FakeLLM, prior: PriorValidator) -> None:
    edges, vertices = pair_graph([("sink", "kitchen")])
    (d,) = llm(llm_server, "unknown-model", prior, max_retries=3).validate(edges, vertices)
    assert llm_server.requests["unknown-model"] == 1
    assert "HTTP 404" in d.source


def test_refused_connection_falls_back(prior: PriorValidator) -> None:
    edges, vertices = pair_graph([("toilet", "kitchen")])
    v = llm(None, "good", prior, max_retries=1)
    (d,) = v.validate(edges, vertices)
    assert not d.keep
    assert d.source.startswith("prior (llm fallback: cannot connect to http://127.0.0.1:")
    assert v.requests == 2


def test_batching(llm_server: FakeLLM, prior: PriorValidator) -> None:
    pairs = PLAUSIBLE[:6] + IMPLAUSIBLE[:1]
    edges, vertices = pair_graph(pairs)
    v = llm(llm_server, "good-batched", prior, batch_size=3)
    decisions = v.validate(edges, vertices)
    assert llm_server.requests["good-batched"] == math.ceil(len(edges) / 3)
    assert [d.keep for d in decisions] == [True] * 6 + [False]
    assert all(d.source == "llm:good-batched" for d in decisions)
    sizes = [
        len(json.loads(b["messages"][1]["content"])["candidate_edges"])
        for b in llm_server.bodies
        if b["model"] == "good-batched"
    ]
    assert sizes == [3, 3, 1]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("[]", "covers edges"),
        ("not json", "not JSON"),
        ('{"decisions": []}', "must be a JSON list"),
        (
            '[{"id": 1, "relationship": "belong", "position_relation": "", "caption": "", "x": 1}]',
            "wrong shape",
        ),
        ('[{"id": 1, "relationship": "", "position_relation": "", "caption": ""}]', "wrong shape"),
        (
            '[{"id": "one", "relationship": "belong", "position_relation": "", "caption": ""}]',
            "wrong shape",
        ),
    ],
)
def test_parse_llm_reply_is_strict(content: str, message: str) -> None:
    with pytest.raises(LLMError, match=message):
        parse_llm_reply(content, [1])


def test_parse_llm_reply_accepts_fences_and_an_edges_object() -> None:
    item = {"id": 1, "relationship": "belong", "position_relation": "a in b", "caption": "ok"}
    assert (
        parse_llm_reply("```json\n" + json.dumps([item]) + "\n```", [1])[0].relationship == "belong"
    )
    assert parse_llm_reply(json.dumps({"edges": [item]}), [1])[0].id == 1


def test_fallback_is_recorded_in_the_map(apartment, prior: PriorValidator) -> None:
    """A map built with an unreachable LLM still validates its edges, and says so."""
    v = llm(None, "good", prior, max_retries=0, batch_size=64)
    tm = apartment.oracle_map(v)
    checked = [e for e in tm.edges if e.edge_type in ("object_region", "object_object")]
    assert checked
    for e in checked:
        assert e.validation.source.startswith("prior (llm fallback: cannot connect")
        assert e.validation.fallback
    for e in tm.edges_of_type("region_entrance"):
        assert e.validation.source == "geometry"


def test_llm_decisions_shape_the_map(llm_server: FakeLLM, apartment, prior: PriorValidator) -> None:
    v = llm(llm_server, "good-map", prior, batch_size=64)
    tm = apartment.oracle_map(v)
    e = tm.edges_of_type("object_region")[0]
    assert e.validation.source == "llm:good-map"
    assert e.position_relation == "a in the center of b"
    assert e.caption.startswith("The ") and e.caption.endswith(".")
    n = len([x for x in tm.edges if x.edge_type in ("object_region", "object_object")])
    assert llm_server.requests["good-map"] >= 2 and n > 0


def test_edge_decision_defaults() -> None:
    d = EdgeDecision(True, "ok")
    assert d.source == "prior" and d.caption is None and d.fallback is None
