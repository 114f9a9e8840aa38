"""ROS 2 message and service types without a ROS install: the ``rosbags`` typestore (Jazzy
definitions) for CDR, REP-2011 type hashes (``RIHS01_<sha256>``) and the DDS type names that
rmw_zenoh puts in its key expressions.

The typestore holds messages only; the services used here (``nav_msgs/srv/GetMap``,
``nav_msgs/srv/GetPlan`` and our ``topofield_msgs/srv/PlanToText``) are added the way rosidl
describes a service: ``<srv>_Request``, ``<srv>_Response``, ``<srv>_Event`` (``info``,
``request[<=1]``, ``response[<=1]``) and the service itself as a struct of
``request_message``, ``response_message``, ``event_message``.

The hash is computed here rather than with ``Typestore.hash_rihs01``: rosidl maps a ``.msg``
``char`` to ``uint8`` before describing a type, and ``service_msgs/ServiceEventInfo`` (in every
service's description) has ``char[16] client_gid``; ``hash_rihs01`` would hash it as ``char``.
With the mapping the hash of ``example_interfaces/srv/AddTwoInts`` is the one rmw_zenoh's
``docs/design.md`` shows (tested).
"""

from __future__ import annotations

import hashlib
import json
import threading
from functools import cache
from typing import Any, cast

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype
from rosbags.typesys.store import Typestore

__all__ = [
    "SERVICES",
    "dds_type_name",
    "deserialize",
    "make",
    "register_service",
    "serialize",
    "type_hash",
    "typestore",
]

# REP-2011 / type_description_interfaces FieldType ids
_TYPE_ID = {
    "int8": 2,
    "uint8": 3,
    "int16": 4,
    "uint16": 5,
    "int32": 6,
    "uint32": 7,
    "int64": 8,
    "uint64": 9,
    "float32": 10,
    "float64": 11,
    "float128": 12,
    "char": 3,  # rosidl: a .msg char is an IDL uint8
    "bool": 15,
    "byte": 16,
    "string": 17,
}
_NESTED, _BOUNDED_STRING = 1, 21
_ARRAY, _BOUNDED_SEQUENCE, _UNBOUNDED_SEQUENCE = 48, 96, 144

PLAN_TO_TEXT = "topofield_msgs/srv/PlanToText"
SERVICES: dict[str, tuple[str, str]] = {
    "nav_msgs/srv/GetMap": ("", "nav_msgs/OccupancyGrid map"),
    "nav_msgs/srv/GetPlan": (
        "geometry_msgs/PoseStamped start\ngeometry_msgs/PoseStamped goal\nfloat32 tolerance",
        "nav_msgs/Path plan",
    ),
    PLAN_TO_TEXT: (
        # a text goal ("sink in the kitchen") is not expressible in GetPlan
        "geometry_msgs/PoseStamped start\nstring goal",
        "nav_msgs/Path plan\nstring result",
    ),
}
"""Service type -> (request, response) definitions in ``.srv`` syntax (``nav_msgs`` ones as
in ros2/common_interfaces; ``PlanToText``'s ``result``: the PlanResult JSON, or
``{"error": problem}``)."""

_LOCK = threading.Lock()


def _msg(text: str, name: str) -> Any:
    pkg, _, base = name.split("/")
    ((_, fields),) = get_types_from_msg(text, f"{pkg}/msg/{base}").items()
    return fields


def _service_types(srv: str, request: str, response: str) -> dict[str, Any]:
    r, s, e = f"{srv}_Request", f"{srv}_Response", f"{srv}_Event"
    return {
        r: _msg(request, r),
        s: _msg(response, s),
        e: (
            [],
            [
                ("info", (Nodetype.NAME, "service_msgs/msg/ServiceEventInfo")),
                ("request", (Nodetype.SEQUENCE, ((Nodetype.NAME, r), 1))),
                ("response", (Nodetype.SEQUENCE, ((Nodetype.NAME, s), 1))),
            ],
        ),
        srv: (
            [],
            [
                ("request_message", (Nodetype.NAME, r)),
                ("response_message", (Nodetype.NAME, s)),
                ("event_message", (Nodetype.NAME, e)),
            ],
        ),
    }


@cache
def typestore() -> Typestore:
    """The Jazzy typestore with :data:`SERVICES` registered (built once)."""
    with _LOCK:
        ts = get_typestore(Stores.ROS2_JAZZY)
        types: dict[str, Any] = {}
        for srv, (req, resp) in SERVICES.items():
            types.update(_service_types(srv, req, resp))
        ts.register(types)
        return ts


def register_service(srv: str, request: str, response: str) -> None:
    """Add a service type (``pkg/srv/Name``, request and response in ``.msg`` syntax)."""
    ts = typestore()
    with _LOCK:
        ts.register(_service_types(srv, request, response))


def dds_type_name(ros_type: str) -> str:
    """``nav_msgs/msg/OccupancyGrid`` -> ``nav_msgs::msg::dds_::OccupancyGrid_`` (the name
    rmw_zenoh's keys and liveliness tokens carry, design.md "Topic and Service name mapping")."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@cache
def type_hash(ros_type: str) -> str:
    """REP-2011 ``RIHS01_`` hash of a message or service type: sha256 of the JSON of its type
    description (the type's fields, then every referenced type sorted by name)."""
    defs = typestore().fielddefs
    structs: dict[str, dict[str, Any]] = {}

    def field(name: str, desc: Any) -> dict[str, Any]:
        offset = capacity = string_capacity = 0
        nested = ""
        if desc[0] == Nodetype.ARRAY:
            offset, capacity = _ARRAY, desc[1][1]
            kind, rest = desc[1][0]
        elif desc[0] == Nodetype.SEQUENCE:
            bound = desc[1][1]
            offset, capacity = (_BOUNDED_SEQUENCE, bound) if bound else (_UNBOUNDED_SEQUENCE, 0)
            kind, rest = desc[1][0]
        else:
            kind, rest = desc
        if kind == Nodetype.NAME:
            type_id, nested = offset + _NESTED, rest
            struct(nested)
        elif rest[0] == "string" and rest[1]:
            type_id, string_capacity = offset + _BOUNDED_STRING, rest[1]
        else:
            type_id = offset + _TYPE_ID[rest[0]]
        return {
            "name": name,
            "type": {
                "type_id": type_id,
                "capacity": capacity,
                "string_capacity": string_capacity,
                "nested_type_name": nested,
            },
        }

    def struct(name: str) -> dict[str, Any]:
        if name not in structs:
            fields = defs[name][1] or [
                ("structure_needs_at_least_one_member", (Nodetype.BASE, ("uint8", 0)))
            ]
            structs[name] = {"type_name": name, "fields": []}
            structs[name]["fields"] = [field(n, d) for n, d in fields]
        return structs[name]

    doc = {
        "type_description": struct(ros_type),
        "referenced_type_descriptions": [v for k, v in sorted(structs.items()) if k != ros_type],
    }
    return "RIHS01_" + hashlib.sha256(json.dumps(doc).encode()).hexdigest()


def serialize(msg: Any, ros_type: str) -> bytes:
    """A message as CDR (little endian, with its 4-byte encapsulation header)."""
    return bytes(typestore().serialize_cdr(msg, ros_type))


def deserialize(data: bytes, ros_type: str) -> Any:
    """CDR bytes -> the typestore's message object (raises on truncated or malformed data)."""
    return typestore().deserialize_cdr(data, ros_type)


_NUMPY = {
    "int8": "int8",
    "uint8": "uint8",
    "char": "uint8",
    "byte": "uint8",
    "int16": "int16",
    "uint16": "uint16",
    "int32": "int32",
    "uint32": "uint32",
    "int64": "int64",
    "uint64": "uint64",
    "float32": "float32",
    "float64": "float64",
    "bool": "bool",
}


def make(ros_type: str, **fields: Any) -> Any:
    """A message of ``ros_type``: the given fields, every other one at its zero value (nested
    messages built the same way, primitive arrays as numpy arrays)."""
    import numpy as np

    ts = typestore()
    values: dict[str, Any] = {}
    for name, desc in ts.fielddefs[ros_type][1]:
        if name in fields:
            values[name] = fields.pop(name)
            continue
        if desc[0] == Nodetype.NAME:
            values[name] = make(desc[1])
        elif desc[0] == Nodetype.BASE:
            base = desc[1][0]
            values[name] = "" if base == "string" else (False if base == "bool" else 0)
            if base.startswith("float"):
                values[name] = 0.0
        else:
            (kind, rest), count = desc[1]
            size = count if desc[0] == Nodetype.ARRAY else 0
            if kind == Nodetype.BASE and rest[0] in _NUMPY:
                values[name] = np.zeros(size, dtype=_NUMPY[rest[0]])
            elif kind == Nodetype.BASE:
                values[name] = [""] * size
            else:
                values[name] = [make(cast(str, rest)) for _ in range(size)]  # a type name
    if fields:
        raise TypeError(f"{ros_type} has no fields {sorted(fields)}")
    return ts.types[ros_type](**values)
