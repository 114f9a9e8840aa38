"""ROS image and camera messages as pixels: colour to RGB, depth to metres (raw and
``compressedDepth``), a ``CameraInfo`` to intrinsics with its distortion undone, and
:func:`ros_frame`, the one place colour + depth messages become a :class:`Frame` (the bag
import and the service's live frames).

``sensor_msgs/Image``: rows of ``step`` bytes, ``is_bigendian``; ``compressedDepth``: a 12-byte
header (int32 format, float32 a, b of the inverse-depth quantisation) and a PNG, as
``compressed_depth_image_transport`` writes it; distortion: ``plumb_bob`` / ``rational_polynomial``
(OpenCV's model, ``k1 k2 p1 p2 k3 k4 k5 k6``).
"""

from __future__ import annotations

import io
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from PIL import Image

from topofield.errors import ScanFormatError
from topofield.scan.camera import Intrinsics
from topofield.scan.formats._common import resize_rgb
from topofield.scan.formats.rosbag.bag import COMPRESSED
from topofield.scan.frame import Frame

__all__ = [
    "COLOR_ENCODINGS",
    "DEPTH_ENCODINGS",
    "Undistorter",
    "camera_from_info",
    "decode_color",
    "decode_depth",
    "ros_frame",
]

COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")


def _image_array(msg: Any, where: str) -> np.ndarray:
    """An Image message's pixels as (H, W[, C]) in its own dtype (row stride and byte order
    honoured)."""
    enc = str(msg.encoding)
    dtypes = {
        "rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "rgba8": (np.uint8, 4),
        "bgra8": (np.uint8, 4), "mono8": (np.uint8, 1), "8UC1": (np.uint8, 1),
        "8UC3": (np.uint8, 3), "16UC1": (np.uint16, 1), "mono16": (np.uint16, 1),
        "32FC1": (np.float32, 1),
    }  # fmt: skip
    if enc not in dtypes:
        raise ScanFormatError(f"image encoding {enc!r} is not supported", where)
    dt, ch = dtypes[enc]
    dtype = np.dtype(dt).newbyteorder(">" if msg.is_bigendian else "<")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * ch * dtype.itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < row or data.size < step * h:
        raise ScanFormatError(
            f"image data is {data.size} bytes, too short for {w}x{h} {enc} (step {step})", where
        )
    rows = data[: step * h].reshape(h, step)[:, :row]
    arr = (
        np.ascontiguousarray(rows).view(dtype).reshape(h, w, ch)
        if ch > 1
        else (np.ascontiguousarray(rows).view(dtype).reshape(h, w))
    )
    return arr.astype(dtype.newbyteorder("="), copy=False)


def decode_color(msg: Any, msgtype: str, where: str) -> np.ndarray:
    """A colour message -> (H, W, 3) uint8 RGB."""
    if msgtype == COMPRESSED:
        data = bytes(np.asarray(msg.data, dtype=np.uint8))
        try:
            img = Image.open(io.BytesIO(data))
            img.load()
        except Exception as exc:
            raise ScanFormatError(
                f"cannot decode compressed colour ({msg.format!r}: {exc})", where
            ) from exc
        return np.asarray(img.convert("RGB"), dtype=np.uint8)
    enc = str(msg.encoding)
    if enc not in COLOR_ENCODINGS and enc not in ("8UC3",):
        raise ScanFormatError(
            f"colour encoding {enc!r} is not supported (one of {', '.join(COLOR_ENCODINGS)})",
            where,
        )
    arr = _image_array(msg, where)
    if arr.ndim == 2:
        return np.repeat(arr[:, :, None], 3, axis=2)
    if enc.startswith("bgr"):
        arr = arr[:, :, 2::-1]
    return np.ascontiguousarray(arr[:, :, :3])


def _depth_encoding_error(enc: str, where: str) -> ScanFormatError:
    return ScanFormatError(
        f"depth encoding {enc!r} is not supported: use 16UC1 / mono16 (millimetres) or 32FC1 "
        "(metres), raw or compressedDepth",
        where,
    )


def decode_depth(msg: Any, msgtype: str, depth_scale: float, where: str) -> np.ndarray:
    """A depth message -> (H, W) float32 metres, 0 where missing."""
    if msgtype == COMPRESSED:
        fmt = str(msg.format)
        enc = fmt.split(";")[0].strip()
        if "compressedDepth" not in fmt:
            raise ScanFormatError(
                f"compressed depth must be a compressedDepth image, got format {fmt!r}", where
            )
        data = bytes(np.asarray(msg.data, dtype=np.uint8))
        if len(data) < 12:
            raise ScanFormatError("compressedDepth message is shorter than its header", where)
        _kind, quant_a, quant_b = struct.unpack_from("<iff", data, 0)
        try:
            img = Image.open(io.BytesIO(data[12:]))
            img.load()
            raw = np.asarray(img)
        except Exception as exc:
            raise ScanFormatError(f"cannot decode compressedDepth PNG ({exc})", where) from exc
        if enc in ("16UC1", "mono16"):
            return (raw.astype(np.float32) / np.float32(depth_scale)).astype(np.float32)
        if enc == "32FC1":  # inverse depth quantised: depth = a / (v - b), 0 = missing
            v = raw.astype(np.float32)
            with np.errstate(divide="ignore", invalid="ignore"):
                d = np.where(v > 0, quant_a / (v - quant_b), 0.0)
            return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)
        raise _depth_encoding_error(enc, where)
    enc = str(msg.encoding)
    if enc not in DEPTH_ENCODINGS:
        raise _depth_encoding_error(enc, where)
    arr = _image_array(msg, where)
    if enc == "32FC1":
        arr = np.where(np.isfinite(arr), arr, 0.0)
        return arr.astype(np.float32)
    return (arr.astype(np.float32) / np.float32(depth_scale)).astype(np.float32)


@dataclass
class Undistorter:
    """Resamples images of a distorted camera to the pinhole camera of the same K."""

    intrinsics: Intrinsics
    model: str
    coefficients: np.ndarray
    _map: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @property
    def active(self) -> bool:
        return bool(np.any(self.coefficients != 0))

    def _source(self) -> tuple[np.ndarray, np.ndarray]:
        if self._map is None:
            k = self.intrinsics
            d = np.zeros(8)
            d[: min(8, len(self.coefficients))] = self.coefficients[:8]
            k1, k2, p1, p2, k3, k4, k5, k6 = d
            v, u = np.mgrid[0 : k.height, 0 : k.width].astype(np.float64)
            x, y = (u - k.cx) / k.fx, (v - k.cy) / k.fy
            r2 = x * x + y * y
            radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (
                1 + k4 * r2 + k5 * r2**2 + k6 * r2**3
            )
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            self._map = (k.fx * xd + k.cx, k.fy * yd + k.cy)
        return self._map

    def depth(self, depth: np.ndarray) -> np.ndarray:
        if not self.active:
            return depth
        su, sv = self._source()
        h, w = depth.shape
        iu, iv = np.rint(su).astype(np.int64), np.rint(sv).astype(np.int64)
        ok = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        out = np.zeros_like(depth)
        out[ok] = depth[iv[ok], iu[ok]]
        return out

    def color(self, rgb: np.ndarray) -> np.ndarray:
        if not self.active:
            return rgb
        su, sv = self._source()
        h, w = rgb.shape[:2]
        u0 = np.clip(np.floor(su), 0, w - 2).astype(np.int64)
        v0 = np.clip(np.floor(sv), 0, h - 2).astype(np.int64)
        a = np.clip(su - u0, 0, 1)[..., None]
        b = np.clip(sv - v0, 0, 1)[..., None]
        img = rgb.astype(np.float32)
        out = (
            img[v0, u0] * (1 - a) * (1 - b)
            + img[v0, u0 + 1] * a * (1 - b)
            + img[v0 + 1, u0] * (1 - a) * b
            + img[v0 + 1, u0 + 1] * a * b
        )
        return cast(np.ndarray, np.clip(np.rint(out), 0, 255).astype(np.uint8))


def _camera(msg: Any, width: int, height: int, where: str) -> Undistorter:
    """Intrinsics (scaled to ``width`` x ``height``) and distortion of a CameraInfo."""
    k = np.asarray(getattr(msg, "k", getattr(msg, "K", None)), dtype=np.float64).reshape(3, 3)
    d = np.asarray(getattr(msg, "d", getattr(msg, "D", ())), dtype=np.float64).ravel()
    model = str(msg.distortion_model or "").strip()
    iw, ih = int(msg.width), int(msg.height)
    if iw <= 0 or ih <= 0 or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ScanFormatError(
            f"camera info has no usable K / size (K {k.ravel().tolist()}, {iw}x{ih})", where
        )
    intr = Intrinsics.from_matrix(k, iw, ih)
    if (iw, ih) != (width, height):
        intr = intr.scaled(width, height)
    if np.any(d != 0) and model not in ("plumb_bob", "rational_polynomial"):
        raise ScanFormatError(
            f"camera distortion model {model!r} is not supported (plumb_bob and "
            "rational_polynomial are undone; rectify the images first, e.g. image_proc)",
            where,
        )
    return Undistorter(intr, model or "none", d)


def camera_from_info(msg: Any, width: int, height: int, where: str) -> Undistorter:
    """The camera of a ``sensor_msgs/CameraInfo`` for images of ``width`` x ``height``."""
    return _camera(msg, width, height, where)


def ros_frame(
    index: int,
    color_msg: Any,
    color_type: str,
    depth_msg: Any,
    depth_type: str,
    camera: Callable[[int, int], Undistorter],
    pose: np.ndarray,
    depth_scale: float,
    where: str,
) -> Frame:
    """The one place ROS colour + depth messages become a :class:`Frame` (the bag import and
    the service's live frames): depth decoded to metres, colour to RGB resized to the depth
    grid, both undistorted with ``camera(width, height)`` of the depth image; ``pose`` the
    camera-to-world (optical axes) 4x4."""
    depth = decode_depth(depth_msg, depth_type, depth_scale, where)
    h, w = depth.shape
    cam = camera(w, h)
    if (w, h) != (cam.intrinsics.width, cam.intrinsics.height):
        raise ScanFormatError(
            f"depth image is {w}x{h} but the camera's is "
            f"{cam.intrinsics.width}x{cam.intrinsics.height}",
            where,
        )
    rgb = cam.color(resize_rgb(decode_color(color_msg, color_type, where), w, h))
    return Frame(index, f"{index:06d}", rgb, cam.depth(depth), pose, cam.intrinsics)
