"""``/v1/scenes/{id}/plan``: topometric path planning."""

from __future__ import annotations

from fastapi import Response

from topofield_client.models import PlanRequest, PlanResult
from topofield_service import operations as ops
from topofield_service.deps import SceneDep, StateDep
from topofield_service.routers import read_router

__all__ = ["router"]

router = read_router("plan")


@router.post("/{scene_id}/plan", response_model=PlanResult)
async def plan_route(body: PlanRequest, scene: SceneDep, state: StateDep) -> Response:
    """Plan from a position (x, y[, z]) / vertex id / text to a vertex id / text: the vertex
    route, metric waypoints (each with its predicted region) and the length. A route that
    cannot be planned is a 422 whose ``reason`` says why (``unreachable``,
    ``unknown_target``, ``unknown_start``, ``start_not_free``, ``goal_not_free``)."""
    return await state.run_json(ops.plan_route, scene, body)
