"""The native scan format (the README, "Your own scan"), reader and streaming writer.

The folder's layout (file and folder names) is :mod:`topofield.scan.folder`'s; this module
reads and writes ``scan.json`` (``{"format": "topofield-scan", "version": 1, ...}``), the
poses and the frames' images in it.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import TracebackType

import numpy as np

from topofield.atomic_files import atomic_directory, atomic_write_text
from topofield.errors import ScanFormatError
from topofield.image_files import (
    read_depth_png,
    read_label_png,
    read_rgb,
    write_depth_png,
    write_label_png,
    write_rgb,
)
from topofield.scan._files import read_json
from topofield.scan.camera import Intrinsics, check_pose
from topofield.scan.folder import (
    DEPTH_DIR,
    INSTANCES_DIR,
    INSTANCES_FILE,
    POSES_FILE,
    REGIONS_FILE,
    RGB_DIR,
    SCAN_FILE,
    ScanFolder,
)
from topofield.scan.formats._common import check_depth_size, directory_scan, read_numbers
from topofield.scan.frame import Frame
from topofield.scan.instances import InstanceTable
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan

__all__ = ["NativeScanWriter", "is_native", "read_native", "read_poses_txt", "write_native"]

FORMAT_NAME = "topofield-scan"
FORMAT_VERSION = 1


def is_native(path: Path) -> bool:
    return (Path(path) / SCAN_FILE).is_file()


def read_poses_txt(path: Path, expected: int | None = None) -> np.ndarray:
    """Read a text file of poses: 16 numbers per pose, row-major (one or four lines each)."""
    path = Path(path)
    values = read_numbers(path, "pose file")
    if values.size % 16:
        raise ScanFormatError(f"pose file holds {values.size} numbers, not a multiple of 16", path)
    poses = values.reshape(-1, 4, 4)
    if expected is not None and len(poses) != expected:
        raise ScanFormatError(
            f"pose file has {len(poses)} poses but the scan lists {expected} frames", path
        )
    for i, pose in enumerate(poses):
        check_pose(pose, f"{path} (pose {i})")
    return poses


def _find_image(folder: ScanFolder, stem: str) -> Path:
    candidates = folder.rgb_candidates(stem)
    for p in candidates:
        if p.is_file():
            return p
    raise ScanFormatError(f"no image for frame {stem!r} (.png or .jpg)", candidates[0])


def read_native(path: str | Path, regions: RegionLayout | None = None) -> Scan:
    """Open a native scan. ``regions`` overrides the scan's own ``regions.json``."""
    root = Path(path)
    folder = ScanFolder(root)
    meta_path = folder.path(SCAN_FILE)
    meta = read_json(meta_path, f"not a topofield scan ({SCAN_FILE} missing)")
    if meta.get("format") != FORMAT_NAME:
        raise ScanFormatError(
            f"format is {meta.get('format')!r}, expected {FORMAT_NAME!r}", meta_path
        )
    if meta.get("version") != FORMAT_VERSION:
        raise ScanFormatError(
            f"scan format version {meta.get('version')} is not supported (this reader reads {FORMAT_VERSION})",
            meta_path,
        )
    try:
        intr = Intrinsics.from_dict(meta["intrinsics"])
        depth_scale = float(meta.get("depth_scale", 1000.0))
        names = [str(n) for n in meta["frames"]]
        depth_range = tuple(float(x) for x in meta.get("depth_range", (0.1, 10.0)))
    except (KeyError, TypeError, ValueError) as exc:
        raise ScanFormatError(f"malformed scan metadata: {exc}", meta_path) from exc
    if not depth_scale > 0:
        raise ScanFormatError("depth_scale must be positive", meta_path)
    if not names:
        raise ScanFormatError("scan lists no frames", meta_path)
    poses = read_poses_txt(folder.path(POSES_FILE), expected=len(names))
    for sub in (RGB_DIR, DEPTH_DIR):
        if not (root / sub).is_dir():
            raise ScanFormatError(f"{sub}/ directory missing", root / sub)
    n_depth = sum(1 for _ in folder.path(DEPTH_DIR).glob("*.png"))
    if n_depth < len(names):
        missing = next((n for n in names if not folder.depth(n).is_file()), None)
        raise ScanFormatError(
            f"{DEPTH_DIR}/ holds {n_depth} PNGs but {SCAN_FILE} lists {len(names)} frames"
            + (f" (no {missing}.png)" if missing else ""),
            folder.path(DEPTH_DIR),
        )
    instances_file = folder.path(INSTANCES_FILE)
    table = InstanceTable.load(instances_file) if instances_file.exists() else InstanceTable()
    has_instances = folder.path(INSTANCES_DIR).is_dir()

    def load(i: int) -> Frame:
        name = names[i]
        rgb_path = _find_image(folder, name)
        rgb = read_rgb(rgb_path)
        depth = read_depth_png(folder.depth(name), depth_scale)
        if rgb.shape[:2] != depth.shape:
            raise ScanFormatError(
                f"colour is {rgb.shape[1]}x{rgb.shape[0]} but depth is {depth.shape[1]}x{depth.shape[0]}",
                rgb_path,
            )
        check_depth_size(depth, intr.width, intr.height, folder.depth(name))
        inst = None
        inst_path = folder.instances(name)
        if has_instances and inst_path.is_file():
            inst = read_label_png(inst_path)
            if inst.shape != depth.shape:
                raise ScanFormatError("instance image size differs from depth", inst_path)
        return Frame(i, name, rgb, depth, poses[i], intr, inst)

    return directory_scan(
        root, "native", names, poses, intr, load, regions, (depth_range[0], depth_range[1]), table
    )


class NativeScanWriter:
    """Write a native scan frame by frame; the directory appears atomically on ``close()``.

    ```python
    with NativeScanWriter(out, intrinsics) as w:
        for frame in frames:
            w.add(frame)
        w.set_regions(layout)
    ```
    On an exception inside the ``with`` block nothing is left at ``out``.
    """

    def __init__(
        self,
        out: str | Path,
        intrinsics: Intrinsics,
        depth_scale: float = 1000.0,
        depth_range: tuple[float, float] = (0.1, 10.0),
        rgb_ext: str = ".png",
    ) -> None:
        self.out = Path(out)
        self.intrinsics = intrinsics
        self.depth_scale = depth_scale
        self.depth_range = depth_range
        self.rgb_ext = rgb_ext
        self._names: list[str] = []
        self._poses: list[np.ndarray] = []
        self._ctx = atomic_directory(self.out)
        self.dir = self._ctx.__enter__()
        self._folder = ScanFolder(self.dir)
        for sub in (self._folder.path(RGB_DIR), self._folder.path(DEPTH_DIR)):
            sub.mkdir()
        self._closed = False

    def add(self, frame: Frame, name: str | None = None) -> str:
        name = name or f"{len(self._names):06d}"
        if frame.intrinsics != self.intrinsics:
            raise ValueError("all frames of a native scan share one camera")
        check_pose(frame.pose, f"frame {name}")
        write_rgb(self._folder.rgb(name, self.rgb_ext), frame.rgb)
        write_depth_png(self._folder.depth(name), frame.depth, self.depth_scale)
        if frame.instances is not None:
            self._folder.path(INSTANCES_DIR).mkdir(exist_ok=True)
            write_label_png(self._folder.instances(name), frame.instances)
        self._names.append(name)
        self._poses.append(np.asarray(frame.pose, dtype=np.float64))
        return name

    def set_regions(self, regions: RegionLayout) -> None:
        regions.save(self._folder.path(REGIONS_FILE))

    def set_instances(self, table: InstanceTable) -> None:
        table.save(self._folder.path(INSTANCES_FILE))

    def extra_path(self, name: str) -> Path:
        """Path inside the scan for an extra file (ground truth: a name of
        :mod:`topofield.scan.folder`) written before close."""
        return self._folder.path(name)

    def close(self) -> Path:
        if self._closed:
            return self.out
        if not self._names:
            raise ValueError("a scan needs at least one frame")
        meta = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "intrinsics": self.intrinsics.to_dict(),
            "depth_scale": self.depth_scale,
            "depth_range": list(self.depth_range),
            "frames": self._names,
        }
        lines = [" ".join(f"{v:.9g}" for v in p.ravel()) for p in self._poses]
        atomic_write_text(self._folder.path(POSES_FILE), "\n".join(lines) + "\n")
        atomic_write_text(self._folder.path(SCAN_FILE), json.dumps(meta, indent=1))
        self._closed = True
        self._ctx.__exit__(None, None, None)
        return self.out

    def abort(self, exc: BaseException | None = None) -> None:
        if not self._closed:
            self._closed = True
            err = exc or RuntimeError("aborted")
            try:
                self._ctx.__exit__(type(err), err, err.__traceback__)
            except BaseException as raised:  # the context re-raises what it was given
                if raised is not err:
                    raise

    def __enter__(self) -> NativeScanWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None:
            self.close()
        else:
            self.abort(exc)


def write_native(scan: Scan, out: str | Path, depth_scale: float = 1000.0) -> Path:
    """Copy any scan (from any reader) to the native format."""
    intr = scan.intrinsics[0]
    if any(i != intr for i in scan.intrinsics):
        raise ValueError("the native format holds one camera; this scan has several")
    with NativeScanWriter(out, intr, depth_scale, scan.depth_range) as w:
        for frame in scan:
            w.add(frame, frame.name)
        if scan.regions is not None:
            w.set_regions(scan.regions)
        if len(scan.instance_table):
            w.set_instances(scan.instance_table)
    return Path(out)
