"""Multipart form fields carry text, not JSON types (RFC 7578): the schema of the multipart
localize lists the two spellings of ``heatmap`` the server takes, and the server refuses
every other one (issue 24 item 13: schemathesis sent ``heatmap="0"``, invalid by a boolean
schema, and it was accepted)."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from tests.service.test_http import assert_problem


@pytest.fixture(scope="module")
def view_png(small_scan_dir: Path) -> bytes:
    return (small_scan_dir / "rgb" / "000001.png").read_bytes()


def test_multipart_heatmap_schema_lists_its_spellings(http: httpx.Client) -> None:
    doc = http.get("/openapi.json").json()
    body = doc["paths"]["/v1/scenes/{scene_id}/localize/image"]["post"]["requestBody"]
    heatmap = body["content"]["multipart/form-data"]["schema"]["properties"]["heatmap"]
    assert heatmap == {"type": "string", "enum": ["true", "false"], "default": "false"}


@pytest.mark.parametrize("value", ["0", "1", "yes", "TRUE", " false", ""])
def test_multipart_heatmap_other_spellings_are_refused(
    http: httpx.Client, view_png: bytes, value: str
) -> None:
    r = http.post(
        "/v1/scenes/small/localize",
        files={"image": ("view.png", view_png, "image/png")},
        data={"heatmap": value, "top_k": "8"},
    )
    assert "heatmap" in assert_problem(r, 422)["detail"]


def test_multipart_heatmap_true_and_false(http: httpx.Client, view_png: bytes) -> None:
    def post(value: str) -> dict:
        r = http.post(
            "/v1/scenes/small/localize",
            files={"image": ("view.png", view_png, "image/png")},
            data={"heatmap": value, "top_k": "8"},
        )
        assert r.status_code == 200, r.text
        return r.json()

    assert post("true")["heatmap"] is not None
    assert post("false")["heatmap"] is None
