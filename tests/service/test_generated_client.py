"""The contract as code generators read it (issue 28): a client generated from
``openapi/openapi.json`` with openapi-python-client (the README's command, with
``openapi/openapi-python-client.yaml``) generates without a warning, every module of it
imports, and its localize (text and image), create scene, regions (JSON and ``.npy``), plan
and PNG calls work against the live service with the answers the plain HTTP calls get. A
second reader, openapi-spec-validator, finds the document valid OpenAPI 3.1.

The generator runs once per module (~10 s); it writes into a temporary folder only.
"""

from __future__ import annotations

import base64
import importlib
import io
import json
import os
import pkgutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import httpx
import numpy as np
import pytest

from tests.service.live import Live, find_plannable, wait_until

pytest.importorskip("openapi_python_client", reason="openapi-python-client (dev extra)")

ROOT = Path(__file__).resolve().parents[2]
OPENAPI = ROOT / "openapi" / "openapi.json"
CONFIG = ROOT / "openapi" / "openapi-python-client.yaml"
PACKAGE = "topofield_generated"
"""The generated package's import name (unique: it is removed from ``sys.modules`` after)."""
BINARY = {"application/x-npy", "application/octet-stream"}
TINY = {"seed": 1, "rooms": 4, "frames": 12, "width": 64, "height": 48}


def generate(out: Path, config: Path | None) -> subprocess.CompletedProcess[str]:
    """Run the generator (its CLI, as users do) on the committed document into ``out``."""
    cmd = [sys.executable, "-m", "openapi_python_client", "generate", "--path", str(OPENAPI)]
    cmd += ["--output-path", str(out), "--meta", "none"]
    if config is not None:
        cmd += ["--config", str(config)]
    # its post-hooks (ruff) are found on PATH: the venv's
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, check=False)


@pytest.fixture(scope="module")
def gen(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ModuleType, str]]:
    """The generated package, imported, and the generator's output."""
    out = tmp_path_factory.mktemp("generated")
    run = generate(out / PACKAGE, CONFIG)
    output = run.stdout + run.stderr
    assert run.returncode == 0, output
    sys.path.insert(0, str(out))
    try:
        yield importlib.import_module(PACKAGE), output
    finally:
        sys.path.remove(str(out))
        for name in [m for m in sys.modules if m == PACKAGE or m.startswith(PACKAGE + ".")]:
            del sys.modules[name]


def mod(name: str) -> Any:
    """A module of the generated package (``api.queries.localize``, ``models``, ...)."""
    return importlib.import_module(f"{PACKAGE}.{name}")


@pytest.fixture(scope="module")
def client(gen: tuple[ModuleType, str], live: Live) -> Iterator[Any]:
    """The generated client of the live service (which has no token: any bearer passes)."""
    with mod("client").AuthenticatedClient(base_url=live.base_url, token="t", timeout=60) as c:
        yield c


@pytest.fixture(scope="module")
def view_png(small_scan_dir: Path) -> bytes:
    return (small_scan_dir / "rgb" / "000001.png").read_bytes()


def test_the_client_generates_without_warnings_and_every_module_imports(
    gen: tuple[ModuleType, str],
) -> None:
    package, output = gen
    assert "Warning" not in output and "Unable" not in output, output
    failed, names = {}, []
    for info in pkgutil.walk_packages(package.__path__, f"{PACKAGE}."):
        names.append(info.name)
        try:
            importlib.import_module(info.name)
        except Exception as e:  # every failure is reported at once
            failed[info.name] = f"{type(e).__name__}: {e}"
    assert not failed, failed
    # the operations the issue names, and one module per operation of the document
    ops = sum(len(item) for item in json.loads(OPENAPI.read_text())["paths"].values())
    api = [n for n in names if n.startswith(f"{PACKAGE}.api.") and n.count(".") == 3]
    assert len(api) == ops, (len(api), ops)
    for name in ("queries.localize", "queries.localize_image", "queries.infer_regions_npy"):
        assert f"{PACKAGE}.api.{name}" in names


def test_the_generated_models_keep_every_field(gen: tuple[ModuleType, str]) -> None:
    """Plain objects, not a oneOf beside properties (the generator kept only a branch's)."""
    models = mod("models")
    want = {
        "LocalizeRequest": {"text", "image_base64", "top_k", "heatmap"},
        "SceneCreate": {"scene_id", "scan_path", "synthetic", "scan_id", "build", "replace"},
        "RobotPose": {"position", "pose", "stamp"},
    }
    for name, fields in want.items():
        cls = getattr(models, name)
        assert fields <= set(cls.__annotations__), (name, cls.__annotations__)


def test_the_bare_generator_still_imports_everything(tmp_path: Path) -> None:
    """Without our config the generator only leaves out the binary media types it cannot
    read (the PNG answers, the .npy body): what it does generate imports."""
    run = generate(tmp_path / "bare_generated", None)
    output = run.stdout + run.stderr
    assert run.returncode == 0, output
    warned = [line for line in output.splitlines() if line.startswith("WARNING parsing")]
    assert len(warned) == 3, output
    assert all(("image/png" in o) or ("x-npy" in o) for o in output.split("WARNING")[1:]), output
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            "import importlib, pkgutil, sys; sys.path.insert(0, sys.argv[1]);"
            "p = importlib.import_module('bare_generated');"
            "[importlib.import_module(m.name) for m in pkgutil.walk_packages(p.__path__, 'bare_generated.')]",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr


def test_localize_text(client: Any, http: httpx.Client, topomap_doc: dict[str, Any]) -> None:
    text = next(v["class"] for v in topomap_doc["vertices"] if v["node_type"] == "object")
    body = mod("models").LocalizeRequest(text=text, top_k=16, heatmap=True)
    r = mod("api.queries.localize").sync_detailed("small", client=client, body=body)
    assert r.status_code == 200, r.content
    want = http.post("/v1/scenes/small/localize", json={"text": text, "top_k": 16, "heatmap": True})
    assert r.parsed.to_dict() == want.json()
    assert r.parsed.kind.value == "text" and len(r.parsed.points) == 16


def test_localize_with_both_text_and_image_is_the_same_422(client: Any, view_png: bytes) -> None:
    body = mod("models").LocalizeRequest(
        text="sink", image_base64=base64.b64encode(view_png).decode()
    )
    r = mod("api.queries.localize").sync_detailed("small", client=client, body=body)
    assert r.status_code == 422 and "exactly one of text and image_base64" in r.parsed.detail


def test_localize_image_upload(client: Any, http: httpx.Client, view_png: bytes) -> None:
    types, models = mod("types"), mod("models")
    image = types.File(payload=io.BytesIO(view_png), file_name="view.png", mime_type="image/png")
    body = models.LocalizeImageBody(
        image=image, top_k=8, heatmap=models.LocalizeImageBodyHeatmap.TRUE
    )
    r = mod("api.queries.localize_image").sync_detailed("small", client=client, body=body)
    assert r.status_code == 200, r.content
    want = http.post(
        "/v1/scenes/small/localize",
        json={"image_base64": base64.b64encode(view_png).decode(), "top_k": 8, "heatmap": True},
    )
    assert r.parsed.to_dict() == want.json()
    assert r.parsed.kind.value == "image" and r.parsed.heatmap is not None


def test_regions_json_and_npy(client: Any, http: httpx.Client, topomap_doc: dict[str, Any]) -> None:
    points = [v["bbox_center"] for v in topomap_doc["vertices"] if v["node_type"] == "region"]
    points.append([1e3, 1e3, 1.0])  # beyond the scan: in no region
    want = http.post("/v1/scenes/small/regions", json={"points": points}).json()
    body = mod("models").RegionQuery(points=points)
    r = mod("api.queries.infer_regions").sync_detailed("small", client=client, body=body)
    assert r.status_code == 200, r.content
    assert r.parsed.to_dict() == want
    assert r.parsed.index[-1] == -1 and r.parsed.region[-1] is None
    buf = io.BytesIO()
    np.save(buf, np.asarray(points, dtype="<f8"), allow_pickle=False)
    buf.seek(0)
    npy = mod("types").File(payload=buf, file_name="points.npy")
    r = mod("api.queries.infer_regions_npy").sync_detailed("small", client=client, body=npy)
    assert r.status_code == 200, r.content
    assert r.parsed.to_dict() == want


def test_plan(client: Any, http: httpx.Client, live: Live) -> None:
    start, _, goal = find_plannable(live.state.registry.get("small"))
    want = http.post("/v1/scenes/small/plan", json={"start": start, "goal": goal}).json()
    body = mod("models").PlanRequest(start=start, goal=goal)
    r = mod("api.plan.plan_route").sync_detailed("small", client=client, body=body)
    assert r.status_code == 200, r.content
    assert r.parsed.to_dict() == want
    assert [s.id for s in r.parsed.route] == [s["id"] for s in want["route"]]


def test_png_answers_are_files(client: Any) -> None:
    for name in ("render_topomap", "read_occupancy_png"):
        r = mod(f"api.topomap.{name}").sync_detailed("small", client=client)
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        assert r.parsed.payload.read(8) == b"\x89PNG\r\n\x1a\n", name


def test_create_scene_and_cancel_its_build(client: Any) -> None:
    models = mod("models")
    two_sources = models.SceneCreate(
        scene_id="gen1", scan_id="nope", synthetic=models.SyntheticSpec.from_dict(TINY)
    )
    create = mod("api.scenes.create_scene")
    refused = create.sync_detailed(client=client, body=two_sources)
    assert refused.status_code == 422, refused.content
    assert "exactly one of scan_path, synthetic, scan_id and live" in refused.parsed.detail
    body = models.SceneCreate(
        scene_id="gen1",
        synthetic=models.SyntheticSpec.from_dict(TINY),
        build=models.BuildOptions(max_seconds=3, evaluate=False),
    )
    r = create.sync_detailed(client=client, body=body)
    assert r.status_code == 202, r.content
    job = r.parsed
    assert job.kind.value == "build" and job.scene_id == "gen1"
    assert r.headers["location"] == f"/v1/jobs/{job.id}"
    # the build is not this test's point: cancel it and wait until the worker is free
    mod("api.jobs.cancel_job").sync_detailed(job.id, client=client)
    read = mod("api.jobs.read_job")
    end = wait_until(
        lambda: (
            (j := read.sync(job.id, client=client)).state.value
            in ("succeeded", "failed", "cancelled")
            and j
        ),
        120,
    )
    if end.state.value == "succeeded":  # it finished before the cancel reached it
        assert (
            mod("api.scenes.delete_scene").sync_detailed("gen1", client=client).status_code == 204
        )


def test_the_document_is_valid_openapi_31() -> None:
    """A second reader of the contract: openapi-spec-validator (OpenAPI 3.1 meta-schema and
    its JSON Schema 2020-12 dialect, every $ref resolved)."""
    from openapi_spec_validator import validate

    doc = json.loads(OPENAPI.read_text())
    assert doc["openapi"].startswith("3.1")
    validate(doc)


def test_the_document_has_no_shape_generators_break_on() -> None:
    """What broke openapi-python-client 0.29 (issue 28) is not in the document: a request
    body with two media types, a top-level ``oneOf`` beside ``properties``, a binary answer
    without a schema, and constraint keywords JSON Schema does not have (``ge``, ``le``)."""
    doc = json.loads(OPENAPI.read_text())
    for path, item in doc["paths"].items():
        for method, op in item.items():
            if "requestBody" in op:
                assert len(op["requestBody"]["content"]) == 1, (method, path)
            for status, answer in op["responses"].items():
                for media, content in answer.get("content", {}).items():
                    if media.startswith("image/") or media in BINARY:
                        schema = content.get("schema", {})
                        assert schema.get("format") == "binary", (method, path, status, media)

    def walk(node: Any, where: str) -> None:
        if isinstance(node, dict):
            if "properties" in node:
                assert "oneOf" not in node and "anyOf" not in node, where
            if isinstance(node.get("type"), str):  # a schema (not a properties table)
                assert not {"ge", "le", "gt", "lt"} & set(node), where
            for k, v in node.items():
                walk(v, f"{where}/{k}")
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, f"{where}/{i}")

    walk(doc, "#")
