"""A real HTTP server on a loopback port, served from a thread for the length of a test module;
and reading a raw HTTP/1.1 response off a socket (tests that send bytes a client would not)."""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from http.server import ThreadingHTTPServer
from typing import TypeVar

S = TypeVar("S", bound=ThreadingHTTPServer)


@contextmanager
def serving(server: S) -> Iterator[S]:
    """Serve ``server`` from a daemon thread; shut it down and close it afterwards."""
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)


def read_response(sock: socket.socket, timeout_ends: bool = False) -> bytes:
    """An HTTP/1.1 response read off ``sock``: until its head and ``Content-Length`` bytes of
    body (without one: a JSON body up to its closing brace) are in, or the peer closes. The
    socket's timeout raises ``TimeoutError``, or with ``timeout_ends`` ends the read (what came
    so far is returned)."""
    data = b""
    try:
        while not _complete(data):
            chunk = sock.recv(65536)
            if not chunk:
                break
            data += chunk
    except TimeoutError:
        if not timeout_ends:
            raise
    return data


def _complete(data: bytes) -> bool:
    head, sep, body = data.partition(b"\r\n\r\n")
    if not sep:
        return False
    for line in head.split(b"\r\n")[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            return len(body) >= int(value)
    return body.rstrip().endswith(b"}")
