"""Waits on zenoh conditions, with deadlines, instead of sleeping while declarations propagate.

A declaration (a queryable, a subscriber) made on one peer takes effect on another once that
peer's routing has learned it; how long that takes depends on the machine's load. These helpers
poll the condition itself and fail with a clear message when it does not hold in time.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from typing import Any

import zenoh

from tests.service.live import wait_until

__all__ = ["REGION_PROBE", "wait_for_queryable", "wait_for_scenes", "wait_for_subscriber"]

REGION_PROBE = json.dumps({"points": [[0.0, 0.0, 0.0]], "probabilities": False})
"""A small region query: its answer shows that a scene's queryables reach a peer."""


def wait_for_queryable(
    session: zenoh.Session,
    key: str,
    payload: str | bytes | None = None,
    timeout: float = 30.0,
    replier: Any = None,
) -> zenoh.Reply:
    """Query ``key`` (with ``payload``) until a queryable answers (an ok or an error reply:
    either proves it is reachable from ``session``); returns that reply.

    ``replier``: a predicate on the reply's replier zid (``str``) when a particular process
    must be the one answering. Raises AssertionError after ``timeout`` seconds.
    """

    def answered() -> zenoh.Reply | None:
        for reply in session.get(key, payload=payload, timeout=min(2.0, timeout)):
            if replier is None or (
                reply.replier_id is not None and replier(str(reply.replier_id.zid))
            ):
                return reply
        return None

    try:
        return wait_until(answered, timeout)
    except AssertionError:
        raise AssertionError(f"no queryable answered on {key} within {timeout} s") from None


def wait_for_scenes(
    session: zenoh.Session, scenes: Iterable[str], prefix: str = "topofield", timeout: float = 30.0
) -> None:
    """Wait until each scene's queryables (its ``regions`` one, declared with the others)
    answer on ``session``."""
    for scene in scenes:
        wait_for_queryable(session, f"{prefix}/{scene}/regions", REGION_PROBE, timeout)


def wait_for_subscriber(session: zenoh.Session, key: str, timeout: float = 30.0) -> None:
    """Wait until ``session`` knows a subscriber of another session that matches ``key``: from
    then on what ``session`` puts on ``key`` reaches it (zenoh's publisher matching status,
    remote subscribers only). Raises AssertionError after ``timeout`` seconds."""
    publisher = session.declare_publisher(key, allowed_destination=zenoh.Locality.REMOTE)
    try:
        # (matching_status is an object, always true: its .matching says whether one is known)
        wait_until(lambda: publisher.matching_status.matching, timeout)
    except AssertionError:
        raise AssertionError(f"no subscriber of {key} became known within {timeout} s") from None
    finally:
        publisher.undeclare()
