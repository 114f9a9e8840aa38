"""Matterport3D undistorted images with regions from the ``.house`` file.

```
<house>/undistorted_camera_parameters/<house>.conf   intrinsics + camera-to-world per image
<house>/undistorted_color_images/<name>.jpg
<house>/undistorted_depth_images/<name>.png          uint16, 0.25 mm per unit (/ 4000)
<house>/house_segmentations/<house>.house            regions (R), floor polygons (S, V)
```
The ``.conf`` poses take Matterport's canonical camera (looking down -z, y up, image origin at
the bottom-left) to the world (z up). We convert to OpenCV axes (``pose @ diag(1, -1, -1, 1)``)
and measure ``cy`` from the top (``cy' = height - 1 - cy``), as the dataset documentation
describes. Region labels follow the documented one-letter codes ('a' bathroom, 'b' bedroom,
'k' kitchen, ...); regions labelled '-' (none) or 'Z' (junk) are dropped.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from topofield.errors import ScanFormatError
from topofield.image_files import read_depth_png, read_rgb
from topofield.scan.camera import Intrinsics, check_pose
from topofield.scan.formats._common import check_depth_size, directory_scan, resize_rgb
from topofield.scan.frame import Frame
from topofield.scan.regions import Region, RegionLayout
from topofield.scan.scan import Scan

__all__ = ["MATTERPORT_DEPTH_SCALE", "REGION_CODES", "read_house_regions", "read_matterport"]

MATTERPORT_DEPTH_SCALE = 4000.0
GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])

REGION_CODES: dict[str, str] = {
    "a": "bathroom",
    "b": "bedroom",
    "c": "closet",
    "d": "dining room",
    "e": "entryway",
    "f": "family room",
    "g": "garage",
    "h": "hallway",
    "i": "library",
    "j": "laundry room",
    "k": "kitchen",
    "l": "living room",
    "m": "meeting room",
    "n": "lounge",
    "o": "office",
    "p": "porch",
    "r": "rec room",
    "s": "stairs",
    "t": "toilet",
    "u": "utility room",
    "v": "tv room",
    "w": "workout room",
    "x": "outdoor area",
    "y": "balcony",
    "z": "other room",
    "B": "bar",
    "C": "classroom",
    "D": "dining booth",
    "S": "spa",
}
"""Matterport3D region label codes (dataset documentation) -> our region names."""


def _records(path: Path) -> Iterator[tuple[int, str, list[str]]]:
    """(line number from 1, line, its fields) of each non-blank line of a text file."""
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        fields = line.split()
        if fields:
            yield lineno, line, fields


def _find(root: Path, sub: str, pattern: str) -> list[Path]:
    return (
        sorted((root / sub).glob(pattern)) if (root / sub).is_dir() else sorted(root.glob(pattern))
    )


def read_house_regions(path: str | Path, level: int | None = None) -> RegionLayout:
    """Regions of a ``.house`` file as 2D polygons (their floor surfaces) with z ranges.

    Args:
        path: the ``.house`` file.
        level: keep only regions on this level index (None = all levels).
    """
    path = Path(path)
    if not path.is_file():
        raise ScanFormatError("house file not found", path)
    regions: dict[int, tuple[str, int, float, float]] = {}
    surfaces: dict[int, int] = {}  # surface index -> region index
    verts: dict[int, list[tuple[int, float, float]]] = {}  # surface -> (vertex index, x, y)
    for lineno, line, f in _records(path):
        try:
            if f[0] == "R":
                # R region_index level_index 0 0 label px py pz xlo ylo zlo xhi yhi zhi height ...
                regions[int(f[1])] = (f[5], int(f[2]), float(f[11]), float(f[14]))
            elif f[0] == "S":
                surfaces[int(f[1])] = int(f[2])
            elif f[0] == "V":
                verts.setdefault(int(f[2]), []).append((int(f[1]), float(f[4]), float(f[5])))
        except (IndexError, ValueError) as exc:
            raise ScanFormatError(
                f"line {lineno} is malformed ({exc}): {line[:80]!r}", path
            ) from exc
    if not regions:
        raise ScanFormatError("no region (R) records", path)
    best: dict[int, np.ndarray] = {}
    for surf, rid in surfaces.items():
        vs = sorted(verts.get(surf, []))
        if len(vs) < 3:
            continue
        poly = np.array([[x, y] for _, x, y in vs])
        area = 0.5 * abs(
            np.dot(poly[:, 0], np.roll(poly[:, 1], -1))
            - np.dot(poly[:, 1], np.roll(poly[:, 0], -1))
        )
        prev = best.get(rid)
        if prev is None or area > _area(prev):
            best[rid] = poly
    out = []
    for rid in sorted(regions):
        code, lev, zlo, zhi = regions[rid]
        if code in ("-", "Z") or rid not in best or (level is not None and lev != level):
            continue
        label = REGION_CODES.get(code)
        if label is None:
            raise ScanFormatError(f"region {rid} has unknown label code {code!r}", path)
        out.append(Region(rid, label, best[rid], z_min=zlo, z_max=zhi))
    if not out:
        raise ScanFormatError("no labelled region with a floor polygon", path)
    return RegionLayout(out)


def _area(poly: np.ndarray) -> float:
    return float(
        0.5
        * abs(
            np.dot(poly[:, 0], np.roll(poly[:, 1], -1))
            - np.dot(poly[:, 1], np.roll(poly[:, 0], -1))
        )
    )


def read_matterport(
    path: str | Path,
    regions: RegionLayout | None = None,
    house: str | Path | None = None,
    level: int | None = None,
    depth_scale: float = MATTERPORT_DEPTH_SCALE,
    depth_range: tuple[float, float] = (0.1, 10.0),
) -> Scan:
    """Open a Matterport3D house (see the module docstring).

    Args:
        path: the house directory.
        regions: overrides the ``.house`` regions.
        house: the ``.house`` file (default: ``house_segmentations/*.house``).
        level: keep regions of one level only.
    """
    root = Path(path)
    confs = _find(root, "undistorted_camera_parameters", "*.conf")
    if not confs:
        raise ScanFormatError("no undistorted_camera_parameters/*.conf", root)
    conf = confs[0]
    color_dir = root / "undistorted_color_images"
    depth_dir = root / "undistorted_depth_images"
    names: list[tuple[str, str]] = []
    poses: list[np.ndarray] = []
    ks: list[np.ndarray] = []
    k = None
    for lineno, _line, f in _records(conf):
        try:
            if f[0] == "intrinsics_matrix":
                k = np.array(f[1:10], dtype=np.float64).reshape(3, 3)
            elif f[0] == "depth_directory":
                depth_dir = root / f[1]
            elif f[0] == "color_directory":
                color_dir = root / f[1]
            elif f[0] == "scan":
                if k is None:
                    raise ScanFormatError(f"line {lineno}: scan before any intrinsics_matrix", conf)
                pose = np.array(f[3:19], dtype=np.float64).reshape(4, 4)
                poses.append(check_pose(pose, f"{conf} (line {lineno})") @ GL_TO_CV)
                names.append((f[1], f[2]))
                ks.append(k)
        except (IndexError, ValueError) as exc:
            raise ScanFormatError(f"line {lineno} is malformed ({exc})", conf) from exc
    if not names:
        raise ScanFormatError("no scan lines", conf)
    for sub in (color_dir, depth_dir):
        if not sub.is_dir():
            raise ScanFormatError("image directory missing", sub)
    # image size from the first depth image (all Matterport images are 1280x1024)
    d0 = read_depth_png(depth_dir / names[0][0], depth_scale)
    h, w = d0.shape
    intrinsics = [
        Intrinsics(fx=kk[0, 0], fy=kk[1, 1], cx=kk[0, 2], cy=(h - 1) - kk[1, 2], width=w, height=h)
        for kk in ks
    ]
    if regions is None:
        if house is None:
            houses = _find(root, "house_segmentations", "*.house")
            house = houses[0] if houses else None
        if house is not None:
            regions = read_house_regions(house, level)

    def load(i: int) -> Frame:
        dname, cname = names[i]
        depth = check_depth_size(
            read_depth_png(depth_dir / dname, depth_scale),
            w,
            h,
            depth_dir / dname,
            expected="the first frame's is",
        )
        rgb = resize_rgb(read_rgb(color_dir / cname), w, h)
        return Frame(i, Path(cname).stem, rgb, depth, poses[i], intrinsics[i])

    frame_names = [Path(c).stem for _, c in names]
    return directory_scan(
        root, "matterport3d", frame_names, np.stack(poses), intrinsics, load, regions, depth_range
    )
