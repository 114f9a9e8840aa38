"""Shared pieces of the dataset readers."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from topofield.errors import ScanFormatError
from topofield.scan.camera import Intrinsics

__all__ = ["load_intrinsics_arg", "numeric_sort", "resize_labels", "resize_rgb"]


def numeric_sort(paths: list[Path]) -> list[Path]:
    """Sort by the last integer in the file stem ("frame12" < "frame100")."""

    def key(p: Path) -> tuple[int, str]:
        nums = re.findall(r"\d+", p.stem)
        return (int(nums[-1]) if nums else -1, p.name)

    return sorted(paths, key=key)


def resize_rgb(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    if rgb.shape[1] == width and rgb.shape[0] == height:
        return rgb
    return np.asarray(Image.fromarray(rgb).resize((width, height), Image.BILINEAR), dtype=np.uint8)


def resize_labels(labels: np.ndarray, width: int, height: int) -> np.ndarray:
    if labels.shape[1] == width and labels.shape[0] == height:
        return labels
    img = Image.fromarray(labels.astype(np.int32), mode="I")
    return np.asarray(img.resize((width, height), Image.NEAREST), dtype=np.int32)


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
