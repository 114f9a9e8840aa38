"""``topofield live start|status|finish``: live scenes of a running service (issue 26).

A live scene is created empty (``start``: ``POST /v1/scenes`` with ``live``), fed frames by
``topofield scan replay SCAN --to URL --scene ID`` (or a robot: ``POST .../frames``, ROS 2 live
frames), asked where it stands (``status``: ``GET .../live``) and finished into a normal bundle
(``finish``: ``POST .../finish``, which trains its last steps first and may take minutes).

The service's answers are printed in one line each; ``--json`` prints the live scene's state as
the service sent it. Exit statuses as every command: 0 done; 2 the service refused the request
(a 4xx: an unknown scene, one that exists, a bad layout file, a wrong token), said in one line;
1 the service cannot be reached or failed (5xx). It talks HTTP with ``httpx``, as
``scan replay`` does (the core does not import the clients).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from topofield.errors import InputError

if TYPE_CHECKING:
    from topofield.cli.options import Subparsers

__all__ = ["LiveRequestFailed", "live_request", "register", "summary"]


class LiveRequestFailed(Exception):
    """The service could not be reached, timed out or answered 5xx (exit 1)."""


def live_request(
    method: str,
    url: str,
    path: str,
    *,
    token: str | None = None,
    body: dict[str, Any] | None = None,
    timeout: float = 120.0,
    transport: Any = None,
) -> dict[str, Any]:
    """One request to the service at ``url``; its JSON answer.

    Raises:
        InputError: the service answered 4xx (the caller's mistake), with its problem's detail.
        LiveRequestFailed: unreachable, timed out, or a 5xx answer.
    """
    import httpx

    from topofield.scan.replay import problem_text

    endpoint = f"{url.rstrip('/')}{path}"
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    try:
        with httpx.Client(timeout=timeout, headers=headers, transport=transport) as client:
            response = client.request(method, endpoint, json=body)
    except httpx.HTTPError as exc:
        raise LiveRequestFailed(f"cannot reach {endpoint}: {exc or type(exc).__name__}") from exc
    if response.status_code >= 500:
        raise LiveRequestFailed(
            f"{endpoint} answered {response.status_code}: {problem_text(response)}"
        )
    if response.status_code >= 400:
        raise InputError(f"{endpoint} answered {response.status_code}: {problem_text(response)}")
    try:
        answer = response.json()
    except ValueError:
        raise LiveRequestFailed(
            f"{endpoint} answered {response.status_code} without JSON"
        ) from None
    return answer if isinstance(answer, dict) else {"answer": answer}


def summary(state: dict[str, Any]) -> str:
    """A live scene's state (``LiveScenePublic``) in one line."""
    rooms = state.get("rooms")
    parts = [
        f"scene {state.get('scene_id')}: {state.get('state')}",
        f"{state.get('frames_received', 0)} frames received, {state.get('frames_trained', 0)} trained",
        f"{state.get('steps', 0)} steps in {float(state.get('training_seconds') or 0):.1f} s",
        f"{state.get('snapshots', 0)} snapshots",
    ]
    if state.get("revision") is not None:
        parts.append(f"revision {state['revision']}")
    if rooms is not None:
        parts.append(f"{rooms} rooms")
    if state.get("error"):
        parts.append(f"error: {state['error']}")
    return ", ".join(parts)


def _token(args: argparse.Namespace) -> str | None:
    return args.token or os.environ.get("TOPOFIELD_API_TOKEN") or None


def _print(args: argparse.Namespace, state: dict[str, Any], prefix: str = "") -> None:
    print(json.dumps(state, indent=2) if args.json else f"{prefix}{summary(state)}", flush=True)


def _failed(exc: LiveRequestFailed) -> int:
    print(f"topofield: {exc}", file=sys.stderr)
    return 1


def _live_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The request's ``live`` object: the options given (the service's defaults for the rest)
    and the drawn layout, read and checked here first."""
    live: dict[str, Any] = {"preset": args.preset}
    for name in (
        "snapshot_seconds",
        "steps_per_round",
        "batch_size",
        "finish_steps",
        "min_steps",
        "finish_idle_seconds",
    ):
        value = getattr(args, name)
        if value is not None:
            live[name] = value
    if args.drawn is not None:
        from topofield.scan.regions import RegionLayout

        live["regions"] = RegionLayout.load(Path(args.drawn)).to_dict()
    return live


def _live_start(args: argparse.Namespace) -> int:
    body = {"scene_id": args.scene, "live": _live_settings(args)}
    try:
        state = live_request("POST", args.to, "/v1/scenes", token=_token(args), body=body)
    except LiveRequestFailed as exc:
        return _failed(exc)
    _print(args, state, "started ")
    if not args.json:
        print(
            f"send it frames: topofield scan replay SCAN --to {args.to} --scene {args.scene}; "
            f"end it: topofield live finish --to {args.to} --scene {args.scene}"
        )
    return 0


def _live_status(args: argparse.Namespace) -> int:
    try:
        state = live_request("GET", args.to, f"/v1/scenes/{args.scene}/live", token=_token(args))
    except LiveRequestFailed as exc:
        return _failed(exc)
    _print(args, state)
    return 1 if state.get("state") == "failed" else 0


def finish_live(
    url: str, scene_id: str, token: str | None = None, timeout: float = 1800.0
) -> dict[str, Any]:
    """``POST .../finish`` of a live scene: its state once the final bundle is written (see
    :func:`live_request` for the errors)."""
    return live_request("POST", url, f"/v1/scenes/{scene_id}/finish", token=token, timeout=timeout)


def _live_finish(args: argparse.Namespace) -> int:
    if not args.json:
        print(f"finishing scene {args.scene} (its last training steps, then the bundle)")
    try:
        state = finish_live(args.to, args.scene, _token(args), args.timeout)
    except LiveRequestFailed as exc:
        return _failed(exc)
    _print(args, state, "finished ")
    return 0


def register(sub: Subparsers) -> None:
    """``topofield live start|status|finish``."""
    p = sub.add_parser(
        "live", help="live scenes of a running service: start one, ask it, finish it"
    )
    ls = p.add_subparsers(dest="live_cmd", required=True)

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument(
            "--to", required=True, help="the service's base URL, e.g. http://127.0.0.1:8000"
        )
        q.add_argument("--scene", required=True, help="the live scene's id")
        q.add_argument(
            "--token", default=None, help="the service's API token (default: $TOPOFIELD_API_TOKEN)"
        )
        q.add_argument("--json", action="store_true", help="print the state as JSON")

    st = ls.add_parser("start", help="create a live scene with no frames (POST /v1/scenes, live)")
    common(st)
    st.add_argument(
        "--drawn",
        default=None,
        help="a drawn region layout (regions.json) given up front; default: rooms proposed "
        "from the growing depth",
    )
    st.add_argument("--preset", choices=("cpu", "paper"), default="cpu", help="field preset")
    st.add_argument(
        "--snapshot-seconds", type=float, default=None, help="a snapshot at most this often"
    )
    st.add_argument("--steps-per-round", type=int, default=None, help="steps between new frames")
    st.add_argument("--batch-size", type=int, default=None, help="points per optimizer step")
    st.add_argument(
        "--finish-steps", type=int, default=None, help="steps trained at finish, at least"
    )
    st.add_argument("--min-steps", type=int, default=None, help="steps in all before the bundle")
    st.add_argument(
        "--finish-idle",
        dest="finish_idle_seconds",
        type=float,
        default=None,
        metavar="SECONDS",
        help="finish by itself when no frame came for this long (its stream ended); "
        "default: only `topofield live finish`",
    )
    st.set_defaults(func=_live_start)
    ss = ls.add_parser("status", help="where a live scene stands (GET .../live)")
    common(ss)
    ss.set_defaults(func=_live_status)
    fi = ls.add_parser("finish", help="finish training and write the bundle (POST .../finish)")
    common(fi)
    fi.add_argument(
        "--timeout",
        type=float,
        default=1800.0,
        help="seconds to wait for the bundle (default 1800)",
    )
    fi.set_defaults(func=_live_finish)
