"""rmw_zenoh's wire layout: key expressions, liveliness tokens, QoS strings, attachments.

Everything here follows ros2/rmw_zenoh ``docs/design.md`` (and, for details the document leaves
out, ``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp`` / ``attachment_helpers.cpp`` / ``qos.cpp``):

- topic / service keys: ``<domain_id>/<fully qualified name>/<type name>/<type hash>``, the
  name without its leading slash (design.md "Topic and Service name mapping to Zenoh key
  expressions");
- liveliness tokens (design.md "Graph Cache")::

    @ros2_lv/<domain_id>/<session_id>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<node_name>
    @ros2_lv/<domain_id>/<session_id>/<node_id>/<entity_id>/<MP|MS|SS|SC>/<enclave>/<namespace>/
        <node_name>/<qualified_name>/<type_name>/<type_hash>/<qos>

  each name mangled (``/`` -> ``%``; an empty enclave or namespace is ``%``);
- the attachment of a publication, a service request and its reply (design.md "Publishers",
  "Service Servers"): sequence number (int64 LE), source timestamp (ns since the UNIX epoch,
  int64 LE), the GID length (one byte, 16) and the 16-byte GID.
"""

from __future__ import annotations

import hashlib
import struct
import time
from dataclasses import dataclass
from typing import Literal

__all__ = [
    "ADMIN_SPACE",
    "Attachment",
    "EntityKind",
    "QoS",
    "entity_token",
    "gid_of",
    "mangle",
    "node_token",
    "topic_key",
]

ADMIN_SPACE = "@ros2_lv"
EntityKind = Literal["MP", "MS", "SS", "SC"]

# rmw QoS enums (rmw/types.h)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
DEFAULT_DEPTH = 42
"""rmw_zenoh's default history depth (qos.cpp); a default field is left empty in the token."""


@dataclass(frozen=True)
class QoS:
    """The QoS of an entity, as far as its liveliness token carries it."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = DEFAULT_DEPTH

    def keyexpr(self) -> str:
        """``qos_to_keyexpr`` of liveliness_utils.cpp: ``<rel>:<dur>:<hist>,<depth>:<deadline
        s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,<ns>``, a field equal to rmw_zenoh's
        default left empty (deadline, lifespan and liveliness are always the defaults here)."""

        def part(value: int, default: int) -> str:
            return "" if value == default else str(value)

        return (
            f"{part(self.reliability, RELIABLE)}:{part(self.durability, VOLATILE)}:"
            f"{part(self.history, KEEP_LAST)},{part(self.depth, DEFAULT_DEPTH)}:,:,:,,"
        )


LATCHED = QoS(durability=TRANSIENT_LOCAL, depth=1)
"""What Nav2's map server publishes ``map`` with (reliable, transient local, keep last 1)."""
SENSOR = QoS(depth=10)
"""A subscription's usual queue (reliable, volatile, depth 10)."""


def mangle(name: str) -> str:
    """``/`` -> ``%`` (an empty name: ``%``)."""
    return name.replace("/", "%") if name else "%"


def topic_key(domain_id: int, fq_name: str, dds_type: str, type_hash: str) -> str:
    """``<domain_id>/<fully qualified name>/<type name>/<type hash>``."""
    return f"{domain_id}/{fq_name.strip('/')}/{dds_type}/{type_hash}"


def node_token(
    domain_id: int, zid: str, node_id: int, namespace: str, node_name: str, enclave: str = ""
) -> str:
    """The ``NN`` liveliness token of a node."""
    return "/".join(
        [
            ADMIN_SPACE,
            str(domain_id),
            zid,
            str(node_id),
            str(node_id),
            "NN",
            mangle(enclave),
            mangle(namespace),
            node_name,
        ]
    )


def entity_token(
    domain_id: int,
    zid: str,
    node_id: int,
    entity_id: int,
    kind: EntityKind,
    namespace: str,
    node_name: str,
    fq_name: str,
    dds_type: str,
    type_hash: str,
    qos: QoS,
    enclave: str = "",
) -> str:
    """The liveliness token of a publisher (``MP``), subscription (``MS``), service server
    (``SS``) or client (``SC``) of a node."""
    return "/".join(
        [
            ADMIN_SPACE,
            str(domain_id),
            zid,
            str(node_id),
            str(entity_id),
            kind,
            mangle(enclave),
            mangle(namespace),
            node_name,
            mangle(fq_name),
            dds_type,
            type_hash,
            qos.keyexpr(),
        ]
    )


def gid_of(token: str) -> bytes:
    """A 16-byte GID for an entity, derived from its liveliness token as rmw_zenoh does (it
    takes XXH3-128 of the token; any stable 16 bytes serve: GIDs are only compared)."""
    return hashlib.blake2b(token.encode(), digest_size=16).digest()


_ATTACHMENT = struct.Struct("<qqB16s")


@dataclass(frozen=True)
class Attachment:
    """The rmw_zenoh attachment of a sample, a request or a reply."""

    sequence_number: int
    source_timestamp: int
    """Nanoseconds since the UNIX epoch."""
    gid: bytes

    def to_bytes(self) -> bytes:
        return _ATTACHMENT.pack(self.sequence_number, self.source_timestamp, 16, self.gid)

    @classmethod
    def now(cls, sequence_number: int, gid: bytes) -> Attachment:
        return cls(sequence_number, time.time_ns(), gid)

    @classmethod
    def parse(cls, data: bytes) -> Attachment:
        """Raises ValueError on anything but the 33-byte layout with a 16-byte GID."""
        if len(data) != _ATTACHMENT.size:
            raise ValueError(
                f"an rmw_zenoh attachment is {_ATTACHMENT.size} bytes, got {len(data)}"
            )
        seq, stamp, n, gid = _ATTACHMENT.unpack(data)
        if n != 16:
            raise ValueError(f"an rmw_zenoh attachment's GID is 16 bytes, got length {n}")
        return cls(seq, stamp, gid)
