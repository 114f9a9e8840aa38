"""Storeys in text: "kitchen on the first floor", "bed in bedroom 2 on floor 2", "the bathroom
upstairs" (issue 27).

Storeys are named from the bottom, as in US usage: index 0 is "floor 1", the "first floor" and
the "ground floor"; index 1 is "floor 2", the "second floor"; "the top floor" is the highest.
"upstairs" and "downstairs" are one storey above / below the storey a plan starts on (the
lowest storey when there is no start). A phrase naming a storey the scene does not have is an
:class:`~topofield.errors.InputError` ("the scene has 2 floors").

```python
named_floor("kitchen on the first floor", floor_count=2)  # FloorPhrase(floor=0, rest="kitchen")
named_floor("the bathroom upstairs", 2, from_floor=0)     # FloorPhrase(floor=1, rest="the bathroom")
```
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from topofield.errors import InputError

__all__ = ["FloorPhrase", "floor_name", "named_floor"]

_ORDINALS = {
    "first": 1,
    "ground": 1,
    "second": 2,
    "third": 3,
    "fourth": 4,
    "fifth": 5,
    "sixth": 6,
    "seventh": 7,
    "eighth": 8,
    "ninth": 9,
    "tenth": 10,
}
_STOREY = r"(?:floor|storey|story|level)"
_PREFIX = r"(?:(?:on|at|of|in)\s+)?(?:the\s+)?"
_PATTERNS = (
    # "on floor 2", "floor 2", "on level 3"
    re.compile(rf"(?<![a-z0-9]){_PREFIX}{_STOREY}\s+(?P<num>\d+)(?![a-z0-9])"),
    # "on the 2nd floor", "the 1st storey"
    re.compile(rf"(?<![a-z0-9]){_PREFIX}(?P<num>\d+)(?:st|nd|rd|th)\s+{_STOREY}(?![a-z0-9])"),
    # "on the first floor", "on the ground floor", "the top floor"
    re.compile(
        rf"(?<![a-z0-9]){_PREFIX}(?P<word>{'|'.join(_ORDINALS)}|top)\s+{_STOREY}(?![a-z0-9])"
    ),
    # "upstairs", "downstairs"
    re.compile(r"(?<![a-z0-9])(?P<rel>upstairs|downstairs)(?![a-z0-9])"),
)


@dataclass(frozen=True)
class FloorPhrase:
    """The storey a text names, and the text without the phrase."""

    floor: int | None
    """Storey index (0 the lowest); None: the text names no storey."""
    rest: str
    """The text with the storey phrase taken out (whitespace collapsed)."""
    phrase: str | None = None
    """The words that named the storey."""


def floor_name(index: int) -> str:
    """The name of storey ``index``: "floor 1" for the lowest."""
    return f"floor {index + 1}"


def _floors(n: int) -> str:
    return f"{n} floor" if n == 1 else f"{n} floors"


def named_floor(text: str, floor_count: int, from_floor: int | None = None) -> FloorPhrase:
    """The storey ``text`` names, if any, for a scene of ``floor_count`` storeys; ``from_floor``:
    the storey "upstairs" / "downstairs" are relative to (None: the lowest).

    Raises :class:`InputError` when the phrase names a storey the scene does not have."""
    low = text.lower()
    for pattern in _PATTERNS:
        m = pattern.search(low)
        if m is None:
            continue
        groups = m.groupdict()
        base = 0 if from_floor is None else from_floor
        if groups.get("num") is not None:
            number = int(groups["num"])
            index = number - 1
        elif groups.get("word") is not None:
            word = groups["word"]
            index = floor_count - 1 if word == "top" else _ORDINALS[word] - 1
        else:
            index = base + (1 if groups["rel"] == "upstairs" else -1)
        phrase = m.group(0).strip()
        if not 0 <= index < floor_count:
            where = f" from {floor_name(base)}" if groups.get("rel") is not None else ""
            raise InputError(
                f"{phrase!r}{where} names a floor the scene does not have: the scene has "
                f"{_floors(floor_count)} (floor 1 is the lowest, the ground floor)"
            )
        rest = " ".join((text[: m.start()] + " " + text[m.end() :]).split())
        return FloorPhrase(index, rest, phrase)
    return FloorPhrase(None, text)
