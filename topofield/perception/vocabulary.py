"""The object vocabulary a build detects and labels with when the scan has no annotations.

A vocabulary file is UTF-8 text, one class a line; blank lines and ``#`` comments are skipped,
duplicates (case-insensitive) keep their first spelling. ``"default"`` is the indoor vocabulary
shipped in the package (``topofield/perception/data/indoor_vocabulary.txt``, a few hundred
common indoor classes: copy and edit it, then pass the copy). The open-vocabulary detectors
ask for these classes; the geometric detector labels its instances with them when the image
encoder embeds text.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from topofield.errors import InputError

__all__ = ["DEFAULT_VOCABULARY", "default_vocabulary_path", "load_vocabulary", "parse_vocabulary"]

DEFAULT_VOCABULARY = "default"
"""The name that selects the shipped indoor vocabulary."""


def default_vocabulary_path() -> Path:
    """Where the shipped indoor vocabulary lies (package data)."""
    return Path(str(resources.files("topofield.perception") / "data" / "indoor_vocabulary.txt"))


def parse_vocabulary(text: str, where: str = "vocabulary") -> list[str]:
    """Classes of a vocabulary text; raises :class:`InputError` when it names none."""
    out: dict[str, str] = {}
    for line in text.splitlines():
        name = " ".join(line.split("#", 1)[0].split())
        if name and name.lower() not in out:
            out[name.lower()] = name
    if not out:
        raise InputError(f"{where} names no class: one class a line, '#' starts a comment")
    return list(out.values())


def load_vocabulary(spec: str | os.PathLike[str] = DEFAULT_VOCABULARY) -> list[str]:
    """The classes of ``spec``: ``"default"`` (the shipped indoor vocabulary) or a text file.

    Raises :class:`InputError` for a missing file, a file that is not UTF-8 text (binary data,
    an image...) or one that names no class.
    """
    path = default_vocabulary_path() if str(spec) == DEFAULT_VOCABULARY else Path(spec)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(
            f"vocabulary file {path} not found (pass a text file, one class a line, or 'default')"
        ) from None
    except OSError as exc:
        raise InputError(f"vocabulary file {path} cannot be read: {exc}") from None
    if b"\x00" in data:
        raise InputError(f"vocabulary file {path} is not text (it holds NUL bytes)")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"vocabulary file {path} is not UTF-8 text: {exc}") from None
    return parse_vocabulary(text, f"vocabulary file {path}")
