"""Graph retrieval: ``/v1/scenes/{id}/topomap/{vertices,edges,search,changes}``,
``.../topomap/vertices/{vid}/neighbors`` and ``.../regions/{vid}/contents`` (bodies in
:mod:`topofield_service.graph`, shared with zenoh and MCP)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Path, Query, Response

from topofield_client.models import (
    EdgePage,
    EdgeQuery,
    GraphSearch,
    GraphSearchResult,
    NeighborsQuery,
    NeighborsResult,
    RegionContentsPublic,
    TopoMapChanges,
    VertexPage,
    VertexQuery,
)
from topofield_service import graph
from topofield_service.deps import SceneDep, StateDep
from topofield_service.routers import read_router

__all__ = ["router"]

router = read_router("graph")


@router.get("/{scene_id}/topomap/vertices", response_model=VertexPage)
async def list_vertices(
    scene: SceneDep, state: StateDep, q: Annotated[VertexQuery, Query()]
) -> Response:
    """Vertices by ``node_type``, ``class`` (exact or ``class_match=similar``), ``region``
    (id or name), ``near=x,y,z`` with ``radius`` / ``k`` (nearest first), ``min_confidence``;
    paginated (``limit``, ``cursor``: bound to the revision it came from). Unknown parameters
    are a 422."""
    return await state.run_json(graph.find_vertices, scene, q)


@router.get("/{scene_id}/topomap/vertices/{vertex_id}/neighbors", response_model=NeighborsResult)
async def read_neighbors(
    scene: SceneDep,
    state: StateDep,
    vertex_id: Annotated[int, Path(ge=0)],
    q: Annotated[NeighborsQuery, Query()],
) -> Response:
    """The subgraph within ``depth`` hops (at most 5), through edges of ``edge_type`` only
    when given (repeat it for several)."""
    return await state.run_json(graph.neighbors, scene, vertex_id, q)


@router.get("/{scene_id}/topomap/edges", response_model=EdgePage)
async def list_edges(
    scene: SceneDep, state: StateDep, q: Annotated[EdgeQuery, Query()]
) -> Response:
    """Edges by ``edge_type``, ``start``, ``end``, ``vertex`` (either end), ``relationship``;
    paginated like the vertices."""
    return await state.run_json(graph.find_edges, scene, q)


@router.get("/{scene_id}/regions/{vertex_id}/contents", response_model=RegionContentsPublic)
async def read_region_contents(
    scene: SceneDep, state: StateDep, vertex_id: Annotated[int, Path(ge=0)]
) -> Response:
    """A region with its objects, entrances and adjacent regions, and the edges among them."""
    return await state.run_json(graph.region_contents, scene, vertex_id)


@router.post("/{scene_id}/topomap/search", response_model=GraphSearchResult)
async def search_topomap(body: GraphSearch, scene: SceneDep, state: StateDep) -> Response:
    """Vertices ranked for a text: those it names first ("<object> in the <region>": the
    region constrains, as the planner's goal matching), then the rest by similarity."""
    return await state.run_json(graph.search, scene, body)


@router.get("/{scene_id}/topomap/changes", response_model=TopoMapChanges)
async def read_changes(
    scene: SceneDep,
    state: StateDep,
    since: Annotated[int, Query(ge=0, description="The revision the caller's copy is of")],
) -> Response:
    """The change records from revision ``since`` on (replay them in order onto a copy of
    that revision), or ``too_old: true`` when they are no longer kept."""
    return await state.run_json(graph.topomap_changes, scene, since)
