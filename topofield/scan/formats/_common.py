"""Shared pieces of the dataset readers."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from topofield.errors import ScanFormatError
from topofield.scan.camera import Intrinsics
from topofield.scan.folder import REGIONS_FILE
from topofield.scan.frame import Frame
from topofield.scan.instances import InstanceTable
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan

__all__ = [
    "check_depth_size",
    "directory_scan",
    "load_intrinsics_arg",
    "numeric_sort",
    "read_numbers",
    "resize_labels",
    "resize_rgb",
]


def numeric_sort(paths: list[Path]) -> list[Path]:
    """Sort by the last integer in the file stem ("frame12" < "frame100")."""

    def key(p: Path) -> tuple[int, str]:
        nums = re.findall(r"\d+", p.stem)
        return (int(nums[-1]) if nums else -1, p.name)

    return sorted(paths, key=key)


def resize_rgb(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    if rgb.shape[1] == width and rgb.shape[0] == height:
        return rgb
    return np.asarray(
        Image.fromarray(rgb).resize((width, height), Image.Resampling.BILINEAR), dtype=np.uint8
    )


def resize_labels(labels: np.ndarray, width: int, height: int) -> np.ndarray:
    if labels.shape[1] == width and labels.shape[0] == height:
        return labels
    img = Image.fromarray(labels.astype(np.int32), mode="I")
    return np.asarray(img.resize((width, height), Image.Resampling.NEAREST), dtype=np.int32)


def load_intrinsics_arg(
    value: Intrinsics | dict[str, Any] | str | Path,
) -> tuple[Intrinsics, float | None]:
    """Intrinsics from an object, a dict, or a JSON file.

    Accepted JSON shapes: ``{"fx","fy","cx","cy","width","height"[,"depth_scale"]}`` or the
    NICE-SLAM/Replica ``cam_params.json`` ``{"camera": {"w","h","fx","fy","cx","cy","scale"}}``.
    Returns the intrinsics and the depth scale when the source gives one.
    """
    if isinstance(value, Intrinsics):
        return value, None
    where: str | Path = "intrinsics"
    if isinstance(value, (str, Path)):
        where = Path(value)
        try:
            value = json.loads(Path(value).read_text())
        except FileNotFoundError as exc:
            raise ScanFormatError("intrinsics file not found", where) from exc
        except json.JSONDecodeError as exc:
            raise ScanFormatError(f"not valid JSON: {exc}", where) from exc
    if not isinstance(value, dict):
        raise ScanFormatError("intrinsics must be a JSON object", where)
    data = value.get("camera", value)
    try:
        if "w" in data:
            data = {**data, "width": data["w"], "height": data["h"]}
        intr = Intrinsics.from_dict(data)
    except (TypeError, ValueError) as exc:
        raise ScanFormatError(f"malformed intrinsics: {exc}", where) from exc
    scale = data.get("depth_scale", data.get("scale"))
    return intr, (float(scale) if scale is not None else None)


def read_numbers(path: Path, what: str = "file") -> np.ndarray:
    """The whitespace-separated numbers of a text file (float64, flat); ``what`` names the file
    in the error messages."""
    if not path.is_file():
        raise ScanFormatError(f"{what} not found", path)
    try:
        return np.array(path.read_text().split(), dtype=np.float64)
    except ValueError as exc:
        raise ScanFormatError(f"{what} holds a non-number ({exc})", path) from exc


def check_depth_size(
    depth: np.ndarray, width: int, height: int, where: Path, expected: str = "intrinsics say"
) -> np.ndarray:
    """``depth`` when it is ``width`` x ``height``, else an error that says what ``expected`` it."""
    if depth.shape != (height, width):
        raise ScanFormatError(
            f"depth is {depth.shape[1]}x{depth.shape[0]} but {expected} {width}x{height}", where
        )
    return depth


def directory_scan(
    root: Path,
    format: str,
    frame_names: list[str],
    poses: np.ndarray,
    intrinsics: Intrinsics | list[Intrinsics],
    loader: Callable[[int], Frame],
    regions: RegionLayout | None,
    depth_range: tuple[float, float],
    instance_table: InstanceTable | None = None,
) -> Scan:
    """The :class:`Scan` read from the directory ``root`` and named after it.

    ``intrinsics``: one camera per frame, or one for all. ``regions``: the layout, None for
    ``root/regions.json`` when there is one.
    """
    regions_file = root / REGIONS_FILE
    if regions is None and regions_file.is_file():
        regions = RegionLayout.load(regions_file)
    if isinstance(intrinsics, Intrinsics):
        intrinsics = [intrinsics] * len(frame_names)
    return Scan(
        name=root.name,
        frame_names=frame_names,
        poses=poses,
        intrinsics=intrinsics,
        loader=loader,
        regions=regions,
        instance_table=InstanceTable() if instance_table is None else instance_table,
        depth_range=depth_range,
        source=root,
        format=format,
    )
