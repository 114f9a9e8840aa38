"""A recorded scan sent to a running service as a robot would stream it: its frames posted to
``POST /v1/scenes/{id}/frames`` in batches, at the scan's pace times a rate.

``topofield scan replay SCAN|BAG --to URL --scene ID`` calls :func:`replay_scan`; so does the
live benchmark (``python -m benchmarks live``). The request body is the service's frames body
(``FramesUpdate`` of ``topofield_client.models``), written here as plain JSON: the core does not
import the clients. It talks HTTP with ``httpx``, as the core's LLM validators do.

Pace: native scans and the readers keep no timestamps, so frame ``i`` is due ``i / fps``
seconds after the start (``fps`` default :data:`DEFAULT_FPS`: 150 frames over 60 s, the walk of
the default synthetic apartment), divided by ``rate``; a batch goes when its last frame is due.
"""

from __future__ import annotations

import base64
import io
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import httpx
import numpy as np
from PIL import Image

from topofield.errors import InputError
from topofield.scan.frame import Frame
from topofield.scan.scan import Scan

__all__ = [
    "DEFAULT_FPS",
    "BatchAnswer",
    "ReplayFailed",
    "ReplayReport",
    "frame_body",
    "frames_body",
    "problem_text",
    "replay_scan",
]

DEFAULT_FPS = 2.5
"""Frames per second of a scan without timestamps (150 frames in 60 s)."""
DEPTH_SCALE = 1000.0
"""Depth PNG units per metre in the bodies sent (millimetres)."""


class ReplayFailed(Exception):
    """The service could not be reached or failed (5xx): the command ran and did not succeed
    (exit 1). A 4xx answer is the caller's mistake and raises :class:`InputError` (exit 2)."""


@dataclass
class BatchAnswer:
    """What the service answered to one batch."""

    batch: int
    """0-based batch number."""
    frames: tuple[int, int]
    """First and last frame position (in the replayed range) of the batch."""
    status: int
    """HTTP status."""
    body: dict[str, Any]
    """The answer's JSON (a job, or a live scene's state)."""
    sent_at: float
    """Seconds since the replay started when the batch was sent."""
    seconds: float
    """Round trip, seconds."""

    def summary(self) -> str:
        """One line: the status and what the answer says (job id and state, or the live
        scene's frames received)."""
        b = self.body
        if "frames_received" in b:
            what = f"live: {b['frames_received']} frames received, {b.get('frames_trained', 0)} trained"
        elif "id" in b:
            what = f"job {b['id']} {b.get('state', '')}".strip()
        else:
            what = str(b)[:120]
        return (
            f"batch {self.batch + 1}: frames {self.frames[0]}-{self.frames[1]} at "
            f"{self.sent_at:.1f} s -> {self.status} {what} ({self.seconds * 1000:.0f} ms)"
        )


@dataclass
class ReplayReport:
    """A whole replay."""

    answers: list[BatchAnswer] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def frames(self) -> int:
        return sum(a.frames[1] - a.frames[0] + 1 for a in self.answers)


def _png(array: np.ndarray) -> str:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG", compress_level=1)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def frame_body(frame: Frame) -> dict[str, Any]:
    """One frame as the service's ``FrameIn``: PNG colour, uint16 PNG depth (millimetres),
    the row-major camera-to-world pose, the intrinsics, the instance ids when it has them."""
    depth = np.nan_to_num(frame.depth.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    raw = np.clip(np.round(depth * DEPTH_SCALE), 0, 65535).astype(np.uint16)
    k = frame.intrinsics
    out: dict[str, Any] = {
        "name": frame.name[:64],
        "rgb_base64": _png(np.ascontiguousarray(frame.rgb, dtype=np.uint8)),
        "depth_base64": _png(raw),
        "depth_scale": DEPTH_SCALE,
        "pose": [float(x) for x in np.asarray(frame.pose, dtype=np.float64).reshape(16)],
        "intrinsics": {
            "fx": k.fx,
            "fy": k.fy,
            "cx": k.cx,
            "cy": k.cy,
            "width": k.width,
            "height": k.height,
        },
    }
    if frame.instances is not None:
        ids = np.asarray(frame.instances)
        if ids.min(initial=0) >= 0 and ids.max(initial=0) <= 65535:
            out["instances_base64"] = _png(ids.astype(np.uint16))
    return out


def frames_body(scan: Scan, indices: Sequence[int]) -> dict[str, Any]:
    """The frames body of ``scan``'s frames at ``indices``, with the labels of the instance
    ids they show."""
    frames = [frame_body(f) for f in scan.frames(indices)]
    labels = {
        str(info.id): info.label
        for info in scan.instance_table
        if 0 < info.id <= 999_999_999 and info.label.strip()
    }
    return {"frames": frames, "instance_labels": labels}


def problem_text(response: httpx.Response) -> str:
    """The detail (or title) of a service's problem answer, at most 300 characters."""
    try:
        body = response.json()
    except ValueError:
        return response.text[:300]
    if isinstance(body, dict):
        return str(body.get("detail") or body.get("title") or body)[:300]
    return str(body)[:300]


def replay_scan(
    scan: Scan,
    url: str,
    scene_id: str,
    *,
    rate: float = 1.0,
    fps: float = DEFAULT_FPS,
    batch: int = 4,
    token: str | None = None,
    frames: Sequence[int] | None = None,
    on_batch: Callable[[BatchAnswer], None] | None = None,
    timeout: float = 120.0,
    transport: httpx.BaseTransport | None = None,
) -> ReplayReport:
    """Post ``scan``'s frames (default all, in order) to ``url``'s frames endpoint of
    ``scene_id`` in batches of ``batch``, each when its last frame is due at ``fps * rate``.

    Raises:
        InputError: bad arguments, or the service answered 4xx (the scene is unknown, the body
            is refused, the token is wrong): the caller's mistake.
        ReplayFailed: the service is unreachable, timed out or answered 5xx.
    """
    if rate <= 0 or fps <= 0:
        raise InputError(f"replay: --rate and --fps must be > 0, got {rate:g} and {fps:g}")
    if not 1 <= batch <= 256:
        raise InputError(f"replay: --batch must be 1..256 (the service's limit), got {batch}")
    order = list(range(len(scan))) if frames is None else [int(i) for i in frames]
    if not order:
        raise InputError("replay: no frames to send")
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    endpoint = f"{url.rstrip('/')}/v1/scenes/{scene_id}/frames"
    report = ReplayReport()
    interval = 1.0 / (fps * rate)
    with httpx.Client(timeout=timeout, headers=headers, transport=transport) as client:
        t0 = time.monotonic()
        for b, start in enumerate(range(0, len(order), batch)):
            chunk = order[start : start + batch]
            body = frames_body(scan, chunk)  # encoded before the wait: sent on time
            due = t0 + (start + len(chunk) - 1) * interval
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # the recorded pace, not a wait for a condition
            sent = time.monotonic()
            try:
                response = client.post(endpoint, json=body)
            except httpx.HTTPError as exc:
                raise ReplayFailed(f"replay: cannot post frames to {endpoint}: {exc}") from exc
            if response.status_code >= 500:
                raise ReplayFailed(
                    f"replay: {endpoint} answered {response.status_code}: {problem_text(response)}"
                )
            if response.status_code >= 400:
                raise InputError(
                    f"replay: {endpoint} answered {response.status_code}: {problem_text(response)}"
                )
            try:
                answer = response.json()
            except ValueError:
                answer = {}
            result = BatchAnswer(
                batch=b,
                frames=(start, start + len(chunk) - 1),
                status=response.status_code,
                body=answer if isinstance(answer, dict) else {"answer": answer},
                sent_at=sent - t0,
                seconds=time.monotonic() - sent,
            )
            report.answers.append(result)
            if on_batch is not None:
                on_batch(result)
        report.seconds = time.monotonic() - t0
    return report
