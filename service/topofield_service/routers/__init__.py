"""One APIRouter per resource: scenes, jobs, queries (regions, objects, localize), topomap,
plan, frames."""

from __future__ import annotations

from fastapi import APIRouter

from topofield_service.deps import ReadAuth
from topofield_service.problems import PROBLEM_RESPONSES

__all__ = ["read_router"]


def read_router(tag: str, prefix: str = "/v1/scenes") -> APIRouter:
    """The router of a resource's read endpoints: under ``prefix``, tagged ``tag``, the problem
    responses documented and the read token (``ReadAuth``) checked on every route."""
    return APIRouter(
        prefix=prefix, tags=[tag], responses=PROBLEM_RESPONSES, dependencies=[ReadAuth]
    )
