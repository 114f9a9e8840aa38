"""Image files of scans: colour (PNG/JPEG), 16-bit depth and label PNGs, with clear errors.

Every decoder works on bytes (files are read whole first, so a corrupt file leaks no handle)
and raises :class:`~topofield.errors.ScanFormatError` naming ``where`` (a path or a request
field) and what is wrong. Writers go through :func:`topofield.atomic_files.atomic_write_bytes`.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from topofield.atomic_files import atomic_write_bytes
from topofield.errors import ScanFormatError

__all__ = [
    "decode_depth_png",
    "decode_label_png",
    "decode_rgb",
    "decode_uint16_png",
    "read_depth_png",
    "read_label_png",
    "read_rgb",
    "write_depth_png",
    "write_label_png",
    "write_rgb",
]

Image.MAX_IMAGE_PIXELS = 64_000_000  # refuse decompression bombs (~8k x 8k)


def _decode(data: bytes, where: str | Path) -> Image.Image:
    try:
        img = Image.open(io.BytesIO(data))
        img.load()
    except Image.DecompressionBombError as exc:
        raise ScanFormatError(f"image too large ({exc})", where) from exc
    except UnidentifiedImageError:  # PIL's message names its BytesIO, not the input
        raise ScanFormatError(
            "cannot decode image (not an image format PIL reads: PNG, JPEG, ...)", where
        ) from None
    except (OSError, SyntaxError, ValueError) as exc:
        raise ScanFormatError(f"cannot decode image ({exc})", where) from exc
    return img


def _read(path: Path) -> bytes:
    if not path.is_file():
        raise ScanFormatError("image file not found", path)
    try:
        return path.read_bytes()
    except OSError as exc:
        raise ScanFormatError(f"cannot read image ({exc})", path) from exc


_WIDE_MODES = ("I", "I;16", "I;16B", "I;16L", "F")
"""PIL modes of 16/32-bit single-channel images: depth or labels, never colour."""


def decode_rgb(data: bytes, where: str | Path = "image") -> np.ndarray:
    """PNG/JPEG bytes -> (H, W, 3) uint8 (grey and RGBA are converted; a 16/32-bit
    single-channel image, e.g. a depth map given as colour, is an error, not clipped to 255)."""
    img = _decode(data, where)
    if img.mode in _WIDE_MODES:
        raise ScanFormatError(
            f"colour image must be 8-bit (RGB, RGBA, grey or palette), got PIL mode {img.mode!r}"
            " (a depth or label image?)",
            where,
        )
    return np.asarray(img.convert("RGB"), dtype=np.uint8)


def read_rgb(path: Path) -> np.ndarray:
    """Read a colour image as (H, W, 3) uint8 (grey and RGBA are converted)."""
    return decode_rgb(_read(Path(path)), path)


def write_rgb(path: Path, rgb: np.ndarray, quality: int = 95) -> None:
    buf = io.BytesIO()
    img = Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8), "RGB")
    if Path(path).suffix.lower() in (".jpg", ".jpeg"):
        img.save(buf, format="JPEG", quality=quality)
    else:
        img.save(buf, format="PNG", compress_level=1)
    atomic_write_bytes(Path(path), buf.getvalue())


def decode_uint16_png(data: bytes, where: str | Path, what: str = "image") -> np.ndarray:
    """Single-channel 16-bit PNG bytes -> (H, W) uint16; anything else is an error."""
    img = _decode(data, where)
    if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise ScanFormatError(
            f"{what} must be a single-channel 16-bit PNG, got PIL mode {img.mode!r}", where
        )
    arr = np.asarray(img)
    if arr.ndim != 2:
        raise ScanFormatError(f"{what} must be single-channel, got shape {arr.shape}", where)
    if arr.dtype != np.uint16:
        if arr.min(initial=0) < 0 or arr.max(initial=0) > 65535:
            raise ScanFormatError(f"{what} values outside uint16 range", where)
        arr = arr.astype(np.uint16)
    return arr


def decode_depth_png(data: bytes, depth_scale: float, where: str | Path = "depth") -> np.ndarray:
    """uint16 depth PNG bytes -> float32 metres (value / depth_scale; 0 = missing)."""
    raw = decode_uint16_png(data, where, "depth image")
    return (raw.astype(np.float32) / np.float32(depth_scale)).astype(np.float32)


def read_depth_png(path: Path, depth_scale: float) -> np.ndarray:
    """Read a uint16 depth PNG as float32 metres (value / depth_scale; 0 = missing)."""
    return decode_depth_png(_read(Path(path)), depth_scale, path)


def write_depth_png(path: Path, depth_m: np.ndarray, depth_scale: float) -> None:
    """Write float metres as uint16 PNG (clipped to the representable range; NaN -> 0)."""
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    raw = np.clip(np.round(d * depth_scale), 0, 65535).astype(np.uint16)
    write_label_png(path, raw)


def decode_label_png(data: bytes, where: str | Path = "instances") -> np.ndarray:
    """Label PNG bytes (instance ids; 16-bit, or 8-bit as some datasets store them) -> int32."""
    img = _decode(data, where)
    if img.mode in ("L", "P"):
        return np.asarray(img, dtype=np.uint8).astype(np.int32)
    return decode_uint16_png(data, where, "instance image").astype(np.int32)


def read_label_png(path: Path) -> np.ndarray:
    """Read a label PNG (instance ids; 16-bit, or 8-bit as some datasets store them) as int32."""
    return decode_label_png(_read(Path(path)), path)


def write_label_png(path: Path, labels: np.ndarray) -> None:
    arr = np.asarray(labels)
    if arr.min(initial=0) < 0 or arr.max(initial=0) > 65535:
        raise ValueError("label values must fit uint16")
    buf = io.BytesIO()
    Image.fromarray(arr.astype(np.uint16)).save(buf, format="PNG", compress_level=1)
    atomic_write_bytes(Path(path), buf.getvalue())
