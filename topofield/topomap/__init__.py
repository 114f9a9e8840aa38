"""The topometric map (paper, "Topometric Mapping"): graph schema and JSON, mapping from the
field, edge validators (a sentence-encoder prior offline, an LLM over HTTP), updating, planning
and a top-down rendering.

>>> from topofield.topomap import MapConfig, Planner, build_topomap
>>> topomap = build_topomap(scan, field, occupancy)          # field: a RegionOracle
>>> Planner(topomap, occupancy, field).plan((1.0, 2.0, 1.0), "sink in the kitchen")

World frame: metres, z up, x = east, y = north.
"""

from __future__ import annotations

from topofield.topomap.config import MapConfig, RegionOracle, oracle_labels
from topofield.topomap.free_space import FreeSpaceLabels
from topofield.topomap.mapping import BuildState, build_topomap, default_detector
from topofield.topomap.objects import ObjectObservation, ObjectTrack, ObjectTracker
from topofield.topomap.pathfinding import astar, grid_astar
from topofield.topomap.plan import (
    Goal,
    PlanResult,
    RoutePlanner,
    RouteStep,
    Start,
    TextMatch,
    Waypoint,
)
from topofield.topomap.planning import Planner, PlannerConfig
from topofield.topomap.render import render_topomap, render_topomap_png
from topofield.topomap.schema import (
    EDGE_TYPES,
    NODE_TYPES,
    SCHEMA_VERSION,
    Edge,
    MapMeta,
    TopoMap,
    TopoMapDocument,
    TopoMapFormatError,
    Validation,
    Vertex,
)
from topofield.topomap.updating import MapUpdater, UpdateConfig, UpdateReport
from topofield.topomap.validators import (
    DEFAULT_PROMPT,
    PLAUSIBILITY_RULES,
    EdgeDecision,
    EdgeValidator,
    KeepAllValidator,
    LLMValidator,
    PriorValidator,
    parse_llm_reply,
)

__all__ = [
    "DEFAULT_PROMPT",
    "EDGE_TYPES",
    "NODE_TYPES",
    "PLAUSIBILITY_RULES",
    "SCHEMA_VERSION",
    "BuildState",
    "Edge",
    "EdgeDecision",
    "EdgeValidator",
    "FreeSpaceLabels",
    "Goal",
    "KeepAllValidator",
    "LLMValidator",
    "MapConfig",
    "MapMeta",
    "MapUpdater",
    "ObjectObservation",
    "ObjectTrack",
    "ObjectTracker",
    "PlanResult",
    "Planner",
    "PlannerConfig",
    "PriorValidator",
    "RegionOracle",
    "RoutePlanner",
    "RouteStep",
    "Start",
    "TextMatch",
    "TopoMap",
    "TopoMapDocument",
    "TopoMapFormatError",
    "UpdateConfig",
    "UpdateReport",
    "Validation",
    "Vertex",
    "Waypoint",
    "astar",
    "build_topomap",
    "default_detector",
    "grid_astar",
    "oracle_labels",
    "parse_llm_reply",
    "render_topomap",
    "render_topomap_png",
]
