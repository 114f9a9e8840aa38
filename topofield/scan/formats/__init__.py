"""One reader per on-disk scan format, and :func:`open_scan` that picks one.

Every reader returns a :class:`~topofield.scan.Scan` in our conventions (metres, z up, OpenCV
camera axes, camera-to-world poses) whatever its dataset uses on disk.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

from topofield.errors import ScanFormatError, UnknownNameError
from topofield.scan.formats.native import NativeScanWriter, is_native, read_native, write_native
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan

__all__ = [
    "FORMATS",
    "NativeScanWriter",
    "detect_format",
    "open_scan",
    "read_native",
    "write_native",
]


def _lazy(module: str, func: str) -> Callable[..., Scan]:
    def call(*args: Any, **kwargs: Any) -> Scan:
        import importlib

        mod = importlib.import_module(f"topofield.scan.formats.{module}")
        return cast(Scan, getattr(mod, func)(*args, **kwargs))

    return call


FORMATS: dict[str, Callable[..., Scan]] = {
    "native": read_native,
    "replica": _lazy("replica", "read_replica"),
    "scannet": _lazy("scannet", "read_scannet"),
    "matterport3d": _lazy("matterport", "read_matterport"),
    "rosbag": _lazy("rosbag", "read_rosbag"),
    "record3d": _lazy("record3d", "read_record3d"),
}
"""Format name -> reader ``(path, regions=None, **options) -> Scan``."""


def detect_format(path: str | Path) -> str:
    """Guess a scan's format from the files it holds (a directory, a ``.bag``, ``.mcap`` or
    ``.r3d``)."""
    p = Path(path)
    if not p.exists():
        raise ScanFormatError("scan directory not found", p)
    if p.is_file():
        if p.suffix in (".bag", ".mcap"):
            return "rosbag"
        if p.suffix == ".r3d":
            return "record3d"
        raise ScanFormatError(
            "a scan file must be a ROS 1 .bag, a ROS 2 .mcap or a Record3D .r3d (other scans "
            "are directories)",
            p,
        )
    if (p / "metadata.yaml").is_file():
        return "rosbag"
    if is_native(p):
        return "native"
    if (p / "traj.txt").is_file() and (p / "results").is_dir():
        return "replica"
    if (p / "color").is_dir() and (p / "pose").is_dir():
        return "scannet"
    if (p / "undistorted_camera_parameters").is_dir() or list(p.glob("*.conf")):
        return "matterport3d"
    raise ScanFormatError(
        "cannot tell the scan format (expected scan.json, traj.txt + results/, color/ + pose/, "
        f"or undistorted_camera_parameters/); pass one of {sorted(FORMATS)} explicitly",
        p,
    )


def open_scan(
    path: str | Path,
    format: str = "auto",
    regions: str | Path | RegionLayout | None = None,
    **options: Any,
) -> Scan:
    """Open a scan in any known format.

    Args:
        path: the scan directory.
        format: a name from :data:`FORMATS`, or ``"auto"`` to detect it.
        regions: a separate region layout (``regions.json`` path or object) that overrides the
            scan's own; works for every format.
        options: reader-specific options (e.g. ``intrinsics=`` for Replica).
    """
    name = detect_format(path) if format == "auto" else format
    if name not in FORMATS:
        raise UnknownNameError(f"unknown scan format {name!r}; known: {sorted(FORMATS)}")
    layout = RegionLayout.load(regions) if isinstance(regions, (str, Path)) else regions
    return FORMATS[name](Path(path), regions=layout, **options)
