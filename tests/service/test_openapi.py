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
    localize = paths["/v1/scenes/{scene_id}/localize"]["post"]["requestBody"]["content"]
    assert set(localize) == {"application/json", "multipart/form-data"}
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
