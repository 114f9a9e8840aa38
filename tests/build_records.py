"""Build records written before issue 31 (``tests/data/*-before-issue31.json``), as this version
writes them: the same keys and values, plus the config fields added since, at their defaults.
A field added later must be listed here, so the records' format never changes unnoticed."""

from __future__ import annotations

import copy
from typing import Any

ADDED_SINCE: dict[tuple[str, ...], Any] = {
    # issue 25: the room proposer closes doorways between collinear wall runs
    ("build", "layout", "segment", "max_opening"): 3.6,
    ("build", "layout", "segment", "jamb_thickness"): 0.3,
    ("build", "layout", "segment", "min_wall_run"): 0.15,
}


def as_now(record: dict[str, Any]) -> dict[str, Any]:
    """``record`` with the fields added since it was written, where their parent exists."""
    out = copy.deepcopy(record)
    for path, default in ADDED_SINCE.items():
        node = out
        for k in path[:-1]:
            node = node.get(k) if isinstance(node, dict) else None
            if node is None:
                break
        if isinstance(node, dict):
            node.setdefault(path[-1], default)
    return out
