"""Fuzzing the zenoh queryables and the robot pose subscriber with hypothesis-generated
payloads: invalid JSON, binary garbage, empty, wrong types, NaN / infinities, deep nesting,
huge arrays, long texts, and payloads shaped like the real requests.

Every get must get exactly one reply within :data:`REPLY_TIMEOUT`: a problem document
error reply with a 4xx status, or an answer that parses as the resource's result. Every pose
must get an answer (a region or an error). Afterwards the queryables still answer a valid query
exactly as HTTP does (none died).
"""

from __future__ import annotations

import base64
import json
import queue
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import zenoh
from hypothesis import example, given
from hypothesis import strategies as st

from tests.robustness.service import (
    MAX_POINTS,
    STATS,
    Served,
    fuzz_examples,
    fuzz_settings,
    start_service,
)
from tests.zenoh_wait import wait_for_scenes, wait_for_subscriber
from topofield_client.errors import InvalidInputError
from topofield_client.models import (
    LocalizeResult,
    ObjectResult,
    PlanResult,
    RegionResult,
    RobotRegion,
    TopoMapNodeLink,
    TopoMapPublic,
)
from topofield_service.zenoh_bridge import RESOURCES

SCENE = "small"
REPLY_TIMEOUT = 20.0
RESULTS: dict[str, Any] = {
    "regions": RegionResult,
    "objects": ObjectResult,
    "localize": LocalizeResult,
    "plan": PlanResult,
}


def dumps(value: Any) -> bytes:
    return json.dumps(value).encode()  # writes NaN / Infinity tokens for non-finite floats


scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
)
json_values = st.recursive(
    scalars,
    lambda kids: (
        st.lists(kids, max_size=6) | st.dictionaries(st.text(max_size=8), kids, max_size=6)
    ),
    max_leaves=40,
)
coords = st.floats(allow_nan=True, allow_infinity=True) | st.integers(-(2**70), 2**70) | scalars
points = st.lists(st.lists(coords, max_size=4), max_size=30)
good_points = st.lists(
    st.lists(st.floats(-20, 20, allow_nan=False), min_size=3, max_size=3), min_size=1, max_size=50
)
shaped = st.one_of(
    st.fixed_dictionaries(
        {"points": points | good_points | json_values},
        optional={"probabilities": json_values, "scores": json_values, "extra": json_values},
    ),
    st.fixed_dictionaries(
        {"text": st.text(max_size=40) | json_values},
        optional={"top_k": json_values | st.integers(-5, 20_000), "heatmap": json_values},
    ),
    st.fixed_dictionaries(
        {"image_base64": st.binary(max_size=300).map(lambda b: base64.b64encode(b).decode())}
    ),
    st.fixed_dictionaries(
        {
            "start": good_points.map(lambda p: p[0]) | json_values,
            "goal": st.integers(-3, 300) | st.text(max_size=30) | json_values,
        }
    ),
    st.fixed_dictionaries({"format": json_values | st.sampled_from(["node-link", "topofield"])}),
)
payloads = st.one_of(
    st.binary(max_size=512),  # garbage (mostly not UTF-8)
    st.just(b""),
    st.text(max_size=200).map(str.encode),  # text that is rarely JSON
    json_values.map(dumps),  # any JSON, NaN and infinities included
    shaped.map(dumps),  # the requests' shapes with wrong types and values
    st.integers(1, 200_000).map(lambda n: b"[" * n + b"]" * n),  # deep nesting
    st.integers(1, 200_000).map(lambda n: b'{"a":' * n + b"1" + b"}" * n),
    st.integers(MAX_POINTS - 2, 3 * MAX_POINTS).map(  # huge arrays, around the limit
        lambda n: dumps({"points": [[0.5, 0.5, 1.0]] * n, "probabilities": False})
    ),
    st.integers(900, 5000).map(lambda n: dumps({"text": "sofa " * (n // 5)})),  # long texts
)


EDGE_CASES = [
    b"",
    b"\xff\xfe\x00garbage",
    b"NaN",
    b"[" * 100_000 + b"]" * 100_000,
    b'{"points": [[NaN, 0, 0]]}',
    b'{"points": [[Infinity, 0, 0]], "text": "x", "start": [1e999, 0], "goal": -1}',
    dumps({"points": [[0.5, 0.5, 1.0]] * (MAX_POINTS + 1)}),
    b"null",
    b"[]",
    b'"a string"',
]
"""Payloads every run tries (besides the generated ones)."""


def with_edge_cases(fn: Any) -> Any:
    for payload in EDGE_CASES:
        fn = example(payload=payload)(fn)
    return fn


def check_reply(resource: str, replies: list[Any]) -> str:
    """Exactly one reply: a 4xx problem, or a result of the resource's model. Returns the kind."""
    assert len(replies) == 1, f"{resource}: {len(replies)} replies (0 = no answer: a hang)"
    reply = replies[0]
    if reply.err is not None:
        doc = json.loads(reply.err.payload.to_bytes())
        problem = doc  # the RFC 9457 document itself, as HTTP's body
        assert 400 <= problem["status"] < 500, problem
        assert problem["detail"] and problem["type"].startswith("urn:topofield:problem:")
        return f"error {problem['status']}"
    data = json.loads(reply.ok.payload.to_bytes())
    if resource == "topomap":
        model = TopoMapNodeLink if "links" in data else TopoMapPublic
    else:
        model = RESULTS[resource]
    model.model_validate(data)
    return "ok"


@pytest.mark.parametrize("resource", RESOURCES)
def test_fuzz_zenoh_queryable(robust: Served, rzenoh: Any, resource: str) -> None:
    session: zenoh.Session = rzenoh.session
    key = f"topofield/{SCENE}/{resource}"

    @fuzz_settings(fuzz_examples())
    @with_edge_cases
    @given(payload=payloads)
    def run(payload: bytes) -> None:
        replies = list(session.get(key, payload=payload, timeout=REPLY_TIMEOUT))
        kind = check_reply(resource, replies)
        STATS[f"zenoh get {kind}"] += 1

    run()


ROBOT_USER, ROBOT_PASSWORD = "fuzzbot", "fuzzbot-password-5d1c8e"


@pytest.fixture(scope="module")
def authed(scene_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """A robustness service whose zenoh knows a robot user: with the API token set, poses are
    taken only from a peer that authenticated (tests/service/test_zenoh_auth.py)."""
    root = tmp_path_factory.mktemp("authed")
    users = root / "zenoh-users.txt"
    users.write_text(f"{ROBOT_USER}:{ROBOT_PASSWORD}\n")
    served = start_service(scene_store, root, zenoh_users_file=users)
    yield served
    served.stop()


def test_fuzz_zenoh_robot_poses(authed: Served) -> None:
    from topofield_client.zenoh import ZenohTopoFieldClient

    with ZenohTopoFieldClient(
        connect=[authed.zenoh_endpoint],
        multicast=False,
        timeout=30,
        user=ROBOT_USER,
        password=ROBOT_PASSWORD,
    ) as z:
        wait_for_scenes(z.session, authed.state.bridge.scenes(), authed.settings.zenoh_prefix)
        _fuzz_poses(authed, z.session)


def _fuzz_poses(robust: Served, session: zenoh.Session) -> None:
    answers: queue.Queue[tuple[str, bytes]] = queue.Queue()

    def on_answer(sample: zenoh.Sample) -> None:
        kind = str(sample.key_expr).rsplit("/", 1)[-1]
        if kind != "pose":  # our own puts come back too
            answers.put((kind, sample.payload.to_bytes()))

    # this peer knows the service's pose subscriber, and the service this subscription
    wait_for_subscriber(session, f"topofield/{SCENE}/robot/fuzzbot/pose")
    sub = session.declare_subscriber(f"topofield/{SCENE}/robot/fuzzbot/*", on_answer)
    for what in ("region", "error"):
        wait_for_subscriber(robust.state.bridge.session, f"topofield/{SCENE}/robot/fuzzbot/{what}")
    pose = st.fixed_dictionaries(
        {},
        optional={
            "position": points | good_points.map(lambda p: p[0]) | json_values,
            "pose": st.lists(coords, max_size=20) | json_values,
            "stamp": json_values,
        },
    )

    valid = st.fixed_dictionaries(
        {"position": good_points.map(lambda p: p[0])}, optional={"stamp": st.floats(0, 1e9)}
    )

    @fuzz_settings(fuzz_examples())
    @with_edge_cases
    @example(payload=b'{"position": [1.0, 1.0, 1.0], "stamp": 7.0}')
    @given(payload=st.one_of(payloads, pose.map(dumps), valid.map(dumps)))
    def run(payload: bytes) -> None:
        session.put(f"topofield/{SCENE}/robot/fuzzbot/pose", payload)
        kind, data = answers.get(timeout=REPLY_TIMEOUT)
        if kind == "error":
            assert 400 <= json.loads(data)["status"] < 500
        else:
            assert kind == "region"
            RobotRegion.model_validate_json(data)
        STATS[f"zenoh pose {kind}"] += 1

    try:
        run()
    finally:
        sub.undeclare()


def test_fuzz_zenoh_left_every_queryable_serving(
    robust: Served, rzenoh: Any, rhttp: httpx.Client
) -> None:
    pts = [[1.0, 1.0, 1.0], [2.0, 1.5, 0.5]]
    z = rzenoh.regions(SCENE, pts)
    h = rhttp.post(f"/v1/scenes/{SCENE}/regions", json={"points": pts}).json()
    assert z.model_dump() == RegionResult.model_validate(h).model_dump()
    assert (
        rzenoh.objects(SCENE, pts).object
        == (rhttp.post(f"/v1/scenes/{SCENE}/objects", json={"points": pts}).json()["object"])
    )
    assert rzenoh.localize_text(SCENE, "bed in the bedroom", top_k=4).points
    assert rzenoh.topomap(SCENE).vertices
    assert set(robust.state.bridge.scenes()) >= {SCENE}
    with pytest.raises(InvalidInputError, match="numbers must be finite"):
        rzenoh.plan(SCENE, [float("nan"), 0.0], 0)
