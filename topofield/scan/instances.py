"""Instance annotations: id -> label, optionally with an axis-aligned 3D box."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from topofield.errors import ScanFormatError
from topofield.scan._files import JsonFile

__all__ = ["InstanceInfo", "InstanceTable"]


@dataclass(frozen=True)
class InstanceInfo:
    """One annotated instance."""

    id: int
    """Instance id as it appears in the instance masks (> 0)."""
    label: str
    """Object class, e.g. ``"sink"``."""
    bbox_min: tuple[float, float, float] | None = None
    """World-frame box minimum corner (metres), when known (synthetic ground truth)."""
    bbox_max: tuple[float, float, float] | None = None
    """World-frame box maximum corner (metres), when known."""
    region_id: int | None = None
    """Region containing the instance, when known."""

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"label": self.label}
        if self.bbox_min is not None and self.bbox_max is not None:
            out["bbox_min"] = list(self.bbox_min)
            out["bbox_max"] = list(self.bbox_max)
        if self.region_id is not None:
            out["region_id"] = self.region_id
        return out


class InstanceTable(JsonFile):
    """Mapping of instance id -> :class:`InstanceInfo` (``instances.json``)."""

    missing_message = "instance annotation file not found"

    def __init__(self, items: dict[int, InstanceInfo] | None = None) -> None:
        self._items: dict[int, InstanceInfo] = dict(items or {})

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[InstanceInfo]:
        return iter(self._items[k] for k in sorted(self._items))

    def __contains__(self, instance_id: object) -> bool:
        return instance_id in self._items

    def __getitem__(self, instance_id: int) -> InstanceInfo:
        return self._items[int(instance_id)]

    def get(self, instance_id: int) -> InstanceInfo | None:
        return self._items.get(int(instance_id))

    def label(self, instance_id: int) -> str | None:
        info = self._items.get(int(instance_id))
        return info.label if info else None

    @property
    def labels(self) -> list[str]:
        """Distinct labels, sorted."""
        return sorted({i.label for i in self._items.values()})

    def to_dict(self) -> dict[str, Any]:
        return {str(k): v.to_dict() for k, v in sorted(self._items.items())}

    @classmethod
    def from_dict(cls, data: Any, where: str | Path = "instances") -> InstanceTable:
        if not isinstance(data, dict):
            raise ScanFormatError('expected {"<id>": {"label": ...}, ...}', where)
        items = {}
        for key, value in data.items():
            try:
                iid = int(key)
                if iid <= 0:
                    raise ValueError("instance ids must be > 0 (0 means no instance)")
                if not isinstance(value, dict) or not isinstance(value.get("label"), str):
                    raise ValueError("entry must be an object with a string 'label'")
                bmin = value.get("bbox_min")
                bmax = value.get("bbox_max")
                items[iid] = InstanceInfo(
                    id=iid,
                    label=value["label"],
                    # (x, y, z) as the file gives them (JSON: the length is not checked here)
                    bbox_min=cast(tuple[float, float, float], tuple(float(x) for x in bmin))
                    if bmin is not None
                    else None,
                    bbox_max=cast(tuple[float, float, float], tuple(float(x) for x in bmax))
                    if bmax is not None
                    else None,
                    region_id=int(value["region_id"])
                    if value.get("region_id") is not None
                    else None,
                )
            except (TypeError, ValueError) as exc:
                raise ScanFormatError(f"instance {key!r}: {exc}", where) from exc
        return cls(items)

    def boxes(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Instance id -> (min, max) for the instances whose box is known."""
        return {
            i.id: (np.array(i.bbox_min), np.array(i.bbox_max))
            for i in self
            if i.bbox_min is not None and i.bbox_max is not None
        }
