"""Region queries with the points as a ``.npy`` array (``Content-Type: application/x-npy``) and
the answer as one (``Accept: application/x-npy``), against the live service: the same answers
as JSON, and every bad array refused with a problem before its data is used (issue 28)."""

from __future__ import annotations

import io
import json

import httpx
import numpy as np
import pytest

from tests.service.live import MAX_POINTS, Live

NPY = "application/x-npy"


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


@pytest.fixture(scope="module")
def points(live: Live) -> np.ndarray:
    tm = live.state.registry.get("small").topomap
    lo = np.min([r.bbox_min for r in tm.regions()], axis=0) - 1.0
    hi = np.max([r.bbox_max for r in tm.regions()], axis=0) + 1.0
    rng = np.random.default_rng(3)
    return rng.uniform(lo, hi, size=(300, 3))  # inside rooms, in walls, outside


def test_npy_points_answer_as_json_points_do(http: httpx.Client, points: np.ndarray) -> None:
    want = http.post("/v1/scenes/small/regions", json={"points": points.tolist()}).json()
    for dtype in ("<f8", "<f4", ">f8"):
        pts = points.astype(dtype)
        r = http.post("/v1/scenes/small/regions", content=_npy(pts), headers={"Content-Type": NPY})
        assert r.status_code == 200 and r.headers["content-type"] == "application/json", r.text
        got = r.json()
        if dtype == "<f4":  # float32 moves points by < 1e-6 m: only boundary points may differ
            same = np.mean(np.array(got["index"]) == np.array(want["index"]))
            assert same >= 0.99, same
            continue
        assert got == want


def test_npy_answer_matches_the_json_answer(http: httpx.Client, points: np.ndarray) -> None:
    want = http.post("/v1/scenes/small/regions", json={"points": points.tolist()}).json()
    for body, ctype in ((_npy(points), NPY), (json.dumps({"points": points.tolist()}), None)):
        headers = {"Accept": NPY, **({"Content-Type": ctype} if ctype else {})}
        r = http.post("/v1/scenes/small/regions", content=body, headers=headers)
        assert r.status_code == 200 and r.headers["content-type"] == NPY, r.text
        ans = np.load(io.BytesIO(r.content), allow_pickle=False)
        assert ans.dtype.names == ("index", "confidence", "vertex") and len(ans) == len(points)
        assert json.loads(r.headers["x-region-labels"]) == want["labels"]
        assert int(r.headers["x-scene-revision"]) == want["revision"]
        assert ans["index"].tolist() == want["index"]
        vertex = [-1 if v is None else v for v in want["vertex"]]
        assert ans["vertex"].tolist() == vertex
        # float32 of the JSON's 5-decimal confidences
        assert np.allclose(ans["confidence"], want["confidence"], atol=1e-5)
    assert (ans["index"] == -1).any() and (ans["index"] >= 0).any()  # both kinds of answer


def test_json_stays_the_default(http: httpx.Client, points: np.ndarray) -> None:
    for accept in (None, "application/json", f"application/json, {NPY};q=0.5", "*/*"):
        headers = {"Content-Type": NPY, **({"Accept": accept} if accept else {})}
        r = http.post("/v1/scenes/small/regions", content=_npy(points[:3]), headers=headers)
        assert r.headers["content-type"] == "application/json", accept


def _header_only(shape: tuple[int, ...], dtype: str = "<f8", fortran: bool = False) -> bytes:
    """A .npy header (version 1.0) that promises ``shape`` with no data behind it."""
    from numpy.lib import format as npy

    buf = io.BytesIO()
    npy.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": fortran, "shape": shape})
    return buf.getvalue()


@pytest.mark.parametrize(
    ("body", "status", "says"),
    [
        (b"not an array", 422, "not a .npy array"),
        (_npy(np.zeros((4, 2))), 422, "(N, 3)"),
        (_npy(np.zeros((4, 3), dtype=np.int64)), 422, "float32 or float64"),
        (_npy(np.asfortranarray(np.zeros((4, 3)))), 422, "C order"),
        (_npy(np.zeros((0, 3))), 422, "at least one point"),
        (_npy(np.array([[0.0, np.nan, 1.0]])), 422, "finite"),
        (_npy(np.array([[1e9, 0.0, 1.0]])), 422, "within"),
        (_npy(np.zeros((4, 3)))[:-8], 422, "header says"),
        (_npy(np.zeros((4, 3))) + b"\0" * 8, 422, "header says"),
        # a header that promises far more points than allowed: refused from the header alone
        (_header_only((10**9, 3)), 413, "too many points"),
        (_header_only((MAX_POINTS + 1, 3)), 413, "too many points"),
    ],
)
def test_bad_arrays_are_problems(http: httpx.Client, body: bytes, status: int, says: str) -> None:
    r = http.post("/v1/scenes/small/regions", content=body, headers={"Content-Type": NPY})
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    assert says in r.json()["detail"], r.json()


def test_object_arrays_are_never_unpickled(http: httpx.Client) -> None:
    buf = io.BytesIO()
    np.save(buf, np.array([[0, 1, 2]], dtype=object), allow_pickle=True)
    r = http.post("/v1/scenes/small/regions", content=buf.getvalue(), headers={"Content-Type": NPY})
    assert r.status_code == 422 and "float32 or float64" in r.json()["detail"]


def test_the_clients_send_and_read_arrays(live: Live, points: np.ndarray) -> None:
    import asyncio

    from topofield_client import AsyncTopoFieldClient, TopoFieldClient

    with TopoFieldClient(live.base_url, timeout=60) as c:
        want = c.regions("small", points)
        got = c.regions_npy("small", points)
        got32 = c.regions_npy("small", points.astype(np.float32))

    async def run() -> object:
        async with AsyncTopoFieldClient(live.base_url, timeout=60) as a:
            return await a.regions_npy("small", points.tolist())

    agot = asyncio.run(run())
    for g in (got, agot):
        assert g.index.tolist() == want.index and g.labels == want.labels  # type: ignore[attr-defined]
        assert g.region == want.region and g.revision == want.revision  # type: ignore[attr-defined]
    assert got.index.dtype == np.int32 and got.confidence.dtype == np.float32
    assert np.mean(got32.index == got.index) >= 0.99
