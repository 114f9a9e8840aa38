"""Property-based fuzzing of the HTTP API from ``openapi/openapi.json`` (schemathesis' Python
API driving hypothesis) against the real server on loopback.

Every operation is fuzzed with valid (positive) and invalid (negative) data; operations with a
scene id also get the id of the real scene, so that bodies reach the field, the map and the
planner rather than a 404. A failure is any 5xx, any status or content type the document does
not list, any body that breaks its schema, invalid data accepted, and any request that takes
longer than :data:`REQUEST_TIMEOUT` (a hang).

Mutating routes are fuzzed twice: without the right token (everything must be refused), and
with it while the single job worker is held busy, so that every build or update a valid case
queues is cancelled before it runs (the suite stays fast; the validation and the job plumbing
still run). ``TOPOFIELD_FUZZ_EXAMPLES`` sets the examples per operation and mode (``make
fuzz``: 2000).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest
import requests
import schemathesis
from hypothesis import assume, given
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

import tests.robustness.st_npy  # noqa: F401 - registers the .npy serializer
from tests.robustness.service import (
    STATS,
    TOKEN,
    Served,
    blocked_jobs,
    fuzz_examples,
    fuzz_settings,
)
from topofield.store import SceneStore

OPENAPI = Path(__file__).resolve().parents[2] / "openapi" / "openapi.json"
SCHEMA = schemathesis.openapi.from_path(OPENAPI)
OPERATIONS = {op.label: op for op in (r.ok() for r in SCHEMA.get_all_operations())}
SCENE = "small"
REQUEST_TIMEOUT = 30.0
"""Seconds a single request may take before the case counts as a hang."""

CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    negative_data_rejection,
]
MODES = (GenerationMode.POSITIVE, GenerationMode.NEGATIVE)
FORM_CHECKS = [c for c in CHECKS if c is not negative_data_rejection]
"""For multipart bodies: a form carries no JSON types, and schemathesis's "invalid" form
fields often serialise to valid ones (an empty array for ``top_k`` sends no field at all), so
the accepted-invalid-data check gives false alarms there; the form fields' own validation is
tested in tests/service/test_http.py."""


def checks_for(case: Any) -> list[Any]:
    return FORM_CHECKS if case.media_type == "multipart/form-data" else CHECKS


def is_mutating(op: Any) -> bool:
    """Operations documented as needing the bearer token."""
    return "security" in op.definition.raw


def parameters(op: Any) -> list[str]:
    return [p.name for p in [*op.path_parameters, *op.query, *op.headers]]


def negatable(op: Any, fixed: tuple[str, ...] = ()) -> bool:
    """Whether invalid data can be generated with ``fixed`` parameters held valid."""
    return bool(op.body) or any(p not in fixed for p in parameters(op))


def strategy(op: Any, mode: GenerationMode, **fixed: Any) -> st.SearchStrategy[Any]:
    """Cases of ``op``: generated throughout, or (as often) with the real scene's id."""
    base = op.as_strategy(mode, **fixed)
    if "scene_id" in [p.name for p in op.path_parameters]:
        held = ("scene_id", *fixed.get("headers", {}))
        if mode == GenerationMode.POSITIVE or negatable(op, held):
            base = base | op.as_strategy(mode, path_parameters={"scene_id": SCENE}, **fixed)
    return base


def call(case: Any, base_url: str, session: requests.Session, **kw: Any) -> Any:
    try:
        return case.call(base_url=base_url, session=session, timeout=REQUEST_TIMEOUT, **kw)
    except requests.Timeout as exc:
        raise AssertionError(f"{case.operation.label}: no answer in {REQUEST_TIMEOUT} s") from exc


def ids(cases: list[tuple[str, GenerationMode]]) -> list[str]:
    return [f"{label} {mode.value}" for label, mode in cases]


OPEN_CASES = [
    (label, mode)
    for label, op in OPERATIONS.items()
    for mode in MODES
    if mode == GenerationMode.POSITIVE or negatable(op)
]
WRITE_CASES = [
    (label, mode) for label, op in OPERATIONS.items() if is_mutating(op) for mode in MODES
]


def test_the_document_lists_every_route() -> None:
    assert len(OPERATIONS) >= 18
    assert {label for label, _ in WRITE_CASES} == {
        "POST /v1/scenes",
        "DELETE /v1/scenes/{scene_id}",
        "POST /v1/scenes/{scene_id}/frames",
        "POST /v1/scenes/{scene_id}/finish",
        "DELETE /v1/jobs/{job_id}",
        "POST /v1/scans",
        "DELETE /v1/scans/{scan_id}",
        "PUT /v1/scenes/{scene_id}/regions.json",
    }


@pytest.mark.parametrize(("label", "mode"), OPEN_CASES, ids=ids(OPEN_CASES))
def test_fuzz_http(robust: Served, label: str, mode: GenerationMode) -> None:
    """Any client, no token (or a generated, wrong one)."""
    op = OPERATIONS[label]
    mutating = is_mutating(op)
    session = requests.Session()

    @fuzz_settings(fuzz_examples())
    @given(case=strategy(op, mode))
    def run(case: Any) -> None:
        response = call(case, robust.base_url, session)
        STATS[f"http {mode.value}"] += 1
        case.validate_response(response, checks=checks_for(case))
        if mutating:  # never accepted without the token (422 / 413: refused before it)
            assert response.status_code in (401, 413, 422), response.text

    with session:
        run()


@pytest.mark.parametrize(("label", "mode"), WRITE_CASES, ids=ids(WRITE_CASES))
def test_fuzz_http_authorised(
    robust: Served, auth: dict[str, str], label: str, mode: GenerationMode
) -> None:
    """With the right token; builds and updates it queues are cancelled while queued."""
    op = OPERATIONS[label]
    existing = set(SceneStore(robust.store).list())
    session = requests.Session()

    with blocked_jobs(robust) as jobs, session:

        @fuzz_settings(max(1, fuzz_examples() // 2))
        @given(case=strategy(op, mode, headers=auth))
        def run(case: Any) -> None:
            if op.method.upper() == "DELETE" and "scene_id" in (case.path_parameters or {}):
                assume(case.path_parameters["scene_id"] not in existing)
            response = call(case, robust.base_url, session)
            STATS[f"http authorised {mode.value}"] += 1
            case.validate_response(response, checks=checks_for(case))
            assert response.status_code not in (401, 403, 500), response.text
            assert TOKEN not in response.text
            if response.status_code == 202 and op.method.upper() in ("POST", "PUT"):
                job = response.json()
                if op.method.upper() == "PUT":  # a saved region layout and its rebuild
                    job = job["job"]
                assert response.headers["location"] == [f"/v1/jobs/{job['id']}"]
                jobs.append(job["id"])
                STATS["http authorised accepted (queued, then cancelled)"] += 1
                r = session.delete(
                    f"{robust.base_url}/v1/jobs/{job['id']}", headers=auth, timeout=10
                )
                assert r.status_code == 202 and r.json()["state"] == "cancelled", r.text

        run()


def test_fuzz_http_left_the_service_serving(
    robust: Served, rhttp: httpx.Client, auth: dict[str, str]
) -> None:
    """After the fuzz runs: ready, the scene intact and answering, no job left running."""
    assert rhttp.get("/readyz").json()["ready"] is True
    store = SceneStore(robust.store)
    assert SCENE in store.list()
    store.open(SCENE, verify=True)
    r = rhttp.post(f"/v1/scenes/{SCENE}/regions", json={"points": [[1.0, 1.0, 1.0]]})
    assert r.status_code == 200 and r.json()["region"]
    active = [j for j in robust.state.jobs.list() if j.active]
    assert active == []
    assert not [p for p in robust.store.iterdir() if ".new-" in p.name or ".old-" in p.name]
