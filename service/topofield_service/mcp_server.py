"""The scenes for LLM agents: an MCP server (the official ``mcp`` Python SDK) whose tools answer
with the same bodies as REST and zenoh (:mod:`topofield_service.graph`,
:mod:`topofield_service.operations`): compact JSON, read-only.

Tools: ``list_scenes``, ``find_objects``, ``describe_region``, ``neighbors``, ``locate`` (text
localization), ``plan_route``, ``region_at`` (position -> region). ``topofield mcp --store DIR``
serves them over stdio (scenes loaded from the store on first use).
"""

from __future__ import annotations

import importlib.metadata
import inspect
import re
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

from mcp.server import MCPServer
from mcp.server.mcpserver.exceptions import ToolError
from mcp.types import ToolAnnotations
from pydantic import BaseModel, Field

# The scenes, the field and the query bodies (torch, numpy, the core) are imported when a tool
# first runs, not before the handshake: ``initialize`` answers in well under a second.
if TYPE_CHECKING:
    from topofield.scene import Scene
    from topofield_service import operations as ops

__all__ = ["StoreScenes", "build_mcp_server", "run_stdio"]

INSTRUCTIONS = (
    "TopoField scenes: a topometric map (regions, objects, entrances and their edges) and a "
    "neural field of each scanned scene. World frame: metres, z up, x east, y north. Start with "
    "list_scenes; find_objects and describe_region read the map; locate finds where a text is; "
    "plan_route gives a route; region_at says which region a position is in."
)


SceneArg = Annotated[str, Field(description="Scene id (from list_scenes)")]

F = TypeVar("F", bound=Callable[..., Any])


def tool_description(doc: str | None) -> str:
    """A tool's description from its docstring, as an agent reads it: no indentation, no
    line breaks inside a paragraph, no reStructuredText markup (````x```` -> ``x``)."""
    text = inspect.cleandoc(doc or "")
    text = re.sub(r"``([^`]+)``", r"\1", text)
    text = re.sub(r":(?:mod|class|func|meth|data):`~?([^`]+)`", r"\1", text)
    return "\n\n".join(" ".join(p.split()) for p in text.split("\n\n"))


def add_tool(mcp: MCPServer, *, read_only: bool = True) -> Callable[[F], F]:
    """``@mcp.tool()`` with the description :func:`tool_description` makes and the tool's
    hints (read-only, never destructive, unless ``read_only`` is False)."""

    def register(fn: F) -> F:
        hints = ToolAnnotations(readOnlyHint=read_only, destructiveHint=not read_only)
        mcp.tool(description=tool_description(fn.__doc__), annotations=hints)(fn)
        return fn

    return register


def server_version() -> str:
    """The version the server reports in ``initialize`` (``serverInfo.version``)."""
    try:
        return importlib.metadata.version("topofield-service")
    except importlib.metadata.PackageNotFoundError:  # a source checkout without an install
        return "0+unknown"


@contextmanager
def _problems() -> Iterator[None]:
    """Errors as the tool's error result, with the detail REST would give."""
    try:
        yield
    except ToolError:
        raise
    except Exception as exc:
        from topofield_service.problems import problem_for

        p = problem_for(exc)
        raise ToolError(f"{p.status} {p.title}: {p.detail}") from exc


def _dump(model: BaseModel) -> dict[str, Any]:
    out: dict[str, Any] = model.model_dump(mode="json", by_alias=True, exclude_none=True)
    return out


class StoreScenes:
    """Scenes of a store, loaded on first use (``topofield mcp --store DIR``)."""

    def __init__(self, root: str) -> None:
        from topofield.store import SceneStore

        self.store = SceneStore(root)
        self._scenes: dict[str, Scene] = {}
        self._lock = threading.Lock()

    def ids(self) -> list[str]:
        return sorted(self.store.list())

    def get(self, scene_id: str) -> Scene:
        with self._lock:
            scene = self._scenes.get(scene_id)
            if scene is None:
                from topofield.scene import Scene

                scene = self._scenes[scene_id] = Scene.load(self.store, scene_id)
            return scene


def build_mcp_server(
    get_scene: Callable[[str], Scene],
    scene_ids: Callable[[], list[str]],
    limits: ops.Limits,
) -> MCPServer:
    """The MCP server over scenes that ``get_scene`` loads and ``scene_ids`` lists."""
    mcp: MCPServer = MCPServer(
        name="topofield", version=server_version(), instructions=INSTRUCTIONS
    )
    _add_map_tools(mcp, get_scene, scene_ids)
    _add_field_tools(mcp, get_scene, limits)
    return mcp


def _add_map_tools(
    mcp: MCPServer, get_scene: Callable[[str], Scene], scene_ids: Callable[[], list[str]]
) -> None:
    """The tools that read the topometric map: ``list_scenes``, ``find_objects``,
    ``describe_region``, ``neighbors``."""

    @add_tool(mcp)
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

    @add_tool(mcp)
    def find_objects(
        scene_id: SceneArg,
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
        from topofield_client.models import VertexQuery
        from topofield_service import graph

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
            return _dump(graph.find_vertices(get_scene(scene_id), q))

    @add_tool(mcp)
    def describe_region(
        scene_id: SceneArg,
        region: Annotated[str, Field(description="Region name ('kitchen') or region vertex id")],
    ) -> dict[str, Any]:
        """A region with its objects, entrances and adjacent regions (the first region of that
        name; every region of the name is listed under ``same_name``)."""
        from topofield.errors import InputError
        from topofield.topomap.retrieval import resolve_region
        from topofield_service import graph

        with _problems():
            s = get_scene(scene_id)
            if s.topomap is None:
                raise InputError(f"scene {scene_id} has no topometric map")
            key: int | str = int(region) if region.strip().isdigit() else region
            ids = resolve_region(s.topomap, key)
            out = _dump(graph.region_contents(s, ids[0]))
            out["same_name"] = ids
            return out

    @add_tool(mcp)
    def neighbors(
        scene_id: SceneArg,
        vertex: Annotated[int, Field(ge=0, description="Vertex id")],
        depth: Annotated[int, Field(ge=0, le=5)] = 1,
    ) -> dict[str, Any]:
        """The vertices and edges within ``depth`` hops of a vertex."""
        from topofield_client.models import NeighborsQuery
        from topofield_service import graph

        with _problems():
            return _dump(graph.neighbors(get_scene(scene_id), vertex, NeighborsQuery(depth=depth)))


def _add_field_tools(mcp: MCPServer, get_scene: Callable[[str], Scene], limits: ops.Limits) -> None:
    """The tools that ask the scene's field and planner too: ``locate``, ``plan_route``,
    ``region_at``."""

    @add_tool(mcp)
    def locate(
        scene_id: SceneArg,
        text: Annotated[str, Field(min_length=1, max_length=1000)],
        top_k: Annotated[int, Field(ge=1, le=50)] = 5,
    ) -> dict[str, Any]:
        """Where a text is: the map vertices it names (best first) and the field's clusters of
        matching points."""
        from topofield_client.models import GraphSearch, LocalizeRequest
        from topofield_service import graph
        from topofield_service import operations as ops

        with _problems():
            s = get_scene(scene_id)
            hits = graph.search(s, GraphSearch(text=text, limit=top_k))
            loc = ops.localize(s, LocalizeRequest(text=text, top_k=top_k), limits)
            return {
                "text": text,
                "vertices": _dump(hits)["hits"],
                "clusters": [_dump(c) for c in loc.clusters],
                "revision": hits.revision,
            }

    @add_tool(mcp)
    def plan_route(
        scene_id: SceneArg,
        start: Annotated[
            list[float] | int | str,
            Field(description="[x, y(, z)] metres, a vertex id or a text"),
        ],
        goal: Annotated[
            int | str, Field(description="A vertex id or a text ('sink in the kitchen')")
        ],
    ) -> dict[str, Any]:
        """A route: the vertices to pass and metric waypoints with their regions."""
        from topofield_client.models import PlanRequest
        from topofield_service import operations as ops

        with _problems():
            return _dump(ops.plan_route(get_scene(scene_id), PlanRequest(start=start, goal=goal)))

    @add_tool(mcp)
    def region_at(
        scene_id: SceneArg,
        position: Annotated[
            list[float], Field(min_length=3, max_length=3, description="[x, y, z]")
        ],
    ) -> dict[str, Any]:
        """The region at a position (null outside every room, with its reason), and its
        region vertex."""
        from topofield_client.models import RegionQuery
        from topofield_service import operations as ops

        with _problems():
            res = ops.infer_regions(
                get_scene(scene_id), RegionQuery(points=[position], probabilities=False), limits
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
    from topofield_service.operations import Limits

    scenes = StoreScenes(store)
    build_mcp_server(scenes.get, scenes.ids, Limits(max_points, max_image_bytes)).run("stdio")
