"""Room names beyond the objects: the one-kitchen assignment, the LLM step through a real local
chat-completions server (answers, refusals, fallbacks) and the CLIP step on a tiny random CLIP
loaded like a real checkpoint."""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest

from tests.local_http import serving
from topofield.rooms import LayoutConfig, NamingConfig, propose_regions
from topofield.rooms.naming import _assign, parse_room_names
from topofield.scan import open_scan
from topofield.topomap.validators import LLMError, LLMValidator

TYPES = ("kitchen", "bedroom", "hallway", "bathroom")


def test_a_second_kitchen_pays_the_penalty() -> None:
    # both rooms look most like a kitchen; the second one's next best is the hallway
    post = np.array([[0.9, 0.02, 0.05, 0.03], [0.5, 0.05, 0.3, 0.15]])
    cfg = NamingConfig(room_types=TYPES, unique_types=("kitchen",))
    assert _assign(post, TYPES, cfg).tolist() == [0, 2]
    # without the penalty both are kitchens; bedrooms may repeat at no cost
    free = NamingConfig(room_types=TYPES, duplicate_penalty=0.0)
    assert _assign(post, TYPES, free).tolist() == [0, 0]
    beds = np.array([[0.05, 0.9, 0.03, 0.02], [0.1, 0.6, 0.2, 0.1]])
    assert _assign(beds, TYPES, cfg).tolist() == [1, 1]
    # overwhelming evidence still repeats a unique type (two kitchens at 0.99 each)
    two = np.array([[0.99, 0.004, 0.003, 0.003], [0.99, 0.004, 0.003, 0.003]])
    assert _assign(two, TYPES, cfg).tolist() == [0, 0]
    with pytest.raises(ValueError, match="duplicate_penalty"):
        NamingConfig(duplicate_penalty=-1.0)
    with pytest.raises(ValueError, match="unknown naming methods"):
        NamingConfig(methods=("objects", "telepathy"))


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("I think room 0 is a kitchen.", "wrong shape"),
        ('{"rooms": [{"id": 0, "name": "kitchen", "confidence": 0.9}]}', "expected"),
        (
            '{"rooms": [{"id": 0, "name": "spaceship", "confidence": 0.9},'
            ' {"id": 1, "name": "kitchen", "confidence": 0.9}]}',
            "not in the room-type vocabulary",
        ),
        (
            '{"rooms": [{"id": 0, "name": "kitchen", "confidence": 1.5},'
            ' {"id": 1, "name": "kitchen", "confidence": 0.9}]}',
            "wrong shape",
        ),
    ],
)
def test_room_name_replies_are_parsed_strictly(content: str, message: str) -> None:
    with pytest.raises(LLMError, match=message):
        parse_room_names(content, [0, 1], TYPES)


def test_room_name_replies_accept_a_fence_and_any_case() -> None:
    content = (
        '```json\n{"rooms": [{"id": 1, "name": "Hallway ", "confidence": 0.8},'
        ' {"id": 0, "name": "KITCHEN", "confidence": 0.6, "reason": "a stove"}]}\n```'
    )
    rooms = {r.id: r for r in parse_room_names(content, [0, 1], TYPES)}
    assert rooms[0].name == "kitchen" and rooms[1].name == "hallway"
    assert rooms[0].reason == "a stove"


# --- a chat-completions server that names rooms ------------------------------------------------


class RoomLLM(ThreadingHTTPServer):
    """``POST /v1/chat/completions``: names every room "office" (confidence 0.99) except rooms
    with a toilet (bathroom); the ``model`` field picks a failure instead."""

    daemon_threads = True

    def __init__(self) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        self.payloads: list[dict] = []
        self.lock = threading.Lock()

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/v1"


class _Handler(BaseHTTPRequestHandler):
    server: RoomLLM

    def log_message(self, *args) -> None:
        pass

    def do_POST(self) -> None:
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        payload = json.loads(body["messages"][1]["content"])
        with self.server.lock:
            self.server.payloads.append({"system": body["messages"][0]["content"], **payload})
        if body["model"] == "broken":
            out, status = b'{"error": "internal"}', 500
        else:
            rooms = [
                {
                    "id": r["id"],
                    "name": "bathroom" if "toilet" in r["objects"] else "office",
                    "confidence": 0.99,
                    "reason": f"{len(r['objects'])} objects",
                }
                for r in payload["rooms"]
            ]
            if body["model"] == "off-vocabulary":
                rooms[0]["name"] = "ballroom"
            content = json.dumps({"rooms": rooms})
            out = json.dumps({"choices": [{"message": {"content": content}}]}).encode()
            status = 200
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(out)))
        self.end_headers()
        self.wfile.write(out)


@pytest.fixture(scope="module")
def room_llm():
    with serving(RoomLLM()) as server:
        yield server


@pytest.fixture(scope="module")
def scan_and_encoders(small_scan_dir: Path):
    from topofield.perception import get_detector, get_text_encoder

    return (
        open_scan(small_scan_dir),
        get_text_encoder("sbert"),
        get_detector("annotations", min_score=0.6),
    )


def _propose(scan_and_encoders, llm=None, **naming):
    scan, text, detector = scan_and_encoders
    cfg = LayoutConfig(source="auto", naming=NamingConfig(**naming))
    return propose_regions(scan, cfg, text=text, detector=detector, llm=llm)


def test_the_llm_names_rooms(room_llm: RoomLLM, scan_and_encoders) -> None:
    plain = _propose(scan_and_encoders)
    with LLMValidator(room_llm.base_url, "good", max_retries=0) as llm:
        named = _propose(scan_and_encoders, llm, methods=("llm",))
        assert llm.requests == 1
        both = _propose(scan_and_encoders, llm)
    # what the LLM was told: every room with its area, doors, neighbours, objects; the
    # vocabulary in the system prompt
    sent = room_llm.payloads[-2]
    assert [r["id"] for r in sent["rooms"]] == [r.id for r in named.layout]
    assert all(r["area_m2"] > 1 and r["doors"] >= 1 for r in sent["rooms"])
    assert all(set(r["neighbours"]) <= {q.id for q in named.layout} for r in sent["rooms"])
    assert all(t in sent["system"] for t in TYPES)
    assert [r["objects"] for r in sent["rooms"]] == [n.objects for n in plain.names]
    # with the LLM alone its answers are the names (office repeats at no cost)
    for region, room in zip(named.layout, named.names, strict=True):
        assert room.method == "llm"
        assert region.label == ("bathroom" if "toilet" in room.objects else "office")
        assert room.confidence > 0.9
        assert room.llm_reason == f"{len(room.objects)} objects"
    assert any(r.label != p.label for r, p in zip(named.names, plain.names, strict=True))
    # with the objects too, the evidence adds: a room the objects name with certainty (a
    # toilet only in a bathroom, a stove only in a kitchen) keeps its name
    assert all(r.method == "objects+llm" for r in both.names)
    for room, before in zip(both.names, plain.names, strict=True):
        if before.confidence > 0.999 and before.label != "office":
            assert room.label == before.label


@pytest.mark.parametrize(
    ("model", "why"), [("broken", "HTTP 500"), ("off-vocabulary", "not in the room-type")]
)
def test_an_llm_that_fails_leaves_the_other_evidence(
    room_llm: RoomLLM, scan_and_encoders, model: str, why: str
) -> None:
    plain = _propose(scan_and_encoders)
    with LLMValidator(room_llm.base_url, model, max_retries=1, backoff=0.0) as llm:
        named = _propose(scan_and_encoders, llm)
        assert llm.requests == 2  # one retry, then the fallback
    for room, before in zip(named.names, plain.names, strict=True):
        assert (room.label, room.method) == (before.label, before.method)
        assert room.llm_reason is not None and room.llm_reason.startswith("llm fallback")
        assert why in room.llm_reason


def test_clip_names_rooms_from_their_views(scan_and_encoders, tmp_path: Path) -> None:
    from topofield.perception import get_image_encoder, save_random_clip

    clip = get_image_encoder("clip", model=save_random_clip(tmp_path / "clip", size="tiny", seed=0))
    scan, text, _ = scan_and_encoders
    cfg = LayoutConfig(
        source="auto", naming=NamingConfig(methods=("clip",), views_per_room=2, frame_step=4)
    )
    proposal = propose_regions(scan, cfg, text=text, image=clip)
    # random weights name nothing well, but every room with a view is named from CLIP's text
    # tower against "a photo of a <type>", as the method promises
    viewed = scan.regions.region_of(scan.camera_centers[::4, :2])
    rooms = {r.id for r in proposal.layout}
    assert rooms
    for region, room in zip(proposal.layout, proposal.names, strict=True):
        inside = proposal.layout.region_of(scan.camera_centers[::4, :2]) == region.id
        if inside.any():
            assert room.method == "clip" and region.label in NamingConfig().room_types
            assert 0.0 < room.confidence <= 1.0 and sum(room.scores.values()) <= 1.0 + 1e-6
        else:
            assert room.method == "none"
    assert len(viewed)
