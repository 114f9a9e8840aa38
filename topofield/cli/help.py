"""Help texts of the arguments several commands share, in one table: :func:`fill_help` gives
every argument that was declared without one its text here (by command and destination, else
by destination), so ``topofield <command> --help`` explains every option."""

from __future__ import annotations

import argparse

__all__ = ["HELP", "fill_help", "missing_help"]

_FORMATS = (
    "scan format: native, replica, scannet, matterport3d, rosbag, record3d or auto (by its files)"
)

HELP: dict[str, str] = {
    "scan": "scan directory (or a ROS bag / .mcap / .r3d file where the command reads those)",
    "out": "output directory (a native scan)",
    "bag": "ROS 1 .bag file, ROS 2 bag directory or .mcap file",
    "scene_id": "id of a built scene in the store",
    "store": "scene store directory (default $TOPOFIELD_STORE_PATH or ./store)",
    "format": _FORMATS,
    "json": "print the result as JSON instead of text",
    "quiet": "no progress bar",
    "seed": "random seed of the synthetic apartment (the same seed gives the same scan)",
    "max_frames": "read at most this many frames (evenly spread over the scan)",
    "no_png": "do not draw the top-down picture",
    "preset": "field and training preset: cpu (small, minutes on 2 cores) or paper (the paper's sizes)",
    "mode": "targets: topofield (layout, object and position heads) or clipfield (the CLIP-Fields baseline)",
    "image_encoder": "image encoder: appearance (weight-free, offline) or clip (needs --clip-model)",
    "clip_model": "CLIP weights: a local directory or a hub id already in the local cache",
    "validator": "edge validator: prior (offline, the sentence encoder) or llm (an OpenAI-compatible server)",
    "llm_url": "base URL of the OpenAI-compatible LLM server (with --validator llm)",
    "llm_model": "model name on the LLM server",
    "device": "torch device: cpu, cuda or cuda:N",
    "no_eval": "skip the evaluation against the scan's ground truth",
    "kind": "what to ask: region (of points), text (where a text is) or image (where an image is)",
    "args": "region: X Y Z [X Y Z ...] in metres; text: the words; image: a PNG/JPEG path",
    "start": "start: X,Y,Z in metres, a vertex id or a text ('sofa in the living room')",
    "to": "goal: a vertex id or a text ('sink in the kitchen')",
    "zenoh_listen": "zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)",
    "zenoh_connect": "zenoh endpoint to connect to, e.g. tcp/192.168.1.2:7447 (repeatable)",
    "log_level": "log level: debug, info, warning or error",
    "host": "address to bind (default 127.0.0.1; beyond loopback needs an API token)",
    "port": "TCP port to serve on",
    "access_log": "log every request (one JSON line each)",
}
"""Help by argument destination (``dest``)."""

_BY_COMMAND: dict[tuple[str, str], str] = {
    ("scan synth", "out"): "output directory of the synthetic scan",
    ("scan refine", "scan"): "the scan whose poses to refine",
    ("scan withhold", "out"): "output directory: the scan without its answers",
    ("scan check", "max_frames"): "check at most this many frames (evenly spread; default 60)",
    (
        "update",
        "scan",
    ): "directory of new posed frames (a native scan, e.g. one `scan synth` wrote)",
    ("demo", "scene_id"): "id of the demo scene",
    ("demo", "seed"): "random seed of the demo apartment",
    ("demo", "store"): "scene store directory (default $TOPOFIELD_STORE_PATH or ./store)",
}
"""Help of one command's argument, where it differs from :data:`HELP`."""


def _walk(parser: argparse.ArgumentParser, path: str = ""):  # type: ignore[no-untyped-def]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, f"{path} {name}".strip())
        elif not isinstance(action, argparse._HelpAction | argparse._VersionAction):
            yield path, action


def fill_help(parser: argparse.ArgumentParser) -> None:
    """Give every argument of ``parser`` (and its subcommands) without a help text its text."""
    for path, action in _walk(parser):
        if not action.help:
            action.help = _BY_COMMAND.get((path, action.dest)) or HELP.get(action.dest)


def missing_help(parser: argparse.ArgumentParser) -> list[str]:
    """``"<command> <option>"`` of every argument still without a help text."""
    return [
        f"{path} {'/'.join(a.option_strings) or a.dest}" for path, a in _walk(parser) if not a.help
    ]
