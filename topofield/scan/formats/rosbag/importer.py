"""A ROS bag imported as a native scan: the topics picked, pass 1 over transforms, camera
info and image stamps, colour/depth pairs with a pose, thinned, and pass 2 that decodes only
the kept images and streams them into a :class:`~topofield.scan.formats.native.NativeScanWriter`;
:func:`read_rosbag` opens a bag as a scan through a temporary import.
"""

from __future__ import annotations

import shutil
import tempfile
import weakref
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from topofield.errors import ScanFormatError
from topofield.scan.formats.rosbag.bag import (
    ODOMETRY,
    TF,
    TopicSummary,
    bag_data,
    bag_topics,
    deserialize,
    header_stamp,
    messages,
    open_bag,
    raw_frame_id,
    raw_stamp,
)
from topofield.scan.formats.rosbag.images import Undistorter, _camera, ros_frame
from topofield.scan.formats.rosbag.transforms import BODY_TO_OPTICAL, TransformTree, frame_name
from topofield.scan.frame import Frame
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import Connection

__all__ = ["BagImportConfig", "BagImportReport", "import_rosbag", "read_rosbag"]


@dataclass
class BagImportConfig:
    """How a bag becomes a scan. Topics left None are picked when the bag has exactly one
    candidate (else the error lists the candidates)."""

    color_topic: str | None = None
    """``sensor_msgs/Image`` or ``CompressedImage`` topic of the colour camera."""
    depth_topic: str | None = None
    """Depth topic, registered to the colour camera."""
    info_topic: str | None = None
    """``sensor_msgs/CameraInfo`` topic of the (colour / registered depth) camera."""
    fixed_frame: str = "map"
    """The world frame the poses are expressed in (REP 105: ``map`` or ``odom``)."""
    camera_frame: str | None = None
    """The camera's TF frame; None: the depth images' ``header.frame_id``."""
    camera_axes: Literal["auto", "optical", "body"] = "auto"
    """Axes of ``camera_frame``: ``optical`` (z forward, x right, y down), ``body`` (REP 103:
    x forward, y left, z up) or ``auto``: optical when the frame's name contains "optical"."""
    pose_topic: str | None = None
    """A ``PoseStamped`` / ``Odometry`` topic to use as one more transform (optional)."""
    pose_child_frame: str = "base_link"
    """The frame a ``PoseStamped`` on ``pose_topic`` is the pose of (Odometry names its own)."""
    pair_tolerance: float = 0.02
    """Largest |colour stamp - depth stamp| of a pair, seconds."""
    tf_tolerance: float = 0.05
    """How far (seconds) a pose may be extrapolated past the first / last transform of a
    moving TF edge; stamps further out are dropped (counted in the report)."""
    max_tf_gap: float = 0.5
    """Largest gap (seconds) between two transforms of an edge that is interpolated over."""
    min_interval: float = 0.0
    """Keep a frame only this many seconds after the last kept one."""
    min_translation: float = 0.0
    """With ``min_rotation_deg``: keep a frame only when the camera moved this far (metres) or
    turned this much (degrees) since the last kept one (0 and 0: no motion test)."""
    min_rotation_deg: float = 0.0
    max_frames: int | None = None
    """Keep at most this many frames, evenly spread over the kept ones."""
    depth_scale: float = 1000.0
    """``16UC1`` depth units per metre (1000: millimetres, the ROS convention)."""
    depth_range: tuple[float, float] = (0.1, 10.0)
    """Depth readings outside (min, max] metres count as missing."""
    progress: bool = False
    """Show a progress bar (tqdm) while decoding."""


@dataclass
class BagImportReport:
    """What an import found and wrote."""

    path: str
    color_topic: str
    depth_topic: str
    info_topic: str
    camera_frame: str
    fixed_frame: str
    color_messages: int
    depth_messages: int
    pairs: int
    """Colour images with a depth image within the tolerance."""
    without_pose: int
    """Pairs dropped because no pose could be looked up at their stamp."""
    frames: int
    """Frames written after thinning."""
    intrinsics: dict[str, Any]
    distortion: str
    bytes_read: int = 0
    """Bytes of the image messages decoded."""
    seconds: float = 0.0


def _describe(topics: list[TopicSummary], kinds: Iterable[str]) -> str:
    wanted = set(kinds)
    listed = [f"{t.topic} ({t.msgtype.replace('/msg/', '/')}, {t.count})" for t in topics]
    hits = [s for s, t in zip(listed, topics, strict=True) if t.kind in wanted]
    return ", ".join(hits) if hits else "none; the bag holds " + (", ".join(listed) or "nothing")


def _pick(
    topics: list[TopicSummary],
    given: str | None,
    kinds: tuple[str, ...],
    what: str,
    flag: str,
    path: Path,
    accept: Callable[[str], bool] = lambda _t: True,
) -> TopicSummary:
    if given is not None:
        for t in topics:
            if t.topic == given:
                if t.kind not in kinds:
                    raise ScanFormatError(
                        f"{what} topic {given} is a {t.msgtype}, not one of "
                        f"{', '.join(k for k in kinds)} topics",
                        path,
                    )
                return t
        raise ScanFormatError(
            f"{what} topic {given} is not in the bag; {what} candidates: "
            f"{_describe(topics, kinds)}",
            path,
        )
    cands = [t for t in topics if t.kind in kinds and accept(t.topic)]
    if len(cands) == 1:
        return cands[0]
    if not cands:
        raise ScanFormatError(
            f"the bag has no {what} topic; candidates: {_describe(topics, kinds)}", path
        )
    raise ScanFormatError(
        f"several {what} topics, pass {flag}: " + ", ".join(c.topic for c in cands), path
    )


def _is_depth_name(topic: str) -> bool:
    return "depth" in topic.lower()


@dataclass
class _Stamped:
    stamp: int
    index: int
    """Position among the topic's messages, in bag order."""
    frame_id: str


def _pair(
    colors: list[_Stamped], depths: list[_Stamped], tol_ns: int
) -> list[tuple[_Stamped, _Stamped]]:
    """Each colour with the depth nearest in stamp (within ``tol_ns``), each depth used once
    (by the colour nearest to it)."""
    if not colors or not depths:
        return []
    ds = sorted(depths, key=lambda s: s.stamp)
    dt = np.array([d.stamp for d in ds], dtype=np.int64)
    best: dict[int, tuple[int, _Stamped]] = {}
    for c in colors:
        k = int(np.searchsorted(dt, c.stamp))
        cands = [j for j in (k - 1, k) if 0 <= j < len(ds)]
        j = min(cands, key=lambda j: abs(int(dt[j]) - c.stamp))
        gap = abs(int(dt[j]) - c.stamp)
        if gap <= tol_ns and (j not in best or gap < best[j][0]):
            best[j] = (gap, c)
    pairs = [(c, ds[j]) for j, (_g, c) in best.items()]
    return sorted(pairs, key=lambda p: p[0].stamp)


def _thin(poses: list[np.ndarray], stamps: list[int], cfg: BagImportConfig) -> list[int]:
    keep: list[int] = []
    motion = cfg.min_translation > 0 or cfg.min_rotation_deg > 0
    for i, (p, s) in enumerate(zip(poses, stamps, strict=True)):
        if keep:
            last = keep[-1]
            if (s - stamps[last]) / 1e9 < cfg.min_interval:
                continue
            if motion:
                q = poses[last]
                moved = float(np.linalg.norm(p[:3, 3] - q[:3, 3]))
                cos = (np.trace(q[:3, :3].T @ p[:3, :3]) - 1.0) / 2.0
                turned = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
                if moved < cfg.min_translation and turned < cfg.min_rotation_deg:
                    continue
        keep.append(i)
    if cfg.max_frames is not None and len(keep) > cfg.max_frames:
        idx = np.unique(np.linspace(0, len(keep) - 1, cfg.max_frames).round().astype(int))
        keep = [keep[i] for i in idx]
    return keep


def import_rosbag(
    path: str | Path,
    out: str | Path,
    config: BagImportConfig | None = None,
    regions: RegionLayout | None = None,
) -> BagImportReport:
    """Read the bag at ``path`` and write it as a native scan at ``out`` (atomically: on an
    error nothing is left there). Raises :class:`ScanFormatError` for what the bag lacks.

    Steps: the topics (:func:`_pick_topics`); pass 1 over transforms, camera info and image
    stamps (:func:`_scan_stamps`); the camera's TF path (:func:`_camera_route`); colour/depth
    pairs with a pose (:func:`_posed_pairs`), thinned; pass 2 decodes the kept images and
    writes the frames in order (:func:`_write_frames`)."""
    import time

    t_start = time.perf_counter()
    cfg = config or BagImportConfig()
    path = Path(path)
    where = str(path)
    color_t, depth_t, info_t = _pick_topics(bag_topics(path), cfg, path)

    reader = open_bag(path)
    try:
        stamps = _scan_stamps(reader, cfg, color_t, depth_t, info_t, path)
        colors, depths, info_msg = stamps.colors, stamps.depths, stamps.info
        camera_frame, fixed, route, to_optical = _camera_route(
            stamps.tree, cfg, depths[0].frame_id, depth_t.topic, path
        )
        pairs, posed = _posed_pairs(
            stamps, cfg, color_t.topic, depth_t.topic, fixed, camera_frame, route, to_optical, path
        )
        keep = _thin([p[2] for p in posed], [p[1].stamp for p in posed], cfg)
        kept = [posed[i] for i in keep]
        cam, nbytes = _write_frames(
            reader, path, out, cfg, regions, color_t.topic, depth_t.topic,
            info_msg, f"{where}: {info_t.topic}", kept,
        )  # fmt: skip
    finally:
        reader.close()
    return BagImportReport(
        path=str(path),
        color_topic=color_t.topic,
        depth_topic=depth_t.topic,
        info_topic=info_t.topic,
        camera_frame=camera_frame,
        fixed_frame=fixed,
        color_messages=len(colors),
        depth_messages=len(depths),
        pairs=len(pairs),
        without_pose=len(pairs) - len(posed),
        frames=len(kept),
        intrinsics=cam.intrinsics.to_dict(),
        distortion=cam.model if cam.active else "none",
        bytes_read=nbytes,
        seconds=time.perf_counter() - t_start,
    )


def _write_frames(
    reader: AnyReader,
    path: Path,
    out: str | Path,
    cfg: BagImportConfig,
    regions: RegionLayout | None,
    color_topic: str,
    depth_topic: str,
    info_msg: Any,
    info_where: str,
    kept: list[tuple[_Stamped, _Stamped, np.ndarray]],
) -> tuple[Undistorter, int]:
    """Pass 2: decode the ``kept`` (colour, depth, pose) images in bag order and write them, in
    order, as a native scan at ``out`` (aborted on an error), the camera made from ``info_msg``
    (a CameraInfo); (the camera, bytes of the image messages decoded)."""
    from topofield.scan.formats.native import NativeScanWriter

    where = str(path)

    def of(topic: str) -> list[Connection]:
        return [c for c in reader.connections if c.topic == topic]

    color_ids = {c.id for c in of(color_topic)}
    want_color = {c.index: k for k, (c, _d, _m) in enumerate(kept)}
    want_depth = {d.index: k for k, (_c, d, _m) in enumerate(kept)}

    # pass 2: decode the kept images, write frames in order
    cam: Undistorter | None = None
    writer: NativeScanWriter | None = None
    done: dict[int, Frame] = {}
    parts: dict[int, dict[str, tuple[Any, str]]] = defaultdict(dict)
    next_out = 0
    seen = {"color": 0, "depth": 0}
    nbytes = 0
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(kept), desc=f"import {path.name}", unit="frame")
    try:
        for conn, _logtime, raw in messages(reader, [*of(color_topic), *of(depth_topic)], path):
            kind = "color" if conn.id in color_ids else "depth"
            idx = seen[kind]
            seen[kind] += 1
            k = (want_color if kind == "color" else want_depth).get(idx)
            if k is None:
                continue
            nbytes += len(raw)
            with bag_data(path):
                parts[k][kind] = (deserialize(reader, raw, conn.msgtype), conn.msgtype)
            if len(parts[k]) < 2:
                continue
            got = parts.pop(k)

            def camera(w: int, h: int) -> Undistorter:
                nonlocal cam, writer
                if cam is None:
                    cam = _camera(info_msg, w, h, info_where)
                    writer = NativeScanWriter(out, cam.intrinsics, depth_range=cfg.depth_range)
                return cam

            loc = f"{where}: {conn.topic} message {idx}"
            with bag_data(path):
                done[k] = ros_frame(
                    k, *got["color"], *got["depth"], camera, kept[k][2], cfg.depth_scale, loc
                )
            while next_out in done:
                assert writer is not None
                writer.add(done.pop(next_out))
                next_out += 1
                if bar is not None:
                    bar.update(1)
        if writer is None or next_out < len(kept):
            raise ScanFormatError(
                f"the bag ended before all {len(kept)} frames were read ({next_out} were)",
                path,
            )
        if regions is not None:
            writer.set_regions(regions)
        writer.close()
    except BaseException as exc:
        if writer is not None:
            writer.abort(exc)
        raise
    finally:
        if bar is not None:
            bar.close()
    assert cam is not None
    return cam, nbytes


def _pick_topics(
    topics: list[TopicSummary], cfg: BagImportConfig, path: Path
) -> tuple[TopicSummary, TopicSummary, TopicSummary]:
    """(colour, depth, camera info) topics: the configured ones, else the one of each kind."""
    images = ("image", "compressed_image")
    depth_t = _pick(topics, cfg.depth_topic, images, "depth", "--depth-topic", path, _is_depth_name)
    color_t = _pick(
        topics, cfg.color_topic, images, "colour", "--color-topic", path,
        lambda t: not _is_depth_name(t),
    )  # fmt: skip
    if color_t.topic == depth_t.topic:
        raise ScanFormatError(f"colour and depth topic are the same ({color_t.topic})", path)
    info_t = _pick(topics, cfg.info_topic, ("camera_info",), "camera info", "--info-topic", path)
    if cfg.pose_topic is not None:
        _pick(topics, cfg.pose_topic, ("pose",), "pose", "--pose-topic", path)
    return color_t, depth_t, info_t


@dataclass
class _BagStamps:
    """What pass 1 over a bag learns: its transforms, the image stamps, the camera info."""

    tree: TransformTree
    colors: list[_Stamped]
    depths: list[_Stamped]
    info: Any
    """The first camera info message (deserialised)."""


def _scan_stamps(
    reader: AnyReader,
    cfg: BagImportConfig,
    color_t: TopicSummary,
    depth_t: TopicSummary,
    info_t: TopicSummary,
    path: Path,
) -> _BagStamps:
    """Pass 1: transforms (``/tf``, ``/tf_static``, the pose topic), the first camera info,
    the stamps of the colour and depth images (and the depth images' frame_id)."""
    is2 = bool(reader.is2)

    def of(topic: str) -> list[Connection]:
        return [c for c in reader.connections if c.topic == topic]

    tf_conns = [
        c
        for c in reader.connections
        if c.msgtype == TF and c.topic in ("/tf", "/tf_static", "tf", "tf_static")
    ]
    pose_conns = of(cfg.pose_topic) if cfg.pose_topic else []
    color_ids = {c.id for c in of(color_t.topic)}
    depth_ids = {c.id for c in of(depth_t.topic)}
    info_ids = {c.id for c in of(info_t.topic)}

    tree = TransformTree(cfg.tf_tolerance, cfg.max_tf_gap)
    colors: list[_Stamped] = []
    depths: list[_Stamped] = []
    info_msg = None
    first = [*tf_conns, *pose_conns, *of(info_t.topic), *of(color_t.topic), *of(depth_t.topic)]
    with bag_data(path):  # a broken record or message: one clear error
        for conn, _logtime, raw in messages(reader, first, path):
            cid = conn.id
            if cid in color_ids:
                colors.append(_Stamped(raw_stamp(raw, is2), len(colors), ""))
            elif cid in depth_ids:
                frame_id = raw_frame_id(raw, is2) if not depths else depths[0].frame_id
                depths.append(_Stamped(raw_stamp(raw, is2), len(depths), frame_id))
            elif cid in info_ids:
                if info_msg is None:
                    info_msg = deserialize(reader, raw, conn.msgtype)
            elif conn.msgtype == TF:
                static = conn.topic.lstrip("/") == "tf_static"
                for tr in deserialize(reader, raw, conn.msgtype).transforms:
                    tt, rr = tr.transform.translation, tr.transform.rotation
                    tree.add(
                        tr.header.frame_id, tr.child_frame_id, header_stamp(tr.header),
                        np.array([tt.x, tt.y, tt.z]), np.array([rr.x, rr.y, rr.z, rr.w]), static,
                    )  # fmt: skip
            else:  # the pose topic
                msg = deserialize(reader, raw, conn.msgtype)
                if conn.msgtype == ODOMETRY:
                    pose, child = msg.pose.pose, msg.child_frame_id
                else:
                    pose, child = msg.pose, cfg.pose_child_frame
                pp, oo = pose.position, pose.orientation
                tree.add(
                    msg.header.frame_id, child, header_stamp(msg.header),
                    np.array([pp.x, pp.y, pp.z]), np.array([oo.x, oo.y, oo.z, oo.w]), False,
                )  # fmt: skip
    if not colors:
        raise ScanFormatError(f"colour topic {color_t.topic} has no messages", path)
    if not depths:
        raise ScanFormatError(f"depth topic {depth_t.topic} has no messages", path)
    if info_msg is None:
        raise ScanFormatError(f"camera info topic {info_t.topic} has no messages", path)
    return _BagStamps(tree, colors, depths, info_msg)


def _camera_route(
    tree: TransformTree, cfg: BagImportConfig, depth_frame: str, depth_topic: str, path: Path
) -> tuple[str, str, list[str], np.ndarray]:
    """(camera frame, fixed frame, the TF path between them, (4, 4) camera axes -> optical
    axes): the camera frame is the configured one, else the depth images' frame_id."""
    camera_frame = frame_name(cfg.camera_frame or depth_frame)
    if not camera_frame:
        raise ScanFormatError(
            f"the depth images on {depth_topic} name no frame_id; pass camera_frame", path
        )
    fixed = frame_name(cfg.fixed_frame)
    route = tree.path(fixed, camera_frame)
    if route is None:
        known = ", ".join(tree.frames) or "none (no /tf or /tf_static messages)"
        raise ScanFormatError(
            f"no TF path from the fixed frame {fixed!r} to the camera frame "
            f"{camera_frame!r}; frames in the bag's TF tree: {known}",
            path,
        )
    axes = cfg.camera_axes
    if axes == "auto":
        axes = "optical" if "optical" in camera_frame.lower() else "body"
    to_optical = np.eye(4) if axes == "optical" else BODY_TO_OPTICAL
    return camera_frame, fixed, route, to_optical


def _posed_pairs(
    stamps: _BagStamps,
    cfg: BagImportConfig,
    color_topic: str,
    depth_topic: str,
    fixed: str,
    camera_frame: str,
    route: list[str],
    to_optical: np.ndarray,
    path: Path,
) -> tuple[list[tuple[_Stamped, _Stamped]], list[tuple[_Stamped, _Stamped, np.ndarray]]]:
    """(colour/depth pairs within ``cfg.pair_tolerance``, those with a camera pose: (colour,
    depth, (4, 4) optical camera-to-fixed at the depth's stamp))."""
    colors, depths = stamps.colors, stamps.depths
    pairs = _pair(colors, depths, int(cfg.pair_tolerance * 1e9))
    if not pairs:
        gaps = [
            min(abs(c.stamp - d.stamp) for d in depths[:: max(1, len(depths) // 200)])
            for c in colors[:: max(1, len(colors) // 50)]
        ]
        raise ScanFormatError(
            f"no colour image on {color_topic} has a depth image on {depth_topic} "
            f"within {cfg.pair_tolerance * 1e3:.0f} ms (nearest gap "
            f"{min(gaps) / 1e6:.1f} ms); raise pair_tolerance if the cameras are synced "
            "that loosely",
            path,
        )
    posed: list[tuple[_Stamped, _Stamped, np.ndarray]] = []
    for c, d in pairs:
        m = stamps.tree.lookup(fixed, camera_frame, d.stamp, route)
        if m is not None:
            posed.append((c, d, m @ to_optical))
    if not posed:
        raise ScanFormatError(
            f"no pose for any of the {len(pairs)} colour/depth pairs: the TF path "
            f"{' -> '.join(route)} has no transforms near the image stamps "
            f"({pairs[0][1].stamp / 1e9:.3f}..{pairs[-1][1].stamp / 1e9:.3f} s)",
            path,
        )
    return pairs, posed


def read_rosbag(path: str | Path, regions: RegionLayout | None = None, **options: Any) -> Scan:
    """Open a bag as a scan (``options``: the fields of :class:`BagImportConfig`). The frames
    are imported once into a temporary native scan that is removed with the returned scan."""
    from topofield.scan.formats.native import read_native

    cfg = BagImportConfig(**options)
    tmp = Path(tempfile.mkdtemp(prefix="topofield-bag-"))
    try:
        import_rosbag(path, tmp / "scan", cfg, regions)
        scan = read_native(tmp / "scan", regions=regions)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    weakref.finalize(scan, shutil.rmtree, tmp, True)
    scan.name = Path(path).stem
    scan.source = Path(path)
    scan.format = "rosbag"
    return scan
