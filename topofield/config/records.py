"""Config dataclasses to and from their JSON form (what scene manifests store).

Every part's config is a plain dataclass with a docstring per field (``FieldConfig``,
``TrainConfig``, ``TargetConfig``, ``MapConfig``, ...). They are read back with pydantic's
``TypeAdapter``, which checks each field's type, turns JSON lists back into tuples and nested
dicts into nested configs, and runs ``__post_init__`` — one way for all of them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, ClassVar, Protocol, TypeVar

from pydantic import TypeAdapter, ValidationError

__all__ = ["config_from_dict", "config_to_dict"]


class DataclassInstance(Protocol):
    """Any dataclass instance (typeshed's ``_typeshed.DataclassInstance``)."""

    __dataclass_fields__: ClassVar[dict[str, Any]]


T = TypeVar("T", bound=DataclassInstance)

_ADAPTERS: dict[type[Any], TypeAdapter[Any]] = {}
"""One adapter per config class (making one costs ~1 ms; a race makes two, the same)."""


def _adapter(cls: type[Any]) -> TypeAdapter[Any]:
    adapter = _ADAPTERS.get(cls)
    if adapter is None:
        adapter = _ADAPTERS.setdefault(cls, TypeAdapter(cls))
    return adapter


def config_to_dict(config: DataclassInstance) -> dict[str, Any]:
    """The config as a JSON-ready dict (nested configs as dicts, tuples as lists)."""
    out: dict[str, Any] = _adapter(type(config)).dump_python(config, mode="json")
    return out


def config_from_dict(cls: type[T], data: Mapping[str, Any] | None, *, strict: bool = True) -> T:
    """``cls`` from its dict form; missing keys take the defaults.

    ``strict``: a key that is no field of ``cls`` raises ``ValueError`` naming it (a typo in a
    user's options); otherwise such keys are dropped (manifests written by another version).
    A value of the wrong type raises ``ValueError`` saying which field.
    """
    data = dict(data or {})
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown and strict:
        raise ValueError(f"unknown {cls.__name__} options {unknown}; known: {sorted(names)}")
    try:
        value: T = _adapter(cls).validate_python({k: v for k, v in data.items() if k in names})
    except ValidationError as exc:
        raise ValueError(f"invalid {cls.__name__}: {exc}") from exc
    return value
