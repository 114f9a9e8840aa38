"""What planning takes and returns: the start and goal of a plan, the route and metric
waypoints of a :class:`PlanResult`, and :class:`RoutePlanner`, the small interface every planner
implements (as Nav2's ``nav2_core::GlobalPlanner::createPlan(start, goal)``: a planner is asked
for a plan between two places and answers with a path or fails with a reason).

World frame: metres, x = east, y = north, z up.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, Protocol, TypeAlias

import numpy as np

__all__ = [
    "Goal",
    "PlanResult",
    "Position",
    "RoutePlanner",
    "RouteStep",
    "Start",
    "TextMatch",
    "VertexId",
    "Waypoint",
]


@dataclass
class RouteStep:
    """One vertex on the route."""

    id: int
    node_type: str
    class_name: str


@dataclass
class Waypoint:
    """A metric waypoint, world frame, metres."""

    x: float
    y: float
    z: float
    region: str | None
    """Region label the field predicts at the waypoint (None when unsure)."""
    region_vertex: int | None = None
    """The region vertex holding the waypoint, when one does."""
    floor: int | None = None
    """The storey the waypoint is on (index, 0 the lowest: "floor 1"); on stairs the storey
    of the steps under it. None: the scene has one storey."""
    stairs: int | None = None
    """The stairs vertex the waypoint climbs or descends, None off the stairs."""

    def as_tuple(self) -> tuple[float, float, float, str | None]:
        return (self.x, self.y, self.z, self.region)


@dataclass
class PlanResult:
    """A planned route: vertices to visit and metric waypoints."""

    start: tuple[float, float, float]
    """Start position (snapped to free space), metres."""
    start_vertex: int
    """Region vertex the route starts in."""
    goal_vertex: int
    """The target vertex (object, region or entrance)."""
    goal_position: tuple[float, float, float]
    """Where the waypoints end (for an object: the free cell nearest to it)."""
    route: list[RouteStep]
    """Vertices from the start region to the goal (regions and entrances, then the object)."""
    waypoints: list[Waypoint]
    """Metric path, start to goal, at most ``waypoint_spacing`` apart."""
    length: float
    """Length of the waypoint path in x-y, metres."""
    goal_match: TextMatch | None = None
    """How a text goal was matched, when it was a text."""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["route"] = [
            {"id": s.id, "node_type": s.node_type, "class": s.class_name} for s in self.route
        ]
        return d


@dataclass
class TextMatch:
    """How a text was resolved to a vertex."""

    text: str
    vertex: int
    kind: str
    """``"region"`` or ``"object"``."""
    score: float
    """Cosine similarity of the text with the vertex text (1.0 for an exact region name)."""
    region_named: str | None = None
    """The region label the text names, if any."""
    floor: int | None = None
    """The storey the text names ("on the first floor": 0), if any."""


Position: TypeAlias = Sequence[float] | np.ndarray
"""A world position (x, y) or (x, y, z), metres."""
VertexId: TypeAlias = int | np.integer
"""The id of a vertex of the map."""
Start: TypeAlias = Position | VertexId | str
"""Where a plan starts: a position, a vertex id, or a text naming a vertex ("the sofa")."""
Goal: TypeAlias = VertexId | str
"""Where a plan ends: a vertex id or a text naming one ("sink in the kitchen")."""


class RoutePlanner(Protocol):
    """A planner on the topometric map (Nav2's ``GlobalPlanner::createPlan(start, goal)``)."""

    def plan(self, start: Start, goal: Goal) -> PlanResult:
        """A route and metric waypoints from ``start`` to ``goal``; raises
        :class:`~topofield.errors.PlanningError` (with a ``reason``) when there is none, and
        :class:`~topofield.errors.InputError` for a start or goal of the wrong form."""
        ...
