"""``/v1/scenes/{id}/topomap``: the topometric map, its vertices and edges, a picture."""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated, Any, Literal

from fastapi import Path, Query, Request, Response

from topofield.scan.occupancy import OccupancyGrid
from topofield.scene import Scene
from topofield_client.models import EdgePublic, OccupancyPublic, VertexPublic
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


@router.get("/{scene_id}/topomap.png", response_class=Response, responses=_png("Top-down picture"))
async def render_topomap(scene: SceneDep, state: StateDep, request: Request) -> Response:
    """A top-down picture of the map (occupancy, region boxes, entrances, objects, edges).
    Carries an ``ETag`` (``If-None-Match`` -> 304)."""
    return await _tagged(
        request, scene, "png", "image/png", lambda: state.run(ops.topomap_png, scene)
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
    meta = _occupancy(scene).meta()

    async def document() -> str:
        return OccupancyPublic(
            resolution=float(meta["resolution"]),
            origin=[float(v) for v in meta["origin"]],
            width=int(meta["width"]),
            height=int(meta["height"]),
            encoding=str(meta.get("encoding", "")),
        ).model_dump_json()

    return await _tagged(request, scene, "occupancy", "application/json", document)


@router.get(
    "/{scene_id}/occupancy.png",
    response_class=Response,
    responses=_png("The occupancy grid as an image"),
)
async def read_occupancy_png(scene: SceneDep, state: StateDep, request: Request) -> Response:
    """The occupancy grid as a greyscale PNG: 255 free, 0 occupied, 128 unknown; row 0 = the
    lowest y (``GET .../occupancy`` says where it lies). Carries an ``ETag``."""
    grid = _occupancy(scene)
    return await _tagged(
        request, scene, "occupancy.png", "image/png", lambda: state.run(grid.to_png_bytes)
    )


@router.get("/{scene_id}/topomap/vertices/{vertex_id}")
async def read_vertex(scene: SceneDep, vertex_id: Annotated[int, Path(ge=0)]) -> VertexPublic:
    """One vertex of the map."""
    return ops.read_vertex(scene, vertex_id)


@router.get("/{scene_id}/topomap/edges/{edge_id}")
async def read_edge(scene: SceneDep, edge_id: Annotated[int, Path(ge=0)]) -> EdgePublic:
    """One edge of the map."""
    return ops.read_edge(scene, edge_id)
