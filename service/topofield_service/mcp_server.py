"""The scenes for LLM agents: an MCP server (the official ``mcp`` Python SDK) whose tools answer
with the same bodies as REST and zenoh (:mod:`topofield_service.graph`,
:mod:`topofield_service.operations`): compact JSON, read-only.

Tools: ``list_scenes``, ``find_objects``, ``describe_region``, ``neighbors``, ``locate`` (text
localization), ``plan_route``, ``region_at`` (position -> region). ``topofield mcp --store DIR``
serves them over stdio (scenes loaded from the store on first use).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Annotated, Any

from mcp.server import MCPServer
from mcp.server.mcpserver.exceptions import ToolError
from pydantic import Field

from topofield.errors import InputError
from topofield.scene import Scene
from topofield.store import SceneStore
from topofield.topomap.retrieval import resolve_region
from topofield_client.models import (
    GraphSearch,
    LocalizeRequest,
    NeighborsQuery,
    PlanRequest,
    RegionQuery,
    VertexQuery,
)
from topofield_service import graph
from topofield_service import operations as ops
from topofield_service.problems import problem_for

__all__ = ["StoreScenes", "build_mcp_server", "run_stdio"]

INSTRUCTIONS = (
    "TopoField scenes: a topometric map (regions, objects, entrances and their edges) and a "
    "neural field of each scanned scene. World frame: metres, z up, x east, y north. Start with "
    "list_scenes; find_objects and describe_region read the map; locate finds where a text is; "
    "plan_route gives a route; region_at says which region a position is in."
)


SceneArg = Annotated[str, Field(description="Scene id (from list_scenes)")]


@contextmanager
def _problems() -> Iterator[None]:
    """Errors as the tool's error result, with the detail REST would give."""
    try:
        yield
    except ToolError:
        raise
    except Exception as exc:
        p = problem_for(exc)
        raise ToolError(f"{p.status} {p.title}: {p.detail}") from exc


def _dump(model: Any) -> dict[str, Any]:
    out: dict[str, Any] = model.model_dump(mode="json", by_alias=True, exclude_none=True)
    return out


class StoreScenes:
    """Scenes of a store, loaded on first use (``topofield mcp --store DIR``)."""

    def __init__(self, root: str) -> None:
        self.store = SceneStore(root)
        self._scenes: dict[str, Scene] = {}
        self._lock = threading.Lock()

    def ids(self) -> list[str]:
        return sorted(self.store.list())

    def get(self, scene_id: str) -> Scene:
        with self._lock:
            scene = self._scenes.get(scene_id)
            if scene is None:
                scene = self._scenes[scene_id] = Scene.load(self.store, scene_id)
            return scene


def build_mcp_server(
    get_scene: Callable[[str], Scene],
    scene_ids: Callable[[], list[str]],
    limits: ops.Limits,
) -> MCPServer:
    """The MCP server over scenes that ``get_scene`` loads and ``scene_ids`` lists."""
    mcp: MCPServer = MCPServer(name="topofield", instructions=INSTRUCTIONS)
    _add_map_tools(mcp, get_scene, scene_ids)
    _add_field_tools(mcp, get_scene, limits)
    return mcp


def _add_map_tools(
    mcp: MCPServer, get_scene: Callable[[str], Scene], scene_ids: Callable[[], list[str]]
) -> None:
    """The tools that read the topometric map: ``list_scenes``, ``find_objects``,
    ``describe_region``, ``neighbors``."""

    @mcp.tool()
    def list_scenes() -> dict[str, Any]:
        """The scenes: id, revision, region labels and how many regions / objects each map has."""
        with _problems():
            out = []
            for sid in scene_ids():
                s = get_scene(sid)
                tm = s.topomap
                out.append(
                    {
                        "scene_id": sid,
                        "revision": s.revision,
                        "region_labels": list(s.manifest.region_labels),
                        "regions": len(tm.regions()) if tm is not None else 0,
                        "objects": len(tm.objects()) if tm is not None else 0,
                    }
                )
            return {"scenes": out}

    @mcp.tool()
    def find_objects(
        scene: SceneArg,
        class_name: Annotated[
            str | None, Field(description="Object class, e.g. 'chair' (similar classes too)")
        ] = None,
        region: Annotated[
            str | None, Field(description="Region name ('kitchen') or region vertex id")
        ] = None,
        near: Annotated[
            list[float] | None, Field(description="[x, y, z] metres: nearest first")
        ] = None,
        limit: Annotated[int, Field(ge=1, le=100)] = 20,
    ) -> dict[str, Any]:
        """Object vertices of the map by class, region and / or nearness to a point."""
        with _problems():
            q = VertexQuery.model_validate(
                {
                    "node_type": "object",
                    "class": class_name,
                    "class_match": "similar",
                    "region": region,
                    "near": near,
                    "limit": limit,
                }
            )
            return _dump(graph.find_vertices(get_scene(scene), q))

    @mcp.tool()
    def describe_region(
        scene: SceneArg,
        region: Annotated[str, Field(description="Region name ('kitchen') or region vertex id")],
    ) -> dict[str, Any]:
        """A region with its objects, entrances and adjacent regions (the first region of that
        name; every region of the name is listed under ``same_name``)."""
        with _problems():
            s = get_scene(scene)
            if s.topomap is None:
                raise InputError(f"scene {scene} has no topometric map")
            key: int | str = int(region) if region.strip().isdigit() else region
            ids = resolve_region(s.topomap, key)
            out = _dump(graph.region_contents(s, ids[0]))
            out["same_name"] = ids
            return out

    @mcp.tool()
    def neighbors(
        scene: SceneArg,
        vertex: Annotated[int, Field(ge=0, description="Vertex id")],
        depth: Annotated[int, Field(ge=0, le=5)] = 1,
    ) -> dict[str, Any]:
        """The vertices and edges within ``depth`` hops of a vertex."""
        with _problems():
            return _dump(graph.neighbors(get_scene(scene), vertex, NeighborsQuery(depth=depth)))


def _add_field_tools(mcp: MCPServer, get_scene: Callable[[str], Scene], limits: ops.Limits) -> None:
    """The tools that ask the scene's field and planner too: ``locate``, ``plan_route``,
    ``region_at``."""

    @mcp.tool()
    def locate(
        scene: SceneArg,
        text: Annotated[str, Field(min_length=1, max_length=1000)],
        top_k: Annotated[int, Field(ge=1, le=50)] = 5,
    ) -> dict[str, Any]:
        """Where a text is: the map vertices it names (best first) and the field's clusters of
        matching points."""
        with _problems():
            s = get_scene(scene)
            hits = graph.search(s, GraphSearch(text=text, limit=top_k))
            loc = ops.localize(s, LocalizeRequest(text=text, top_k=top_k), limits)
            return {
                "text": text,
                "vertices": _dump(hits)["hits"],
                "clusters": [_dump(c) for c in loc.clusters],
                "revision": hits.revision,
            }

    @mcp.tool()
    def plan_route(
        scene: SceneArg,
        start: Annotated[
            list[float] | int | str,
            Field(description="[x, y(, z)] metres, a vertex id or a text"),
        ],
        goal: Annotated[
            int | str, Field(description="A vertex id or a text ('sink in the kitchen')")
        ],
    ) -> dict[str, Any]:
        """A route: the vertices to pass and metric waypoints with their regions."""
        with _problems():
            return _dump(ops.plan_route(get_scene(scene), PlanRequest(start=start, goal=goal)))

    @mcp.tool()
    def region_at(
        scene: SceneArg,
        position: Annotated[
            list[float], Field(min_length=3, max_length=3, description="[x, y, z]")
        ],
    ) -> dict[str, Any]:
        """The region at a position (null outside every room, with its reason), and its
        region vertex."""
        with _problems():
            res = ops.infer_regions(
                get_scene(scene), RegionQuery(points=[position], probabilities=False), limits
            )
            assert res.region is not None  # only a compact answer leaves the labels out
            return {
                "position": position,
                "region": res.region[0],
                "vertex": res.vertex[0],
                "confidence": res.confidence[0],
                "reason": res.reason[0] if res.reason is not None else None,
                "revision": res.revision,
            }


def run_stdio(store: str, max_points: int = 5000, max_image_bytes: int = 8_000_000) -> None:
    """Serve the scenes of ``store`` over stdio until the client closes it."""
    scenes = StoreScenes(store)
    build_mcp_server(scenes.get, scenes.ids, ops.Limits(max_points, max_image_bytes)).run("stdio")
