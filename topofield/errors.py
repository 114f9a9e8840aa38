"""Exceptions raised by the core library.

Every error a user can cause derives from :class:`TopoFieldError` and carries a message that says
what is wrong and, where it applies, which file and how to fix it. Callers (the CLI, the service)
map these classes to exit codes and HTTP statuses without parsing messages.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "BundleError",
    "InputError",
    "ModelNotFoundError",
    "PlanningError",
    "ScanFormatError",
    "SceneNotFoundError",
    "TopoFieldError",
    "UnknownNameError",
]


class TopoFieldError(Exception):
    """Base class of every error the library raises on purpose."""


class ScanFormatError(TopoFieldError, ValueError):
    """A scan on disk is missing a file or holds something malformed.

    The message names the file (when one is involved) and what is wrong with it.
    """

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        self.path = Path(path) if path is not None else None
        super().__init__(f"{path}: {message}" if path is not None else message)


class InputError(TopoFieldError, ValueError):
    """Bad input to a query or an API call: wrong shape, NaN, empty text, undecodable image."""


class ModelNotFoundError(TopoFieldError, FileNotFoundError):
    """A foundation model's weights are not available locally; the message says how to provide them."""


class UnknownNameError(TopoFieldError, KeyError):
    """A registry was asked for a name it does not know; the message lists the known names."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class SceneNotFoundError(TopoFieldError, KeyError):
    """No scene bundle with that id exists in the store."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class BundleError(TopoFieldError):
    """A scene bundle on disk cannot be used (corrupt, or written by an incompatible version)."""


class PlanningError(TopoFieldError):
    """A route cannot be planned; ``reason`` is a short machine-readable cause."""

    def __init__(self, message: str, reason: str) -> None:
        self.reason = reason
        super().__init__(message)
