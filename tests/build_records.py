"""Build records written before issue 31 (``tests/data/*-before-issue31.json``), as this version
writes them: the same keys and values, plus the config fields added since, at their defaults.
A field added, renamed or given a new default later must be listed here, so the records' format never changes unnoticed."""

from __future__ import annotations

import copy
from typing import Any

ADDED_SINCE: dict[tuple[str, ...], Any] = {
    # issue 25: the room proposer closes doorways between collinear wall runs
    ("build", "layout", "segment", "max_opening"): 3.6,
    ("build", "layout", "segment", "jamb_thickness"): 0.3,
    ("build", "layout", "segment", "min_wall_run"): 0.15,
    # issue 25: a wall seen in pieces, or behind furniture, still parts two rooms
    ("build", "layout", "segment", "narrow_gap"): 0.5,
    ("build", "layout", "segment", "line_tolerance"): 0.05,
    ("build", "layout", "segment", "wall_break"): 0.1,
    # issue 27: a region vertex per room polygon of the layout
    ("map", "regions_from_layout"): True,
    ("map", "layout_reach"): 0.3,
    # issue 27 item 4: the targets' budget (a stratified reservoir per region and per object)
    ("targets", "max_points"): 1_500_000,
    ("targets", "min_object_points"): 256,
    # issue 27 item 2: a scan of several storeys is mapped storey by storey
    ("map", "storeys"): True,
}


CHANGED_SINCE: dict[tuple[str, ...], Any] = {
    # issue 25: outlines simplified to 0.04 m (under half a wall), so wall faces keep their room
    ("build", "layout", "segment", "simplify"): (0.08, 0.04),
    # issue 26: the cpu preset trains 20 s (as accurate as 40 s on the default apartments)
    ("train", "max_seconds"): (40.0, 20.0),
}
"""Defaults changed since: path -> (the default then, the default now)."""

RENAMED_SINCE: dict[tuple[str, ...], str] = {
    # issue 31: "layout" meant five things; the index's is what it caches per point
    ("index", "layout"): "cache",
}


def _parent(record: dict[str, Any], path: tuple[str, ...]) -> dict[str, Any] | None:
    node: Any = record
    for k in path[:-1]:
        node = node.get(k) if isinstance(node, dict) else None
    return node if isinstance(node, dict) else None


def as_now(record: dict[str, Any], new_defaults: bool = True) -> dict[str, Any]:
    """``record`` with the fields renamed and added since it was written, where their parent
    exists; with ``new_defaults`` also the defaults changed since (what the same arguments make
    now; a stored record keeps the values it was built with)."""
    out = copy.deepcopy(record)
    for path, new in RENAMED_SINCE.items():
        node = _parent(out, path)
        if node is not None and path[-1] in node:
            node[new] = node.pop(path[-1])
    for path, (then, now) in CHANGED_SINCE.items() if new_defaults else ():
        node = _parent(out, path)
        if node is not None and node.get(path[-1]) == then:
            node[path[-1]] = now
    for path, default in ADDED_SINCE.items():
        node = _parent(out, path)
        if node is not None:
            node.setdefault(path[-1], default)
    return out
