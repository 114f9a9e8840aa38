"""The wire's building blocks: model bases, JSON number / point / id types, patterns, the error
document, and the writing of request bodies.

Every model of the wire contract (:mod:`topofield_client.models`, :mod:`topofield_client.topomap`)
is built from these. Nothing here imports torch, numpy or the core library. Numbers must be
finite: NaN and infinities are refused (Python's ``json`` reads ``NaN`` tokens, so the models
reject them explicitly).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Annotated, Any, Protocol

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, Strict, StrictStr

try:  # the fast JSON writer of request bodies, when installed (the `fast` extra)
    import orjson as _orjson
except ImportError:  # pragma: no cover - depends on the install
    _orjson = None  # type: ignore[assignment, unused-ignore]

__all__ = [
    "BASE64_PATTERN",
    "MAX_COORD",
    "SCENE_ID_PATTERN",
    "WORDS_PATTERN",
    "Base64",
    "Coord",
    "OutModel",
    "PlaceText",
    "Point",
    "Point2or3",
    "Problem",
    "SceneId",
    "StrictInt",
    "StrictNumber",
    "VertexIdIn",
    "WireError",
    "WireModel",
    "dumps_json",
    "json_integer",
    "point_lists",
    "points_payload",
    "require_one_of",
]

SCENE_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
"""Scene ids: 1-64 letters, digits, ``_``, ``-`` or ``.``, starting with a letter or digit."""


def json_integer(value: Any) -> Any:
    """JSON Schema's ``integer`` is any number with a zero fractional part (2020-12 §6.1.1):
    ``8.0`` is one, so it is taken as ``8``; ``8.5``, ``"8"`` and ``true`` stay refused."""
    if isinstance(value, float) and value.is_integer() and abs(value) < 2**63:
        return int(value)
    return value


StrictInt = Annotated[int, BeforeValidator(json_integer), Strict()]
"""An integer on the wire: a JSON integer (or an integral float, as JSON Schema counts it);
never a string or a boolean."""


SceneId = Annotated[str, Field(pattern=SCENE_ID_PATTERN, examples=["apartment"])]
MAX_COORD = 1e6
"""Largest coordinate magnitude accepted, metres (beyond it float32 loses the metre)."""
Coord = Annotated[float, Strict(), Field(ge=-MAX_COORD, le=MAX_COORD)]
"""A coordinate, metres: a JSON number (strict: ``true`` or ``"1"`` are refused, not coerced)."""
StrictNumber = Annotated[float, Strict()]
"""A JSON number (an integer is fine; booleans and numeric strings are refused)."""
Point = Annotated[list[Coord], Field(min_length=3, max_length=3, examples=[[1.0, 2.0, 1.0]])]
"""A 3D point (x, y, z), metres, world frame."""
Point2or3 = Annotated[list[Coord], Field(min_length=2, max_length=3)]


class WireModel(BaseModel):
    """Base of request models: finite numbers only, unknown fields refused."""

    model_config = ConfigDict(
        allow_inf_nan=False, extra="forbid", validate_by_name=True, serialize_by_alias=True
    )


class OutModel(BaseModel):
    """Base of response models: unknown fields are ignored (newer servers may add some)."""

    model_config = ConfigDict(
        allow_inf_nan=False, extra="ignore", validate_by_name=True, serialize_by_alias=True
    )


def require_one_of(model: BaseModel, *names: str) -> None:
    """Raise ``ValueError`` unless exactly one of the fields ``names`` of ``model`` is set (not
    None): "give exactly one of a, b and c".

    The models state it in their descriptions, not as a JSON Schema ``oneOf`` beside their
    properties: code generators (openapi-python-client 0.29) then keep only the branch fields."""
    if sum(getattr(model, n) is not None for n in names) != 1:
        raise ValueError(f"give exactly one of {', '.join(names[:-1])} and {names[-1]}")


# --- errors ---------------------------------------------------------------------------------
class Problem(BaseModel):
    """An error (RFC 9457 ``application/problem+json``)."""

    model_config = ConfigDict(extra="allow")

    type: str = "about:blank"
    """A URI naming the kind of problem (``urn:topofield:problem:<slug>``)."""
    title: str
    """Short summary of the kind of problem."""
    status: int
    """The HTTP status code."""
    detail: str = ""
    """What went wrong in this case, in words."""
    instance: str | None = None
    """The request path (HTTP) or key expression (zenoh) it happened on."""
    reason: str | None = None
    """A machine-readable cause where one exists (planning: ``unreachable``,
    ``unknown_target``, ``unknown_start``, ``start_not_free``, ``goal_not_free``)."""
    errors: list[dict[str, Any]] | None = None
    """Validation errors: where (``loc``), what (``msg``) and the error ``type``."""


class WireError(BaseModel):
    """The error object zenoh error replies carried before 0.2 (``{"error": {...}}``); they now
    carry the :class:`Problem` itself, as HTTP does (the clients read both)."""

    error: Problem


BASE64_PATTERN = r"^(?:[A-Za-z0-9+/]{4})*(?:[A-Za-z0-9+/]{2}==|[A-Za-z0-9+/]{3}=|[A-Za-z0-9+/]{4})$"
"""Standard base64 (RFC 4648 §4, padded, no line breaks), at least one quantum: what the
service decodes (``base64.b64decode(validate=True)``)."""
Base64 = Annotated[
    str,
    Field(min_length=4, pattern=BASE64_PATTERN, json_schema_extra={"contentEncoding": "base64"}),
]
VertexIdIn = Annotated[int, Strict(), Field(ge=0, le=2**31 - 1), BeforeValidator(json_integer)]
"""A vertex id in a request (ids are >= 0)."""
WORDS_PATTERN = r"[^\s\x1c-\x1f]"
"""Some character that is not blank: Python's ``str.split`` also splits at the information
separators U+001C-U+001F, which are not Unicode White_Space (the regex class s)."""
PlaceText = Annotated[StrictStr, Field(min_length=1, max_length=1000, pattern=WORDS_PATTERN)]
"""A place named in words ("sink in the kitchen"): not blank, at most 1000 characters."""


def dumps_json(doc: Any) -> bytes:
    """A request body as JSON bytes. A numpy array in ``doc`` (from :func:`points_payload`)
    is written by orjson straight from its memory (100k points in ~10 ms, against ~280 ms for
    lists through the standard library); anything else by the standard library, which writes
    a NaN as ``NaN`` so that the server's refusal names it (orjson would write ``null``)."""
    if _orjson is not None and any(hasattr(v, "ndim") for v in doc.values()):
        try:
            return _orjson.dumps(doc, option=_orjson.OPT_SERIALIZE_NUMPY)
        except TypeError:
            pass  # an array orjson does not write (non-native byte order, ...): lists below
    return json.dumps(doc, default=_tolist).encode()


def _tolist(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


class SupportsToList(Protocol):
    """A numpy array, or anything else with ``tolist()``: the clients take arrays without
    depending on numpy."""

    def tolist(self) -> Any: ...


Points = Sequence[Sequence[float]] | Sequence[SupportsToList] | SupportsToList
"""(N, 3) points in metres: nested sequences, a sequence of arrays, or an (N, 3) array."""
Position = Sequence[float] | SupportsToList
"""One (x, y, z) position in metres: a sequence or an array."""


def points_payload(points: Any) -> Any:
    """Points for a request body: a finite numeric numpy array as an (N, 3) C-contiguous array
    (for :func:`dumps_json`), anything else as :func:`point_lists`."""
    dtype = getattr(points, "dtype", None)
    ndim = getattr(points, "ndim", None)
    if _orjson is not None and dtype is not None and dtype.kind in "fiu" and ndim in (1, 2):
        arr = points.reshape(1, -1) if ndim == 1 else points
        if arr.dtype.kind == "f" and arr.dtype.itemsize not in (4, 8):
            arr = arr.astype("float64")
        # only finite arrays (NaN != NaN; inf - inf is NaN): others go as lists, see dumps_json
        if arr.dtype.kind != "f" or bool(((arr - arr) == 0).all()):
            return arr if arr.flags.c_contiguous else arr.copy(order="C")
    return point_lists(points)


def point_lists(points: Any) -> list[list[float]]:
    """Numpy arrays and sequences of (x, y, z) to JSON lists (validation is the server's)."""
    if hasattr(points, "tolist"):
        points = points.tolist()
    if (
        isinstance(points, Sequence)
        and len(points) == 3
        and all(isinstance(v, int | float) for v in points)
    ):
        points = [points]
    return [list(p) for p in points]
