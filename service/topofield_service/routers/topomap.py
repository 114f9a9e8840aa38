"""``/v1/scenes/{id}/topomap``: the topometric map, its vertices and edges, a picture; ``.../floors`` and the occupancy grid (one per storey of a building)."""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated, Any, Literal

from fastapi import Path, Query, Request, Response

from topofield.scan.occupancy import OccupancyGrid
from topofield.scene import Scene
from topofield_client.models import EdgePublic, FloorsPublic, OccupancyPublic, VertexPublic
from topofield_service import operations as ops
from topofield_service.deps import SceneDep, StateDep
from topofield_service.etags import CACHE_CONTROL, NOT_MODIFIED, map_tag, matches, not_modified
from topofield_service.problems import ServiceError
from topofield_service.routers import read_router

__all__ = ["router"]

router = read_router("topomap")


def _png(description: str) -> dict[int | str, dict[str, Any]]:
    """The documented answers of a tagged picture: the PNG (``description``), or 304."""
    png = {"image/png": {"schema": {"type": "string", "format": "binary"}}}
    return {200: {"content": png, "description": description}, **NOT_MODIFIED}


async def _tagged(
    request: Request,
    scene: Scene,
    what: str,
    media_type: str,
    body: Callable[[], Awaitable[bytes | str]],
) -> Response:
    """``body()`` with the ``ETag`` of the scene's map for ``what`` (and ``Cache-Control``), or
    304 when the request's ``If-None-Match`` holds that tag (RFC 9110 13.1.2): the body is only
    made when it is sent."""
    tag = map_tag(scene, what)
    if matches(request, tag):
        return not_modified(tag)
    return Response(
        await body(), media_type=media_type, headers={"ETag": tag, "Cache-Control": CACHE_CONTROL}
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
    return await _tagged(
        request, scene, fmt, "application/json", lambda: state.run(ops.topomap_bytes, scene, fmt)
    )


FloorParam = Annotated[
    int | None,
    Query(
        ge=0,
        description="A building's storey (0 the lowest, the ``floor`` of vertices and "
        "waypoints); omitted: the lowest storey's grid, every storey's vertices in the picture",
    ),
]


@router.get("/{scene_id}/topomap.png", response_class=Response, responses=_png("Top-down picture"))
async def render_topomap(
    scene: SceneDep, state: StateDep, request: Request, floor: FloorParam = None
) -> Response:
    """A top-down picture of the map (occupancy, region boxes, entrances, objects, edges);
    ``?floor=k``: storey k only, over its own grid. Carries an ``ETag`` (``If-None-Match`` ->
    304)."""
    if floor is not None:
        ops.storey_grid(scene, floor)  # 404 before the tag for a storey the scene lacks
    return await _tagged(
        request,
        scene,
        "png" if floor is None else f"png.floor{floor}",
        "image/png",
        lambda: state.run(ops.topomap_png, scene, floor),
    )


@router.get("/{scene_id}/floors")
async def read_floors(scene: SceneDep) -> FloorsPublic:
    """The scene's storeys, bottom up ("floor 1" the lowest: the names text goals take), each
    with its height band, floor vertex and region vertices, and the stairs between them. A
    scene of one storey (or built before floors) answers one floor and no stairs."""
    return ops.floors_public(scene)


def _occupancy(scene: Scene, floor: int | None) -> OccupancyGrid:
    if floor is not None:
        grid: OccupancyGrid = ops.storey_grid(scene, floor)
        return grid
    if scene.occupancy is None:
        raise ServiceError(
            f"scene {scene.scene_id} has no occupancy grid", status=404, slug="not-found"
        )
    return scene.occupancy


@router.get("/{scene_id}/occupancy", response_model=OccupancyPublic, responses=NOT_MODIFIED)
async def read_occupancy(scene: SceneDep, request: Request, floor: FloorParam = None) -> Response:
    """Where the occupancy image lies in the world: cell size (metres), the world x, y of
    the lower-left corner of cell (0, 0), width and height in cells, the storey and its floor
    height. Row 0 of the image is the lowest y (flip it to draw north up). A building has one
    grid per storey (``?floor=k``; Nav2's map per floor)."""
    meta = _occupancy(scene, floor).meta()
    k = 0 if floor is None else floor

    async def document() -> str:
        return OccupancyPublic(
            resolution=float(meta["resolution"]),
            origin=[float(v) for v in meta["origin"]],
            width=int(meta["width"]),
            height=int(meta["height"]),
            encoding=str(meta.get("encoding", "")),
            floor=k,
            floor_z=ops.floor_height(scene, k),
        ).model_dump_json()

    what = "occupancy" if floor is None else f"occupancy.floor{floor}"
    return await _tagged(request, scene, what, "application/json", document)


@router.get(
    "/{scene_id}/occupancy.png",
    response_class=Response,
    responses=_png("The occupancy grid as an image"),
)
async def read_occupancy_png(
    scene: SceneDep, state: StateDep, request: Request, floor: FloorParam = None
) -> Response:
    """The occupancy grid as a greyscale PNG: 255 free, 0 occupied, 128 unknown; row 0 = the
    lowest y (``GET .../occupancy`` says where it lies); ``?floor=k``: a building's storey k.
    Carries an ``ETag``."""
    grid = _occupancy(scene, floor)
    what = "occupancy.png" if floor is None else f"occupancy.floor{floor}.png"
    return await _tagged(request, scene, what, "image/png", lambda: state.run(grid.to_png_bytes))


@router.get("/{scene_id}/topomap/vertices/{vertex_id}")
async def read_vertex(scene: SceneDep, vertex_id: Annotated[int, Path(ge=0)]) -> VertexPublic:
    """One vertex of the map."""
    return ops.read_vertex(scene, vertex_id)


@router.get("/{scene_id}/topomap/edges/{edge_id}")
async def read_edge(scene: SceneDep, edge_id: Annotated[int, Path(ge=0)]) -> EdgePublic:
    """One edge of the map."""
    return ops.read_edge(scene, edge_id)
