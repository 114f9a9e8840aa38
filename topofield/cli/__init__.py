"""The ``topofield`` command line.

Subcommands are registered by one module per group (:mod:`~topofield.cli.scan`,
:mod:`~topofield.cli.build`, :mod:`~topofield.cli.scene`; plugins through :data:`PLUGIN_GROUP`);
each parses its arguments and calls the library. Errors the user can fix (``TopoFieldError``)
print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from topofield.cli import build, scan, scene
from topofield.cli.build import build_config_from_args
from topofield.errors import TopoFieldError

if TYPE_CHECKING:
    Subparsers = argparse._SubParsersAction[argparse.ArgumentParser]

__all__ = ["PLUGIN_GROUP", "REGISTRARS", "build_config_from_args", "build_parser", "main"]

REGISTRARS: list[Callable[[Subparsers], None]] = [
    scan._add_scan,
    build.register,
    scene.register,
]

PLUGIN_GROUP = "topofield.cli"
"""Entry-point group of extra subcommand registrars (the service adds ``serve`` and ``demo``):
each entry point is a function ``register(subparsers)``."""


def _plugin_registrars() -> list[Callable[[Subparsers], None]]:
    from importlib.metadata import entry_points

    out = []
    for ep in sorted(entry_points(group=PLUGIN_GROUP), key=lambda e: e.name):
        try:
            out.append(ep.load())
        except Exception as exc:  # a broken plugin must not break the core commands
            print(f"topofield: warning: cannot load CLI plugin {ep.name!r}: {exc}", file=sys.stderr)
    return out


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("topofield")
    except PackageNotFoundError:  # a source checkout without an install
        return "0+unknown"


def build_parser() -> argparse.ArgumentParser:
    from topofield.cli.help import fill_help

    parser = argparse.ArgumentParser(prog="topofield", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"topofield {_version()}")
    sub = parser.add_subparsers(dest="cmd", required=True)
    for register in [*REGISTRARS, *_plugin_registrars()]:
        register(sub)
    fill_help(parser)
    return parser


def _one_line(exc: BaseException) -> str:
    """An error as one line (a multi-line message is joined with "; ")."""
    text = str(exc) or type(exc).__name__
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


def main(argv: Sequence[str] | None = None) -> int:
    from topofield.threads import configure_threads

    configure_threads()  # before anything loads numpy
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except TopoFieldError as exc:
        print(f"topofield: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # a path given on the command line: missing, a folder, no access
        print(f"topofield: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("topofield: interrupted", file=sys.stderr)
        return 130
