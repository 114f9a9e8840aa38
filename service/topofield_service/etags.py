"""``ETag`` / ``If-None-Match`` for the reads dashboards poll (RFC 9110 §8.8.3, §13.1.2).

A map's tag hashes what identifies its content: the bundle's ``created`` and ``updated``
timestamps, its revision, the sha256 of its map file (from the manifest), the map's
own revision and frame count, and the representation (format). So the tag changes whenever
the map does, and a scene deleted and built again never repeats an old tag (a new ``created``
and a new manifest file).
Other reads hash their response body (which carries those timestamps too).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from fastapi import Request, Response

from topofield.scene import Scene
from topofield.store import SceneBundle
from topofield.store.scene_bundle import map_identity

__all__ = [
    "NOT_MODIFIED",
    "body_tag",
    "bundle_tag",
    "cached_response",
    "map_tag",
    "matches",
    "not_modified",
]

NOT_MODIFIED: dict[int | str, dict[str, Any]] = {
    304: {"description": "Not modified: the request's ``If-None-Match`` holds the current ETag"}
}
"""The 304 entry of a route's ``responses``."""

CACHE_CONTROL = "no-cache"
"""Caches may keep the response but must ask again (with ``If-None-Match``) each time."""


def _tag(parts: object) -> str:
    key = json.dumps(parts, separators=(",", ":"), default=str).encode()
    return '"' + hashlib.sha256(key).hexdigest()[:32] + '"'


def bundle_tag(bundle: SceneBundle, map_meta: tuple[int, int] | None, representation: str) -> str:
    """The strong ETag of a bundle's map (``map_meta``: what identifies the map held in
    memory) in ``representation``. Besides the manifest's timestamps and revision it hashes
    :func:`~topofield.store.scene_bundle.map_identity` (the map file's sha256, the manifest
    file's inode and mtime): a scene deleted and built again within the same second still gets
    a new tag."""
    m = bundle.manifest
    digest, identity = map_identity(bundle)
    return _tag(
        [
            bundle.scene_id,
            m.get("created"),
            m.get("updated"),
            m.get("revision"),
            digest,
            identity,
            map_meta,
            representation,
        ]
    )


def map_tag(scene: Scene, representation: str) -> str:
    """The strong ETag of ``scene``'s map in ``representation`` (``topofield``, ``png``, ...)."""
    with scene.lock:
        bundle = scene.bundle
        tm = scene.topomap
        meta = (tm.meta.revision, tm.meta.frames_seen) if tm is not None else None
    return bundle_tag(bundle, meta, representation)


def body_tag(body: bytes) -> str:
    """A strong ETag of a response body."""
    return '"' + hashlib.sha256(body).hexdigest()[:32] + '"'


def matches(request: Request, tag: str) -> bool:
    """Whether the request's ``If-None-Match`` names ``tag`` (or is ``*``); weak comparison."""
    header = request.headers.get("if-none-match")
    if not header:
        return False
    if header.strip() == "*":
        return True
    bare = tag.removeprefix("W/")
    return any(t.strip().removeprefix("W/") == bare for t in header.split(","))


def not_modified(tag: str) -> Response:
    """The 304 answer (no body; the ETag and caching headers repeated)."""
    return Response(status_code=304, headers={"ETag": tag, "Cache-Control": CACHE_CONTROL})


def cached_response(
    request: Request, body: bytes, media_type: str, tag: str | None = None
) -> Response:
    """``body`` with its ETag (``tag``, else the body's hash), or 304 when the client has it."""
    tag = tag or body_tag(body)
    if matches(request, tag):
        return not_modified(tag)
    return Response(
        body, media_type=media_type, headers={"ETag": tag, "Cache-Control": CACHE_CONTROL}
    )
