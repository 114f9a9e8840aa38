"""``/v1/scenes/{id}/topomap``: the topometric map, its vertices and edges, a picture."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query, Request, Response

from topofield.scan.occupancy import OccupancyGrid
from topofield.scene import Scene
from topofield_client.models import EdgePublic, OccupancyPublic, VertexPublic
from topofield_service import operations as ops
from topofield_service.deps import ReadAuth, SceneDep, StateDep
from topofield_service.etags import CACHE_CONTROL, NOT_MODIFIED, map_tag, matches, not_modified
from topofield_service.problems import PROBLEM_RESPONSES, ServiceError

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
        },
        **NOT_MODIFIED,
    },
)
async def read_topomap(
    scene: SceneDep,
    state: StateDep,
    request: Request,
    fmt: Annotated[Literal["topofield", "node-link"], Query(alias="format")] = "topofield",
) -> Response:
    """The scene's topometric map (regions, objects, entrances, edges; ``meta.revision``).
    Carries an ``ETag``; send it back in ``If-None-Match`` to get 304 while it is current."""
    tag = map_tag(scene, fmt)
    if matches(request, tag):
        return not_modified(tag)
    data = await state.run(ops.topomap_bytes, scene, fmt)
    return Response(
        data, media_type="application/json", headers={"ETag": tag, "Cache-Control": CACHE_CONTROL}
    )


@router.get(
    "/{scene_id}/topomap.png",
    response_class=Response,
    responses={
        200: {
            "content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
            "description": "Top-down picture",
        },
        **NOT_MODIFIED,
    },
)
async def render_topomap(scene: SceneDep, state: StateDep, request: Request) -> Response:
    """A top-down picture of the map (occupancy, region boxes, entrances, objects, edges).
    Carries an ``ETag`` (``If-None-Match`` -> 304)."""
    tag = map_tag(scene, "png")
    if matches(request, tag):
        return not_modified(tag)
    data = await state.run(ops.topomap_png, scene)
    return Response(
        data, media_type="image/png", headers={"ETag": tag, "Cache-Control": CACHE_CONTROL}
    )


def _occupancy(scene: Scene) -> OccupancyGrid:
    if scene.occupancy is None:
        raise ServiceError(
            f"scene {scene.scene_id} has no occupancy grid", status=404, slug="not-found"
        )
    return scene.occupancy


@router.get("/{scene_id}/occupancy", response_model=OccupancyPublic, responses=NOT_MODIFIED)
async def read_occupancy(scene: SceneDep, request: Request) -> Response:
    """Where the occupancy image lies in the world: cell size (metres), the world x, y of
    the lower-left corner of cell (0, 0), width and height in cells. Row 0 of the image is the
    lowest y (flip it to draw north up)."""
    grid = _occupancy(scene)
    meta = grid.meta()
    body = OccupancyPublic(
        resolution=float(meta["resolution"]),
        origin=[float(v) for v in meta["origin"]],
        width=int(meta["width"]),
        height=int(meta["height"]),
        encoding=str(meta.get("encoding", "")),
    )
    tag = map_tag(scene, "occupancy")
    if matches(request, tag):
        return not_modified(tag)
    return Response(
        body.model_dump_json(),
        media_type="application/json",
        headers={"ETag": tag, "Cache-Control": CACHE_CONTROL},
    )


@router.get(
    "/{scene_id}/occupancy.png",
    response_class=Response,
    responses={
        200: {
            "content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
            "description": "The occupancy grid as an image",
        },
        **NOT_MODIFIED,
    },
)
async def read_occupancy_png(scene: SceneDep, state: StateDep, request: Request) -> Response:
    """The occupancy grid as a greyscale PNG: 255 free, 0 occupied, 128 unknown; row 0 = the
    lowest y (``GET .../occupancy`` says where it lies). Carries an ``ETag``."""
    grid = _occupancy(scene)
    tag = map_tag(scene, "occupancy.png")
    if matches(request, tag):
        return not_modified(tag)
    data = await state.run(grid.to_png_bytes)
    return Response(
        data, media_type="image/png", headers={"ETag": tag, "Cache-Control": CACHE_CONTROL}
    )


@router.get("/{scene_id}/topomap/vertices/{vertex_id}")
async def read_vertex(scene: SceneDep, vertex_id: Annotated[int, Path(ge=0)]) -> VertexPublic:
    """One vertex of the map."""
    return ops.read_vertex(scene, vertex_id)


@router.get("/{scene_id}/topomap/edges/{edge_id}")
async def read_edge(scene: SceneDep, edge_id: Annotated[int, Path(ge=0)]) -> EdgePublic:
    """One edge of the map."""
    return ops.read_edge(scene, edge_id)
