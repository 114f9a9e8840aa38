"""Rooms in text queries (issue 27, "rooms are instances"): "printer in office 2.14" asks for
one room, "chair in the office" for every office.

The field was trained on sentences of room *types* ("<object> in the <region>"), so it cannot
tell two offices apart; the map can: each region vertex is a room with a name
(:mod:`topofield.topomap.room_vertices`). A text naming a room instance is asked of the field
with the room's type in place of its name, over the indexed points inside that room only. A
text naming a type that several rooms share is asked over each of those rooms, and the answer
holds the best clusters of every room, ranked by score. Every cluster says which room holds it
(``room``, ``room_id``).

Names are matched on their words, case-insensitive ("Office 2.14" is "office 2 14"), the
longest name first.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from topofield.query.engine import SceneQuery
from topofield.query.localize import Cluster, Localization
from topofield.scan.regions import RegionLayout
from topofield.topomap.schema import TopoMap, Vertex

__all__ = ["Room", "RoomIndex", "localize_in_rooms"]


def _words(text: str) -> str:
    return " ".join(re.findall(r"[a-z0-9]+", text.lower()))


def _find(words: str, phrase: str) -> re.Match[str] | None:
    return re.search(rf"(?<![a-z0-9]){re.escape(phrase)}(?![a-z0-9])", words) if phrase else None


@dataclass(frozen=True)
class Room:
    """A room of the map: a region vertex."""

    vertex_id: int
    name: str
    """Its name ("office 3"), or its class where the map does not name it."""
    label: str
    """Its type (the vertex's class)."""


class RoomIndex:
    """The rooms of a map, which of them a text names, and which room holds a point.

    Args:
        topomap: the scene's map (its region vertices are the rooms).
        layout: the region layout the map was built with; rooms with a ``layout_id`` hold the
            points inside their polygon, the others (and all without a layout) the points
            inside their box (the smallest box where boxes overlap).
    """

    def __init__(self, topomap: TopoMap, layout: RegionLayout | None = None) -> None:
        self.regions: list[Vertex] = topomap.regions()
        self.rooms = [Room(r.id, r.display_name, r.class_name) for r in self.regions]
        self.layout = layout
        self._by_layout = {
            r.layout_id: r.id
            for r in self.regions
            if r.layout_id is not None and layout is not None and r.layout_id in layout.ids
        }

    def named(self, text: str) -> tuple[list[Room], str]:
        """(the rooms ``text`` asks about, the text to ask the field).

        A room's own name that is not just its type ("office 2.14", "bedroom 2"): that room, and
        the text with the name replaced by the type. A type several rooms share ("office"):
        every such room, the text unchanged. Otherwise no room (the field ranks the whole
        scene)."""
        words = _words(text)
        by_name = sorted(self.rooms, key=lambda r: -len(_words(r.name)))
        for room in by_name:
            name = _words(room.name)
            if name == _words(room.label):
                continue
            m = _find(words, name)
            if m is not None:
                asked = f"{words[: m.start()]}{_words(room.label)}{words[m.end() :]}"
                return [room], " ".join(asked.split())
        labels = sorted({r.label for r in self.rooms}, key=lambda s: -len(s))
        for label in labels:
            if _find(words, _words(label)) is not None:
                same = [r for r in self.rooms if r.label == label]
                return (same, text) if len(same) > 1 else ([], text)
        return [], text

    def room_of(self, points: np.ndarray) -> np.ndarray:
        """(N,) region vertex id of the room holding each point (x, y), -1 for none."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(pts), -1, dtype=np.int64)
        if self.layout is not None and self._by_layout:
            rid = self.layout.region_of(pts[:, :2])
            for lid, vid in self._by_layout.items():
                out[rid == lid] = vid
        rest = [r for r in self.regions if r.id not in self._by_layout.values()]
        if rest:
            lo = np.array([r.bbox_min[:2] for r in rest])
            hi = np.array([r.bbox_max[:2] for r in rest])
            area = np.prod(hi - lo, axis=1)
            todo = np.flatnonzero(out < 0)
            xy = pts[todo, None, :2]
            inside = np.all((xy >= lo) & (xy <= hi), axis=2)
            cost = np.where(inside, area[None, :], np.inf)
            best = np.argmin(cost, axis=1) if len(rest) else np.zeros(len(todo), np.int64)
            ok = np.isfinite(cost[np.arange(len(todo)), best])
            ids = np.array([r.id for r in rest])
            out[todo[ok]] = ids[best[ok]]
        return out

    def name_clusters(self, clusters: list[Cluster]) -> None:
        """Set each cluster's ``room`` / ``room_id`` (the room holding its centre)."""
        if not clusters:
            return
        vids = self.room_of(np.array([c.center for c in clusters]))
        names = {r.vertex_id: r.name for r in self.rooms}
        for c, vid in zip(clusters, vids.tolist(), strict=True):
            c.room_id = int(vid) if vid >= 0 else None
            c.room = names.get(int(vid)) if vid >= 0 else None


def localize_in_rooms(
    engine: SceneQuery,
    rooms: RoomIndex,
    text: str,
    top_k: int | None = None,
    with_heatmap: bool = False,
) -> Localization:
    """Text localization that knows the map's rooms (see the module's docstring): the field's
    answer over the one room the text names, or the best clusters of each room of the type it
    names, ranked by score; the field's answer over the whole scene otherwise. Clusters carry
    their room."""
    asked, field_text = rooms.named(text)
    if not asked:
        loc = engine.localize_text(text, top_k=top_k, with_heatmap=with_heatmap)
        rooms.name_clusters(loc.clusters)
        return loc
    holder = rooms.room_of(engine.index.points)
    ids = [r.vertex_id for r in asked]
    if len(asked) == 1:
        loc = engine.localize_text(
            field_text, top_k=top_k, with_heatmap=with_heatmap, within=holder == ids[0]
        )
        loc.query = text
        rooms.name_clusters(loc.clusters)
        return loc
    # a type shared by several rooms: the best clusters of each room (the field cannot rank
    # one office's chair above another's by the words), their points the rooms' top points
    loc = engine.localize_text(
        field_text, top_k=top_k, with_heatmap=with_heatmap, within=np.isin(holder, ids)
    )
    best: list[Cluster] = []
    points, scores, offset = [], [], 0
    for vid in ids:
        inside = holder == vid
        if not inside.any():
            continue
        part = engine.localize_text(field_text, top_k=top_k, within=inside)
        if part.clusters:
            c = part.clusters[0]
            c.point_index = c.point_index + offset
            best.append(c)
        points.append(part.points)
        scores.append(part.scores)
        offset += len(part.points)
    best.sort(key=lambda c: -c.score)
    loc.query, loc.clusters = text, best
    if points:
        loc.points, loc.scores = np.concatenate(points), np.concatenate(scores)
    rooms.name_clusters(loc.clusters)
    return loc
