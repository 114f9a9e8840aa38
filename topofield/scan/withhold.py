"""A copy of a native scan without its answers: what a robot or a phone would have.

A synthetic scan carries its own answers beside the frames: the drawn region layout
(``regions.json``), instance masks (``instances/``, ``instances.json``) and the map's ground
truth (``entrances.json``, ``occupancy.*``, ``synthetic.json``). :func:`withhold_answers`
writes a copy with only the frames, poses and intrinsics (and whichever answers were not
withheld), so a build of the copy must find rooms, names and objects itself; the original stays
where it is as the ground truth (``topofield eval SCENE --truth ORIGINAL``).

```python
copy = withhold_answers("scans/apt", "scans/apt-bare", ("regions", "instances"))
```
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterable
from pathlib import Path

from topofield.errors import InputError
from topofield.scan.folder import (
    GROUND_TRUTH_FILES,
    INSTANCES_DIR,
    INSTANCES_FILE,
    PROPOSED_REGIONS_FILE,
    REGIONS_FILE,
)

__all__ = ["ANSWERS", "link_or_copy", "withhold_answers"]

ANSWERS: dict[str, tuple[str, ...]] = {
    "regions": (REGIONS_FILE, PROPOSED_REGIONS_FILE),
    "instances": (INSTANCES_DIR, INSTANCES_FILE),
}
"""What can be withheld -> the scan's files and folders that hold it."""


def link_or_copy(src: Path, dst: Path) -> None:
    """Hard-link ``src`` at ``dst`` (a scan's frames are read-only inputs), else copy it."""
    try:
        os.link(src, dst)  # the frames are read-only inputs: a hard link costs nothing
    except OSError:
        shutil.copy2(src, dst)


def withhold_answers(
    scan_dir: str | Path, out: str | Path, what: Iterable[str] = ("regions", "instances")
) -> Path:
    """Copy the native scan at ``scan_dir`` to ``out`` without the answers named in ``what``
    (keys of :data:`ANSWERS`) and without the map's ground truth.

    The copy is written beside ``out`` and renamed into place, so an interrupted copy leaves
    nothing at ``out``. Frames are hard-linked where the file system allows.

    Raises:
        InputError: ``scan_dir`` is not a native scan, ``out`` exists, or ``what`` names
            something unknown.
    """
    from topofield.scan.formats.native import is_native

    src, dst = Path(scan_dir), Path(out)
    withheld = set(what)
    unknown = withheld - set(ANSWERS)
    if unknown:
        raise InputError(
            f"cannot withhold {', '.join(sorted(unknown))}: known {', '.join(ANSWERS)}"
        )
    if not is_native(src):
        raise InputError(f"{src} is not a native scan (scan.json); `topofield scan import` first")
    if dst.exists():
        raise InputError(f"{dst} exists; choose a new directory for the copy")
    # the ground truth no build reads (evaluation only) is never copied
    skip = set(GROUND_TRUTH_FILES) | {n for k in withheld for n in ANSWERS[k]}
    tmp = dst.with_name(f".{dst.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        for item in sorted(src.iterdir()):
            if item.name in skip or item.name.startswith("."):
                continue
            if item.is_dir():
                (tmp / item.name).mkdir()
                for f in sorted(item.iterdir()):
                    if f.is_file():
                        link_or_copy(f, tmp / item.name / f.name)
            elif item.is_file():
                shutil.copy2(item, tmp / item.name)  # small metadata: a copy, not a link
        os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dst
