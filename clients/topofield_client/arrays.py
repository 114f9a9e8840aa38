"""The region query in numpy's ``.npy`` format (``application/x-npy``): points out as one array,
the answer back as one (issue 28's bulk path: 100k points without JSON's cost on the wire).
numpy is needed only here, and imported only when these are called: the clients themselves
install and import without it."""

from __future__ import annotations

import io
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from topofield_client.wire import Points

__all__ = ["NPY", "RegionArrays", "npy_points", "parse_region_npy"]

NPY = "application/x-npy"
"""The media type of the ``.npy`` format."""


def _numpy() -> Any:
    try:
        import numpy
    except ImportError:  # pragma: no cover - numpy is on every machine that has arrays
        raise ImportError("the .npy region query needs numpy: pip install numpy") from None
    return numpy


@dataclass(frozen=True)
class RegionArrays:
    """The binary region answer: per point, ``index`` into ``labels`` (-1: outside every room),
    ``confidence`` and the map's region ``vertex`` (-1: none), as numpy arrays."""

    labels: list[str]
    index: Any
    """(N,) int32."""
    confidence: Any
    """(N,) float32."""
    vertex: Any
    """(N,) int32."""
    revision: int

    @property
    def region(self) -> list[str | None]:
        """The label of each point (None outside every room)."""
        return [self.labels[i] if i >= 0 else None for i in self.index.tolist()]


def npy_points(points: Points) -> bytes:
    """(N, 3) points in metres (a numpy array, float32 kept, or nested lists) as ``.npy``."""
    np = _numpy()
    arr = np.asarray(points)
    if arr.dtype not in (np.float32, np.float64):
        arr = arr.astype(np.float64)
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr), allow_pickle=False)
    return buf.getvalue()


def parse_region_npy(content: bytes, headers: Mapping[str, str]) -> RegionArrays:
    """A ``.npy`` region answer with its ``X-Region-Labels`` / ``X-Scene-Revision`` headers."""
    np = _numpy()
    ans = np.load(io.BytesIO(content), allow_pickle=False)
    labels = json.loads(headers["x-region-labels"])
    return RegionArrays(
        labels=[str(x) for x in labels],
        index=ans["index"],
        confidence=ans["confidence"],
        vertex=ans["vertex"],
        revision=int(headers["x-scene-revision"]),
    )
