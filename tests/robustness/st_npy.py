"""The ``.npy`` bodies of the contract's fuzz runs (``POST .../regions/npy`` takes
``application/x-npy``, which schemathesis has no serializer for; importing this module
registers one, for the Python fuzz tests and, through ``st_hooks``, the CLI run).

The document says ``{type: string, format: binary}``, so schemathesis generates bytes (or
strings, taken as their UTF-8 bytes): half of them go as they are (numpy's format refused: a
422 naming what is wrong), half as an (N, 3) float64 array of points made from them, metres
in [-5, 5] (answered by the field).
Anything else (negative cases) goes as its JSON text, which is no ``.npy`` either.
"""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np
import schemathesis
from schemathesis.transport.serialization import Binary, serialize_binary

NPY = "application/x-npy"


def npy_body(value: Any) -> bytes:
    """The request body for a generated ``value`` (see the module docstring)."""
    if isinstance(value, str) and not isinstance(value, Binary):
        value = value.encode(errors="ignore")  # a string schema's value, as bytes
    if not isinstance(value, bytes | Binary):
        return json.dumps(value, default=str).encode()
    value = serialize_binary(value)
    if len(value) % 2 == 0:
        return value
    raw = np.frombuffer(value + bytes(-len(value) % 3), dtype=np.uint8)
    points = raw.reshape(-1, 3).astype(np.float64) / 25.5 - 5.0
    buf = io.BytesIO()
    np.save(buf, points, allow_pickle=False)
    return buf.getvalue()


@schemathesis.serializer(NPY)
def _serialize_npy(ctx: Any, value: Any) -> bytes:
    return npy_body(value)
