"""Change records: what changed between two revisions of a map document, so that a copy of
the map (a client's, a robot's) follows the newer revision without fetching it whole.

- :func:`diff_maps`: the change record between two map documents; its JSON
  (:meth:`ChangeRecord.to_dict`) replays with ``topofield_client.topomap.apply_changes``, the
  one implementation, which the clients and the service use (the result equals the newer
  document exactly).

Vertices and edges are compared by id, whole; the record carries the newer document's ``meta``.
The scene bundle keeps the records of its revisions (``changes.json``,
:func:`topofield.store.scene_bundle.read_changes`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from topofield.errors import InputError

__all__ = ["ChangeRecord", "diff_maps"]


@dataclass
class ChangeRecord:
    """What changed between two revisions of a map document (JSON via :meth:`to_dict`)."""

    from_revision: int
    to_revision: int
    vertices_added: list[dict[str, Any]] = field(default_factory=list)
    vertices_changed: list[dict[str, Any]] = field(default_factory=list)
    vertices_removed: list[int] = field(default_factory=list)
    edges_added: list[dict[str, Any]] = field(default_factory=list)
    edges_changed: list[dict[str, Any]] = field(default_factory=list)
    edges_removed: list[int] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)
    """The newer document's whole ``meta``."""

    @property
    def empty(self) -> bool:
        return not (
            self.vertices_added
            or self.vertices_changed
            or self.vertices_removed
            or self.edges_added
            or self.edges_changed
            or self.edges_removed
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "from_revision": self.from_revision,
            "to_revision": self.to_revision,
            "vertices": {
                "added": self.vertices_added,
                "changed": self.vertices_changed,
                "removed": self.vertices_removed,
            },
            "edges": {
                "added": self.edges_added,
                "changed": self.edges_changed,
                "removed": self.edges_removed,
            },
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ChangeRecord:
        try:
            v, e = d["vertices"], d["edges"]
            return cls(
                int(d["from_revision"]),
                int(d["to_revision"]),
                list(v["added"]),
                list(v["changed"]),
                [int(i) for i in v["removed"]],
                list(e["added"]),
                list(e["changed"]),
                [int(i) for i in e["removed"]],
                dict(d.get("meta", {})),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"not a change record: {exc}") from exc


def _by_id(items: Iterable[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    return {int(x["id"]): x for x in items}


def diff_maps(
    old: dict[str, Any], new: dict[str, Any], from_revision: int, to_revision: int
) -> ChangeRecord:
    """The change record that turns map document ``old`` into ``new`` (``TopoMap.to_dict``
    documents); vertices and edges are compared by id, whole."""
    ov, nv = _by_id(old["vertices"]), _by_id(new["vertices"])
    oe, ne = _by_id(old["edges"]), _by_id(new["edges"])
    return ChangeRecord(
        from_revision,
        to_revision,
        vertices_added=[nv[i] for i in sorted(nv.keys() - ov.keys())],
        vertices_changed=[nv[i] for i in sorted(nv.keys() & ov.keys()) if nv[i] != ov[i]],
        vertices_removed=sorted(ov.keys() - nv.keys()),
        edges_added=[ne[i] for i in sorted(ne.keys() - oe.keys())],
        edges_changed=[ne[i] for i in sorted(ne.keys() & oe.keys()) if ne[i] != oe[i]],
        edges_removed=sorted(oe.keys() - ne.keys()),
        meta=dict(new.get("meta", {})),
    )
