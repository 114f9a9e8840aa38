"""Reading and writing a scan's small JSON files, with a
:class:`~topofield.errors.ScanFormatError` that names the file on bad input."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, ClassVar, Self

from topofield.errors import ScanFormatError

__all__ = ["JsonFile", "read_json"]


def read_json(path: Path, missing: str) -> Any:
    """The JSON document in ``path``; ``missing`` is the error message when it is not a file."""
    if not path.is_file():
        raise ScanFormatError(missing, path)
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScanFormatError(f"not valid JSON: {exc}", path) from exc


class JsonFile:
    """Base of the annotations stored as one JSON file: ``load`` and an atomic ``save`` through
    the class's ``from_dict`` / ``to_dict``."""

    missing_message: ClassVar[str] = "file not found"
    """The error message of :meth:`load` when the file is not there."""

    @classmethod
    def from_dict(cls, data: Any, where: str | Path) -> Self:
        raise NotImplementedError

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError

    @classmethod
    def load(cls, path: str | Path) -> Self:
        path = Path(path)
        return cls.from_dict(read_json(path, cls.missing_message), path)

    def save(self, path: str | Path) -> None:
        from topofield.atomic_files import atomic_write_text

        atomic_write_text(Path(path), json.dumps(self.to_dict(), indent=1))
