"""``/v1/scenes/{id}/topomap``: the topometric map, its vertices and edges, a picture."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query, Response

from topofield_client.models import EdgePublic, VertexPublic
from topofield_service import operations as ops
from topofield_service.deps import ReadAuth, SceneDep, StateDep
from topofield_service.problems import PROBLEM_RESPONSES

__all__ = ["router"]

router = APIRouter(
    prefix="/v1/scenes", tags=["topomap"], responses=PROBLEM_RESPONSES, dependencies=[ReadAuth]
)


@router.get(
    "/{scene_id}/topomap",
    response_class=Response,
    responses={
        200: {
            "description": "The map: our document (openapi/topomap.schema.json), or networkx "
            "node-link data with ``format=node-link``",
            "content": {
                "application/json": {
                    "schema": {
                        "anyOf": [
                            {"$ref": "#/components/schemas/TopoMapPublic"},
                            {"$ref": "#/components/schemas/TopoMapNodeLink"},
                        ]
                    }
                }
            },
        }
    },
)
async def read_topomap(
    scene: SceneDep,
    state: StateDep,
    fmt: Annotated[Literal["topofield", "node-link"], Query(alias="format")] = "topofield",
) -> Response:
    """The scene's topometric map (regions, objects, entrances, edges; ``meta.revision``)."""
    data = await state.run(ops.topomap_bytes, scene, fmt)
    return Response(
        data,
        media_type="application/json",
        headers={"ETag": f'"{scene.scene_id}-{scene.revision}-{fmt}"'},
    )


@router.get(
    "/{scene_id}/topomap.png",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}, "description": "Top-down picture"}},
)
async def render_topomap(scene: SceneDep, state: StateDep) -> Response:
    """A top-down picture of the map (occupancy, region boxes, entrances, objects, edges)."""
    return Response(await state.run(ops.topomap_png, scene), media_type="image/png")


@router.get("/{scene_id}/topomap/vertices/{vertex_id}")
async def read_vertex(scene: SceneDep, vertex_id: Annotated[int, Path(ge=0)]) -> VertexPublic:
    """One vertex of the map."""
    return ops.read_vertex(scene, vertex_id)


@router.get("/{scene_id}/topomap/edges/{edge_id}")
async def read_edge(scene: SceneDep, edge_id: Annotated[int, Path(ge=0)]) -> EdgePublic:
    """One edge of the map."""
    return ops.read_edge(scene, edge_id)
