"""A stretch of a native scan's walk as a scan of its own: the frames a robot sends later.

``topofield update SCENE FRAMES`` folds new posed frames into a built scene, and a live robot
sends its walk a stretch at a time. :func:`slice_frames` cuts a recorded walk into such
stretches: the frames ``start:stop`` (Python slice semantics, in walk order) with their poses
(and the exact poses of a perturbed synthetic scan), the intrinsics, the region layout, the
instance table and the ground truth, so that each part is a native scan any command reads and
the whole scan stays the ground truth.

```python
slice_frames("scans/apt", "scans/apt-first", stop=100)    # build from this
slice_frames("scans/apt", "scans/apt-rest", start=100)    # then `topofield update` with this
```
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from topofield.atomic_files import atomic_directory
from topofield.errors import InputError
from topofield.scan._files import read_json
from topofield.scan.folder import DEPTH_DIR, INSTANCES_DIR, POSES_FILE, RGB_DIR, SCAN_FILE
from topofield.scan.ground_truth import EXACT_POSES
from topofield.scan.withhold import link_or_copy

__all__ = ["parse_frame_range", "slice_frames"]


def parse_frame_range(text: str) -> tuple[int | None, int | None]:
    """``"START:STOP"`` (either side may be empty or negative, as in Python) -> the two bounds.

    Raises:
        InputError: the text is not ``START:STOP`` of whole numbers.
    """
    head, sep, tail = text.partition(":")
    if not sep:
        raise InputError(f"frame range {text!r}: expected START:STOP, e.g. 0:75 or 75:")
    try:
        return (int(head) if head.strip() else None, int(tail) if tail.strip() else None)
    except ValueError:
        raise InputError(f"frame range {text!r}: START and STOP must be whole numbers") from None


def slice_frames(
    scan_dir: str | Path, out: str | Path, start: int | None = None, stop: int | None = None
) -> tuple[Path, int]:
    """Write the frames ``start:stop`` of the native scan at ``scan_dir`` as a native scan at
    ``out``; returns ``out`` and the number of frames in it.

    Images are hard-linked where the file system allows; the copy is built under a temporary
    name and renamed into place, so an interrupted slice leaves nothing at ``out``.

    Raises:
        InputError: ``scan_dir`` is not a native scan, ``out`` exists, or the range holds no
            frame.
    """
    from topofield.scan.formats.native import is_native

    src, dst = Path(scan_dir), Path(out)
    if not is_native(src):
        raise InputError(f"{src} is not a native scan (scan.json); `topofield scan import` first")
    if dst.exists():
        raise InputError(f"{dst} exists; choose a new directory for the slice")
    meta = read_json(src / SCAN_FILE, f"not a topofield scan ({SCAN_FILE} missing)")
    names = [str(n) for n in meta.get("frames", [])]
    keep = range(len(names))[slice(start, stop)]
    if len(keep) == 0:
        raise InputError(f"frames {start}:{stop} of {src} hold no frame (it has {len(names)})")
    kept = [names[i] for i in keep]
    per_frame = {RGB_DIR, DEPTH_DIR, INSTANCES_DIR}
    pose_files = {POSES_FILE, EXACT_POSES}
    with atomic_directory(dst, overwrite=False) as tmp:
        for item in sorted(src.iterdir()):
            if item.name.startswith(".") or item.name == SCAN_FILE:
                continue
            if item.name in per_frame and item.is_dir():
                (tmp / item.name).mkdir()
                wanted = set(kept)
                for f in sorted(item.iterdir()):
                    if f.is_file() and f.stem in wanted:
                        link_or_copy(f, tmp / item.name / f.name)
            elif item.name in pose_files and item.is_file():
                lines = [ln for ln in item.read_text().splitlines() if ln.strip()]
                if len(lines) != len(names):
                    raise InputError(
                        f"{item} has {len(lines)} poses for {len(names)} frames; "
                        "`topofield scan check` says more"
                    )
                (tmp / item.name).write_text("".join(lines[i] + "\n" for i in keep))
            elif item.is_file():
                shutil.copy2(item, tmp / item.name)  # small metadata: a copy, not a link
        (tmp / SCAN_FILE).write_text(json.dumps({**meta, "frames": kept}, indent=1) + "\n")
    return dst, len(kept)
