"""One media type per documented operation (issue 28): ``POST .../localize/image`` takes a
multipart image, ``POST .../regions/npy`` a ``.npy`` array, each refusing anything else with a
415 problem; ``.../localize`` and ``.../regions`` still take the multipart and ``.npy`` bodies
existing clients send them, though the document lists JSON only there."""

from __future__ import annotations

import io
import json
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.service.test_http import assert_problem

NPY = "application/x-npy"
POINTS = [[1.0, 1.0, 1.0], [2.0, 1.5, 0.5], [1e3, 1e3, 1.0]]


@pytest.fixture(scope="module")
def view_png(small_scan_dir: Path) -> bytes:
    return (small_scan_dir / "rgb" / "000001.png").read_bytes()


def _npy(points: list[list[float]]) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(points, dtype="<f8"), allow_pickle=False)
    return buf.getvalue()


def test_localize_image_answers_as_the_multipart_localize(
    http: httpx.Client, view_png: bytes
) -> None:
    files, data = {"image": ("view.png", view_png, "image/png")}, {"top_k": "8"}
    new = http.post("/v1/scenes/small/localize/image", files=files, data=data)
    old = http.post("/v1/scenes/small/localize", files=files, data=data)
    assert new.status_code == 200 and old.status_code == 200, (new.text, old.text)
    assert new.json() == old.json() and new.json()["kind"] == "image"


@pytest.mark.parametrize(
    "headers",
    [{"content-type": "application/json"}, {"content-type": "image/png"}, {}],
)
def test_localize_image_refuses_other_bodies(
    http: httpx.Client, view_png: bytes, headers: dict[str, str]
) -> None:
    body = json.dumps({"text": "sink"}).encode() if headers.get("content-type") else view_png
    r = http.post("/v1/scenes/small/localize/image", content=body, headers=headers)
    assert "multipart/form-data" in assert_problem(r, 415)["detail"]


def test_localize_points_multipart_callers_to_the_image_route(http: httpx.Client) -> None:
    r = http.post("/v1/scenes/small/localize", content=b"x", headers={"content-type": "image/png"})
    assert ".../localize/image" in assert_problem(r, 415)["detail"]


def test_regions_npy_answers_as_regions(http: httpx.Client) -> None:
    want = http.post("/v1/scenes/small/regions", json={"points": POINTS}).json()
    r = http.post(
        "/v1/scenes/small/regions/npy", content=_npy(POINTS), headers={"content-type": NPY}
    )
    assert r.status_code == 200 and r.headers["content-type"] == "application/json", r.text
    assert r.json() == want
    r = http.post(
        "/v1/scenes/small/regions/npy",
        content=_npy(POINTS),
        headers={"content-type": NPY, "accept": NPY},
    )
    assert r.status_code == 200 and r.headers["content-type"] == NPY, r.text
    ans = np.load(io.BytesIO(r.content), allow_pickle=False)
    assert ans["index"].tolist() == want["index"]
    assert json.loads(r.headers["x-region-labels"]) == want["labels"]


@pytest.mark.parametrize("ctype", ["application/json", "application/octet-stream", None])
def test_regions_npy_refuses_other_bodies(http: httpx.Client, ctype: str | None) -> None:
    headers = {"content-type": ctype} if ctype else {}
    body = json.dumps({"points": POINTS}).encode() if ctype == "application/json" else _npy(POINTS)
    r = http.post("/v1/scenes/small/regions/npy", content=body, headers=headers)
    assert NPY in assert_problem(r, 415)["detail"]


def test_regions_npy_refuses_a_bad_array_with_422(http: httpx.Client) -> None:
    buf = io.BytesIO()
    np.save(buf, np.zeros((4, 2)), allow_pickle=False)
    r = http.post(
        "/v1/scenes/small/regions/npy", content=buf.getvalue(), headers={"content-type": NPY}
    )
    assert "(N, 3)" in assert_problem(r, 422)["detail"]
