"""The ``topofield`` command line.

Subcommands are registered by one module per group (:mod:`~topofield.cli.scan`,
:mod:`~topofield.cli.build`, :mod:`~topofield.cli.scene`; plugins through :data:`PLUGIN_GROUP`);
each parses its arguments and calls the library. Every command exits with one convention,
:data:`EXIT_STATUS` (``topofield --help`` prints it): 0 done, 1 ran and did not succeed, 2 a
mistake in the command line or in what it names (one line on stderr), 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from topofield.cli import build, live, scan, scene
from topofield.cli.build import build_config_from_args
from topofield.errors import PlanningError, TopoFieldError

if TYPE_CHECKING:
    from topofield.cli.options import Subparsers

__all__ = [
    "EXIT_FAILED",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_STATUS",
    "EXIT_USAGE",
    "PLUGIN_GROUP",
    "REGISTRARS",
    "build_config_from_args",
    "build_parser",
    "exit_status",
    "main",
    "run_command",
]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2  # argparse's own status for a usage error
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as shells report it
EXIT_STATUS = """exit status (every command):
  0    done
  1    the command ran and did not succeed: `scan check` found problems, `plan` found no
       route (start or goal not free, unreachable), the system failed under it (disk full,
       I/O error), or an unexpected failure (with a traceback)
  2    a mistake in the command line or in what it names, said in one line on stderr: an
       unknown, missing or bad option or argument, a store, scan, scene, vertex, file or
       image that cannot be used, invalid settings, a missing extra or model weights
  130  interrupted (Ctrl-C)"""
"""The exit statuses of every ``topofield`` command (the epilog of ``topofield --help``)."""

_PATH_ERRORS = (
    FileNotFoundError,
    FileExistsError,
    IsADirectoryError,
    NotADirectoryError,
    PermissionError,
)
"""OS errors of a path given on the command line (missing, a folder, no access): a mistake
(2); any other OS error (disk full, I/O) is a failure of the system under the command (1)."""
_NAMES_NOTHING = ("unknown_start", "unknown_target")
"""Planning failures of a start or goal that names nothing in the map: a mistake (2)."""

REGISTRARS: list[Callable[[Subparsers], None]] = [
    scan._add_scan,
    build.register,
    scene.register,
    live.register,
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

    parser = argparse.ArgumentParser(
        prog="topofield",
        description=__doc__.splitlines()[0],
        epilog=EXIT_STATUS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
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


def exit_status(exc: BaseException) -> int:
    """The exit status of a command that raised ``exc`` (:data:`EXIT_STATUS`)."""
    if isinstance(exc, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    if isinstance(exc, PlanningError) and exc.reason not in _NAMES_NOTHING:
        return EXIT_FAILED  # the places exist, no route joins them
    if isinstance(exc, (TopoFieldError, *_PATH_ERRORS)):
        return EXIT_USAGE
    return EXIT_FAILED


def run_command(args: argparse.Namespace) -> int:
    """Run the parsed command ``args.func(args)``: its status, or the status of what it raised
    (:func:`exit_status`) with the error in one line on stderr. Unexpected errors propagate
    (Python prints the traceback and exits 1)."""
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("topofield: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (TopoFieldError, OSError) as exc:
        status = exit_status(exc)
        if isinstance(exc, PlanningError) and status == EXIT_FAILED:
            print(f"topofield: no path ({exc.reason}): {_one_line(exc)}", file=sys.stderr)
        else:
            print(f"topofield: error: {_one_line(exc)}", file=sys.stderr)
        return status


def main(argv: Sequence[str] | None = None) -> int:
    """``topofield ARGS``: the command's exit status (:data:`EXIT_STATUS`)."""
    from topofield.threads import configure_threads

    configure_threads()  # before anything loads numpy
    return run_command(build_parser().parse_args(argv))
