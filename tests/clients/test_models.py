"""The wire models: the topomap mirror matches the core's document; requests refuse what the
service refuses; errors map to their classes."""

from __future__ import annotations

from typing import Any

import pytest
from pydantic import BaseModel, ValidationError

from topofield.topomap.schema import TopoMap
from topofield_client import errors
from topofield_client.models import (
    EdgePublic,
    LocalizeRequest,
    PlanRequest,
    RegionQuery,
    RobotPose,
    SceneCreate,
    TopoMapPublic,
    ValidationPublic,
    VertexPublic,
)


def _props(model: type[BaseModel]) -> set[str]:
    return set(model.model_json_schema(by_alias=True)["properties"])


@pytest.mark.parametrize(
    ("mirror", "core"),
    [
        (VertexPublic, "Vertex"),
        (EdgePublic, "Edge"),
        (ValidationPublic, "Validation"),
        (TopoMapPublic, None),
    ],
)
def test_topomap_mirror_has_the_core_fields(mirror: type[BaseModel], core: str | None) -> None:
    schema = TopoMap.json_schema()
    core_schema = schema["$defs"][core] if core else schema
    assert _props(mirror) == set(core_schema["properties"])


def test_a_real_map_parses(scene_store: Any) -> None:
    doc = TopoMap.load(scene_store / "small" / "topomap.json").to_dict()
    tm = TopoMapPublic.model_validate(doc)
    assert [v.id for v in tm.vertices] == [v["id"] for v in doc["vertices"]]
    assert tm.vertices[0].model_dump()["class"] == doc["vertices"][0]["class"]
    assert tm.meta.revision == doc["meta"]["revision"]


ONE_OF_TEXT_IMAGE = "give exactly one of text and image_base64"
ONE_OF_POSE = "give exactly one of position and pose"


@pytest.mark.parametrize(
    ("model", "data", "why"),
    [  # why: the field pydantic names (loc, then its message) or the model's own words
        (RegionQuery, {"points": [[float("nan"), 0, 0]]}, r"points\.0\.0\n.*finite number"),
        (RegionQuery, {"points": [[float("inf"), 0, 0]]}, r"points\.0\.0\n.*finite number"),
        (RegionQuery, {"points": [[0, 0]]}, r"points\.0\n.*at least 3 items"),
        (RegionQuery, {"points": []}, r"points\n.*at least 1 item"),
        (LocalizeRequest, {}, ONE_OF_TEXT_IMAGE),
        (LocalizeRequest, {"text": "a", "image_base64": "AAAA"}, ONE_OF_TEXT_IMAGE),
        (LocalizeRequest, {"text": ""}, r"text\n.*at least 1 character"),
        (
            PlanRequest,
            {"start": [0, 0, 0], "goal": -1},
            r"goal\.[^\n]*int[^\n]*\n.*greater than or equal to 0",
        ),
        (PlanRequest, {"start": True, "goal": 1}, r"start\.list\[constrained-float\]\n"),
        (PlanRequest, {"start": [0, 0, 0], "goal": 1.5}, r"goal\.[^\n]*int[^\n]*\n.*valid integer"),
        (
            SceneCreate,
            {"scene_id": "a"},
            "give exactly one of scan_path, synthetic, scan_id and live",
        ),
        (SceneCreate, {"scene_id": "a/b", "synthetic": {}}, r"scene_id\n.*should match pattern"),
        (RobotPose, {}, ONE_OF_POSE),
        (RobotPose, {"position": [0, 0, 0], "pose": [0] * 16}, ONE_OF_POSE),
    ],
)
def test_requests_refuse_bad_input(model: type[BaseModel], data: dict[str, Any], why: str) -> None:
    with pytest.raises(ValidationError, match=why):
        model.model_validate(data)


def test_plan_request_accepts_each_kind() -> None:
    assert PlanRequest(start=[1, 2], goal="kitchen").start == [1.0, 2.0]
    assert PlanRequest(start=3, goal=4).start == 3
    assert PlanRequest(start="the sofa", goal=0).start == "the sofa"


@pytest.mark.parametrize(
    ("status", "body", "cls"),
    [
        (404, {"title": "Not found", "status": 404, "detail": "no scene"}, errors.NotFoundError),
        (409, {"title": "Conflict", "status": 409}, errors.ConflictError),
        (413, {"title": "Too large", "status": 413}, errors.PayloadTooLargeError),
        (
            422,
            {"title": "Invalid", "status": 422, "reason": "unreachable"},
            errors.PlanningFailedError,
        ),
        (422, {"title": "Invalid", "status": 422}, errors.InvalidInputError),
        (401, {"title": "Unauthorized", "status": 401}, errors.UnauthorizedError),
        (403, {"title": "Forbidden", "status": 403}, errors.ForbiddenError),
        (502, "<html>bad gateway</html>", errors.ServerError),
    ],
)
def test_error_for(status: int, body: Any, cls: type[Exception]) -> None:
    err = errors.error_for(status, body, "Error")
    assert type(err) is cls and err.status == status
    assert isinstance(err, errors.TopoFieldAPIError)
