"""``/v1/scenes/{id}/plan``: topometric path planning."""

from __future__ import annotations

from fastapi import APIRouter, Response

from topofield_client.models import PlanRequest, PlanResult
from topofield_service import operations as ops
from topofield_service.deps import ReadAuth, SceneDep, StateDep
from topofield_service.problems import PROBLEM_RESPONSES

__all__ = ["router"]

router = APIRouter(
    prefix="/v1/scenes", tags=["plan"], responses=PROBLEM_RESPONSES, dependencies=[ReadAuth]
)


@router.post("/{scene_id}/plan", response_model=PlanResult)
async def plan_route(body: PlanRequest, scene: SceneDep, state: StateDep) -> Response:
    """Plan from a position (x, y[, z]) / vertex id / text to a vertex id / text: the vertex
    route, metric waypoints (each with its predicted region) and the length. A route that
    cannot be planned is a 422 whose ``reason`` says why (``unreachable``,
    ``unknown_target``, ``unknown_start``, ``start_not_free``, ``goal_not_free``)."""
    return await state.run_json(ops.plan_route, scene, body)
