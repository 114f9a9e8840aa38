"""Record3D ``.r3d`` captures (iPhone / iPad LiDAR) as scans.

An ``.r3d`` file is a zip archive:

```
metadata            JSON: "w", "h" (colour size), "dw", "dh" (depth size), "fps",
                    "K" (3x3 intrinsics of the colour image, column-major, 9 numbers),
                    "poses": one [qx, qy, qz, qw, px, py, pz] per frame
rgbd/<i>.jpg        colour
rgbd/<i>.depth      LZFSE-compressed float32 depth, metres, dh x dw
rgbd/<i>.conf       LZFSE-compressed uint8 confidence (0 low, 1 medium, 2 high), dh x dw
```

Poses are ARKit's: camera-to-world with OpenGL camera axes (x right, y up, z backward) in a
world whose y axis points up (against gravity). They are converted once here to ours (OpenCV
camera axes, z up): ``pose = W @ pose_arkit @ diag(1, -1, -1, 1)`` with ``W`` taking ARKit's
(x, y, z) to our (x, -z, y). Depth readings whose confidence is below ``min_confidence`` count
as missing; colour is resized to the depth's size and K scaled with it. LZFSE comes from the
``lzfse`` package (bindings of Apple's reference implementation).

Every member is bounded before it is used: by its declared size (``ZipInfo.file_size``) and,
streamed, by what it actually inflates to (``ZipFile.read`` would inflate a member whole);
``metadata`` at :data:`MAX_METADATA_BYTES`, a colour JPEG at its raw image size (and its
header must say ``w`` x ``h`` before it is decoded), depth and confidence at their raw frame
size, then LZFSE-decoded into a buffer of exactly that size (the reference decoder's
``lzfse_decode_buffer`` stops when the buffer is full; a block's declared raw size does not
bound what it writes).
"""

from __future__ import annotations

import functools
import io
import json
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from topofield.errors import ScanFormatError
from topofield.image_files import decode_rgb
from topofield.scan.camera import Intrinsics, check_pose
from topofield.scan.formats._common import resize_rgb
from topofield.scan.frame import Frame
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan

__all__ = ["ARKIT_TO_WORLD", "GL_TO_CV", "read_record3d"]

ARKIT_TO_WORLD = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
"""ARKit's y-up world to our z-up world."""
GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])
"""OpenGL camera axes to OpenCV camera axes (either way)."""


MAX_METADATA_BYTES = 32 * 1024 * 1024
"""Largest ``metadata`` member read, bytes (an hour of poses at 60 fps is about 30 MB)."""
MAX_SIDE = 8192
"""Largest colour or depth width / height accepted from the metadata, pixels."""
_CHUNK = 1 << 20


def read_member(zf: zipfile.ZipFile, name: str, cap: int, where: str | Path) -> bytes:
    """Member ``name`` of ``zf``, refused (ScanFormatError) when it declares more than ``cap``
    bytes inflated or inflates to more (streamed: never more than ``cap`` + 1 MiB in memory;
    ``ZipFile.read`` would inflate a member whole, whatever its size)."""
    try:
        info = zf.getinfo(name)
        if info.file_size > cap:
            raise ScanFormatError(
                f"{name} declares {info.file_size} bytes inflated, more than the {cap} allowed",
                where,
            )
        out = bytearray()
        with zf.open(info) as f:
            while chunk := f.read(min(_CHUNK, cap + 1 - len(out)) or 1):
                out += chunk
                if len(out) > cap:
                    raise ScanFormatError(f"{name} inflates to more than {cap} bytes", where)
    except ScanFormatError:
        raise
    except (
        zipfile.BadZipFile,
        zlib.error,
        EOFError,
        OSError,
        NotImplementedError,
        RuntimeError,
    ) as exc:
        raise ScanFormatError(f"cannot read {name} ({type(exc).__name__})", where) from exc
    return bytes(out)


@functools.cache
def _lzfse_decoder() -> Any:
    """``lzfse_decode_buffer`` of the reference library inside the ``lzfse`` module (its C API,
    lzfse.h: decodes into a buffer of a given size and stops when it is full)."""
    import ctypes

    import lzfse

    fn = ctypes.CDLL(lzfse.__file__).lzfse_decode_buffer
    fn.restype = ctypes.c_size_t
    fn.argtypes = [
        ctypes.c_void_p,
        ctypes.c_size_t,
        ctypes.c_char_p,
        ctypes.c_size_t,
        ctypes.c_void_p,
    ]
    return fn


def _decompress(data: bytes, expected: int, where: str) -> bytes:
    """LZFSE ``data`` that must decode to exactly ``expected`` bytes. The output buffer is
    ``expected + 1`` bytes: a stream that would decode to more (an LZFSE bomb: a block's
    declared raw size does not bound what the decoder writes) is refused at that size."""
    import ctypes

    try:
        decode = _lzfse_decoder()
    except (AttributeError, OSError) as exc:  # a build of the module without the C symbols
        raise ScanFormatError(f"cannot LZFSE-decompress ({type(exc).__name__})", where) from exc
    dst = ctypes.create_string_buffer(expected + 1)
    n = decode(dst, expected + 1, data, len(data), None)
    if n == 0 and expected:
        raise ScanFormatError("cannot LZFSE-decompress (corrupt stream)", where)
    if n != expected:
        got = f"more than {expected}" if n > expected else str(n)
        raise ScanFormatError(f"decompresses to {got} bytes, not {expected}", where)
    return dst.raw[:expected]


def _check_image_size(data: bytes, w: int, h: int, where: str) -> None:
    """Refuse a colour image whose header says it is not ``w`` x ``h`` before it is decoded
    (a small JPEG can declare a huge image)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as img:
            size = img.size
    except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError) as exc:
        raise ScanFormatError(f"cannot decode image ({type(exc).__name__})", where) from exc
    if size != (w, h):
        raise ScanFormatError(
            f"colour image is {size[0]}x{size[1]}, the metadata says {w}x{h}", where
        )


def _pose(values: Any, where: str) -> np.ndarray:
    from topofield.scan.formats.rosbag.transforms import quat_to_matrix

    v = np.asarray(values, dtype=np.float64)
    if v.shape != (7,) or not np.all(np.isfinite(v)) or np.linalg.norm(v[:4]) < 1e-6:
        raise ScanFormatError("a pose must be 7 finite numbers [qx, qy, qz, qw, px, py, pz]", where)
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(v[:4])
    m[:3, 3] = v[4:]
    return check_pose(ARKIT_TO_WORLD @ m @ GL_TO_CV, where)


def read_record3d(
    path: str | Path, regions: RegionLayout | None = None, min_confidence: int = 2
) -> Scan:
    """Open a Record3D ``.r3d`` file. ``min_confidence``: the lowest depth confidence kept
    (0, 1 or 2). A ``regions.json`` beside the file (``<name>.regions.json``) is used when
    ``regions`` is None."""
    path = Path(path)
    where = str(path)
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            if "metadata" not in names:
                raise ScanFormatError("not a Record3D capture (no metadata entry)", path)
            meta = json.loads(read_member(zf, "metadata", MAX_METADATA_BYTES, path).decode("utf-8"))
    except zipfile.BadZipFile as exc:
        raise ScanFormatError(f"not a Record3D .r3d file (not a zip archive: {exc})", path) from exc
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ScanFormatError(f"metadata is not valid JSON ({exc})", path) from exc
    if not isinstance(meta, dict):
        raise ScanFormatError("metadata must be a JSON object", path)
    try:
        w, h = int(meta["w"]), int(meta["h"])
        dw, dh = int(meta.get("dw", w)), int(meta.get("dh", h))
        k = np.asarray(meta["K"], dtype=np.float64).reshape(3, 3).T  # column-major
        color_intr = Intrinsics.from_matrix(k, w, h)
        raw_poses = list(meta["poses"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ScanFormatError(f"malformed metadata ({type(exc).__name__}: {exc})", path) from exc
    if not all(0 < v <= MAX_SIDE for v in (w, h, dw, dh)):
        raise ScanFormatError(
            f"image sizes {w}x{h} (colour) and {dw}x{dh} (depth) must be 1-{MAX_SIDE} pixels", path
        )
    intr = color_intr.scaled(dw, dh) if (dw, dh) != (w, h) else color_intr
    frames = sorted(
        int(n[5:-6]) for n in names if n.startswith("rgbd/") and n.endswith(".depth")
        and n[5:-6].isdigit()
    )  # fmt: skip
    if not frames:
        raise ScanFormatError("the capture holds no rgbd/<i>.depth frames", path)
    if len(raw_poses) < frames[-1] + 1:
        raise ScanFormatError(
            f"metadata has {len(raw_poses)} poses but frames go up to {frames[-1]}", path
        )
    for i in frames:
        if f"rgbd/{i}.jpg" not in names:
            raise ScanFormatError(f"frame {i} has depth but no rgbd/{i}.jpg", path)
    poses = np.stack([_pose(raw_poses[i], f"{where} (pose {i})") for i in frames])
    if regions is None:
        side = path.with_name(path.stem + ".regions.json")
        if side.is_file():
            regions = RegionLayout.load(side)

    def load(j: int) -> Frame:
        i = frames[j]
        loc = f"{where}: rgbd/{i}"
        # every member capped by its declared and its inflated size: a colour JPEG by the
        # raw size of its image, depth / confidence by their raw size (LZFSE stays close to
        # it on incompressible data) and then decoded into a buffer of exactly that size
        with zipfile.ZipFile(path) as zf:
            jpg = read_member(zf, f"rgbd/{i}.jpg", w * h * 3 + _CHUNK, where)
            depth_z = read_member(zf, f"rgbd/{i}.depth", dw * dh * 4 + _CHUNK, where)
            conf_z = (
                read_member(zf, f"rgbd/{i}.conf", dw * dh + _CHUNK, where)
                if f"rgbd/{i}.conf" in names
                else None
            )
        _check_image_size(jpg, w, h, f"{loc}.jpg")
        rgb = decode_rgb(jpg, f"{loc}.jpg")
        depth_raw = _decompress(depth_z, dw * dh * 4, f"{loc}.depth")
        depth = np.frombuffer(depth_raw, dtype="<f4").reshape(dh, dw).astype(np.float32)
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
        if conf_z is not None:
            conf_raw = _decompress(conf_z, dw * dh, f"{loc}.conf")
            conf = np.frombuffer(conf_raw, dtype=np.uint8).reshape(dh, dw)
            depth = np.where(conf >= min_confidence, depth, 0.0).astype(np.float32)
        return Frame(j, f"{i:06d}", resize_rgb(rgb, dw, dh), depth, poses[j], intr)

    return Scan(
        name=path.stem,
        frame_names=[f"{i:06d}" for i in frames],
        poses=poses,
        intrinsics=[intr] * len(frames),
        loader=load,
        regions=regions,
        depth_range=(0.05, 6.0),
        source=path,
        format="record3d",
    )
