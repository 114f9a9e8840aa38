"""openapi/ is generated from the app: a test fails when the committed files differ."""

from __future__ import annotations

import json
from pathlib import Path

from topofield.topomap.schema import TopoMap
from topofield_service.openapi_export import documents, main

OPENAPI_DIR = Path(__file__).resolve().parents[2] / "openapi"


def test_committed_openapi_matches_the_app() -> None:
    for name, text in documents().items():
        committed = (OPENAPI_DIR / name).read_text()
        assert committed == text, f"openapi/{name} is stale: run `make openapi`"


def test_document_covers_every_route_and_error_shape() -> None:
    doc = json.loads((OPENAPI_DIR / "openapi.json").read_text())
    paths = doc["paths"]
    for path, method in [
        ("/healthz", "get"),
        ("/readyz", "get"),
        ("/v1/scenes", "get"),
        ("/v1/scenes", "post"),
        ("/v1/scenes/{scene_id}", "delete"),
        ("/v1/jobs/{job_id}", "delete"),
        ("/v1/scenes/{scene_id}/regions", "post"),
        ("/v1/scenes/{scene_id}/objects", "post"),
        ("/v1/scenes/{scene_id}/localize", "post"),
        ("/v1/scenes/{scene_id}/topomap", "get"),
        ("/v1/scenes/{scene_id}/topomap/vertices/{vertex_id}", "get"),
        ("/v1/scenes/{scene_id}/topomap/edges/{edge_id}", "get"),
        ("/v1/scenes/{scene_id}/plan", "post"),
        ("/v1/scenes/{scene_id}/frames", "post"),
    ]:
        assert method in paths[path], (path, method)
    # one media type per request body: generators break on two (issue 28)
    for path, media_type in [
        ("/v1/scenes/{scene_id}/localize", "application/json"),
        ("/v1/scenes/{scene_id}/localize/image", "multipart/form-data"),
        ("/v1/scenes/{scene_id}/regions", "application/json"),
        ("/v1/scenes/{scene_id}/regions/npy", "application/x-npy"),
    ]:
        assert set(paths[path]["post"]["requestBody"]["content"]) == {media_type}, path
    regions = paths["/v1/scenes/{scene_id}/regions"]["post"]["responses"]
    assert "application/problem+json" in regions["413"]["content"]
    schemas = doc["components"]["schemas"]
    for ref in ("Problem", "LocalizeRequest", "RegionResult", "PlanResult", "JobPublic"):
        assert ref in schemas
    schema = json.loads((OPENAPI_DIR / "topomap.schema.json").read_text())
    assert schema == TopoMap.json_schema()


def test_check_mode(tmp_path: Path) -> None:
    assert main([str(tmp_path), "--check"]) == 1  # empty dir: stale
    assert main([str(tmp_path)]) == 0
    assert main([str(tmp_path), "--check"]) == 0


def test_every_operation_has_a_stable_readable_id() -> None:
    """operationIds are the handlers' names in lower camel case (generated clients get
    ``planRoute``, not ``plan_route_v1_scenes__scene_id__plan_post``), unique."""
    import re

    doc = json.loads((OPENAPI_DIR / "openapi.json").read_text())
    ids = [op["operationId"] for item in doc["paths"].values() for op in item.values()]
    assert len(ids) == len(set(ids)), sorted(ids)
    assert all(re.fullmatch(r"[a-z]+(?:[A-Z0-9][a-z0-9]*)*", i) for i in ids), ids
    by_route = {
        (path, method): op["operationId"]
        for path, item in doc["paths"].items()
        for method, op in item.items()
    }
    assert by_route[("/v1/scenes/{scene_id}/regions", "post")] == "inferRegions"
    assert by_route[("/v1/scenes/{scene_id}/plan", "post")] == "planRoute"
    assert by_route[("/v1/scenes/{scene_id}/localize", "post")] == "localize"
    assert by_route[("/v1/scenes/{scene_id}/regions.json", "get")] == "readRegionLayout"
    assert by_route[("/v1/scenes/{scene_id}/regions.json", "put")] == "saveRegionLayout"
