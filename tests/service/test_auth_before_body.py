"""The token is checked before the body is read (issue 24, item 7): over a real uvicorn server,
a request without the token gets the RFC 6750 401 at once, whatever its body: one that is
announced as 50 MB but never sent, or ``{not json``."""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator

import httpx
import pytest

from tests.local_http import read_response
from tests.service.live import serving_store

TOKEN = "before-body-token-5c1d8e"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A service with a token over an empty store; its base URL."""
    root = tmp_path_factory.mktemp("auth-before-body")
    with serving_store(root, TOKEN, scan_root=root) as base:
        yield base


def raw_request(base: str, head: str, body: bytes, timeout: float = 10.0) -> tuple[int, str]:
    """Send ``head`` and ``body`` (maybe shorter than its Content-Length) on a socket and read
    the response until the server closes or ``timeout``; (status, whole response text)."""
    port = int(base.rsplit(":", 1)[1])
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(head.replace("\n", "\r\n").encode() + b"\r\n" + body)
        # a timeout: nothing (more) came, the server waits for the body it was promised
        data = read_response(s, timeout_ends=True)
    if not data:
        return 0, ""
    text = data.decode("latin-1")
    return int(text.split(" ", 2)[1]), text


def refused_unread(server: str, start: str, sent: bytes, headers: str = "") -> str:
    """``start`` ("METHOD PATH") announcing a 50 MB JSON body (under max_body_bytes, so only
    the token can refuse it) of which only ``sent`` comes: asserts the answer is a 401 (a
    server that reads the body before the token check waits for the rest and never answers)
    and returns its text."""
    head = f"{start} HTTP/1.1\nHost: x\nContent-Type: application/json\n{headers}"
    status, text = raw_request(server, head + f"Content-Length: {50_000_000}\n", sent)
    assert status == 401, text or "no answer: the server waited for the body"
    return text


def test_big_body_without_token_is_refused_unread(server: str) -> None:
    text = refused_unread(server, "POST /v1/scenes", b'{"scene_id": "a"')
    assert "www-authenticate: bearer" in text.lower()
    assert "application/problem+json" in text
    doc = json.loads(text.split("\r\n\r\n", 1)[1])
    assert doc["status"] == 401 and doc["instance"] == "/v1/scenes"


def test_big_body_with_a_wrong_token_is_refused_unread(server: str) -> None:
    wrong = "Authorization: Bearer not-the-token-at-all\n"
    text = refused_unread(server, "PUT /v1/scenes/small/regions.json", b"[", wrong)
    assert 'error="invalid_token"' in text


@pytest.mark.parametrize(
    ("method", "path"),
    [("POST", "/v1/scenes"), ("PUT", "/v1/scenes/small/regions.json"), ("POST", "/v1/scans")],
)
def test_unparsable_body_without_token_is_401_not_422(server: str, method: str, path: str) -> None:
    with httpx.Client(base_url=server, timeout=30) as c:
        r = c.request(
            method, path, content=b"{not json", headers={"Content-Type": "application/json"}
        )
        assert r.status_code == 401, r.text
        assert r.headers["www-authenticate"] == "Bearer"
        assert r.headers["content-type"] == "application/problem+json"
        # with the token the same body is the client's mistake: 422, the token let it through
        r = c.request(
            method,
            path,
            content=b"{not json",
            headers={"Content-Type": "application/json", "Authorization": f"Bearer {TOKEN}"},
        )
        assert r.status_code not in (401, 403), r.text


def test_reads_stay_open_and_the_schema_still_says_bearer(server: str) -> None:
    with httpx.Client(base_url=server, timeout=30) as c:
        assert c.get("/v1/scenes").status_code == 200  # reads need no token by default
        assert c.delete("/v1/scenes/nope").status_code == 401
        assert (
            c.delete("/v1/scenes/nope", headers={"Authorization": f"bearer {TOKEN}"}).status_code
            == 404
        )
        spec = c.get("/openapi.json").json()
    post = spec["paths"]["/v1/scenes"]["post"]
    assert post.get("security"), "the write routes' bearer auth left the schema"
    assert not spec["paths"]["/v1/scenes"]["get"].get("security")


def test_store_untouched(server: str) -> None:
    """Nothing of the refused requests was created."""
    with httpx.Client(base_url=server, timeout=30) as c:
        assert c.get("/v1/scenes").json()["scenes"] == []
