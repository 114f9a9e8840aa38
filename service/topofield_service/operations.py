"""What every query does, between the wire models and the library — shared by the HTTP routers
and the zenoh bridge, so both validate alike, refuse alike and answer alike.

Blocking (the field, encoders, planning): call these from worker threads, never the event loop.
"""

from __future__ import annotations

import base64
import binascii
import gc
import io
import json
import math
import threading
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, cast

import numpy as np
import orjson

from topofield.errors import InputError
from topofield.image_files import decode_depth_png, decode_label_png, decode_rgb
from topofield.scan import Frame
from topofield.scan.camera import Intrinsics, check_pose
from topofield.scene import Scene
from topofield_client.models import (
    MAX_COORD,
    EdgePublic,
    FloorPublic,
    FloorsPublic,
    FramesUpdate,
    LocalizeRequest,
    LocalizeResult,
    ObjectQuery,
    ObjectResult,
    PlanRequest,
    PlanResult,
    RegionQuery,
    RegionResult,
    RobotPose,
    RobotRegion,
    StairsPublic,
    VertexPublic,
)
from topofield_service.problems import NotFoundError, TooLargeError

__all__ = [
    "Limits",
    "check_image_format",
    "decode_frames",
    "decode_image",
    "infer_objects",
    "infer_regions",
    "loads_strict",
    "localize",
    "parse_region_query",
    "plan_route",
    "read_edge",
    "read_vertex",
    "regions_json",
    "robot_region",
    "topomap_bytes",
    "topomap_png",
]

REGION_REACH = 0.5
"""A point farther than this (metres) from every box of its label gets no region vertex."""


class Limits:
    """The request limits of the service's settings."""

    def __init__(self, max_points: int, max_image_bytes: int) -> None:
        self.max_points = max_points
        self.max_image_bytes = max_image_bytes


def _reject_constant(name: str) -> float:
    raise InputError(f"JSON has no {name}: numbers must be finite")


def loads_strict(data: bytes | str) -> Any:
    """Parse JSON, refusing ``NaN`` / ``Infinity`` tokens (Python's json would accept them)."""
    try:
        return json.loads(data, parse_constant=_reject_constant)
    except RecursionError:  # e.g. 100k nested "[": the decoder gives up
        raise InputError("the body is not valid JSON: nested too deeply") from None
    except (ValueError, UnicodeDecodeError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"the body is not valid JSON: {exc}") from exc


def _check_count(n: int, limits: Limits) -> None:
    if n > limits.max_points:
        raise TooLargeError(
            f"too many points: {n} > {limits.max_points} per request (split the request)"
        )


def _b64decode(data: str, what: str, limit: int) -> bytes:
    if len(data) > (limit + 2) // 3 * 4 + 4:
        raise TooLargeError(f"{what} is larger than {limit} bytes")
    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise InputError(f"{what} is not valid base64: {exc}") from exc
    if len(raw) > limit:
        raise TooLargeError(f"{what} is {len(raw)} bytes, more than {limit}")
    if not raw:
        raise InputError(f"{what} is empty")
    return raw


_PNG = b"\x89PNG\r\n\x1a\n"
_JPEG = b"\xff\xd8\xff"


def check_image_format(data: bytes, what: str, jpeg: bool = True) -> None:
    """Only PNG (and JPEG) reach the decoder: PIL would open many more formats (some through
    external programs), which a network service has no reason to parse (422 otherwise)."""
    if data.startswith(_PNG) or (jpeg and data.startswith(_JPEG)):
        return
    kinds = "a PNG or JPEG" if jpeg else "a PNG"
    raise InputError(f"{what} must be {kinds} image (it starts with {data[:8]!r})")


def decode_image(data: bytes, limits: Limits, what: str = "image") -> np.ndarray:
    """PNG/JPEG bytes -> (H, W, 3) uint8; 413 when too large, 422 when undecodable."""
    if len(data) > limits.max_image_bytes:
        raise TooLargeError(f"{what} is {len(data)} bytes, more than {limits.max_image_bytes}")
    if not data:
        raise InputError(f"{what} is empty")
    check_image_format(data, what)
    try:
        return decode_rgb(data, what)
    except ValueError as exc:  # ScanFormatError: undecodable
        raise InputError(str(exc)) from exc


# --- position inference ---------------------------------------------------------------------
_Boxes = tuple[list[int], list[str], np.ndarray, np.ndarray]
"""(ids, labels, lo (R, 2), hi (R, 2)) of a map's region vertices."""
_BOXES: weakref.WeakKeyDictionary[Any, tuple[int, _Boxes]] = weakref.WeakKeyDictionary()
_BOXES_LOCK = threading.Lock()


def _region_boxes(topomap: Any) -> _Boxes:
    """(ids, labels, lo (R, 2), hi (R, 2)) of the map's region vertices, cached per revision."""
    rev = topomap.meta.revision
    with _BOXES_LOCK:
        hit = _BOXES.get(topomap)
        if hit is not None and hit[0] == rev:
            return hit[1]
    regions = topomap.regions()
    value = (
        [r.id for r in regions],
        [r.class_name for r in regions],
        np.array([r.bbox_min[:2] for r in regions], dtype=np.float64).reshape(-1, 2),
        np.array([r.bbox_max[:2] for r in regions], dtype=np.float64).reshape(-1, 2),
    )
    with _BOXES_LOCK:
        _BOXES[topomap] = (rev, value)
    return value


def region_vertex_ids(
    scene: Scene,
    vocab: list[str],
    index: np.ndarray,
    xy: np.ndarray,
    region_id: np.ndarray | None = None,
) -> np.ndarray:
    """For each point (N, 2) with predicted label ``vocab[index[i]]``: the id of the region
    vertex of the layout polygon holding it (``region_id``, the locator's, where the map's
    region vertices are the layout's rooms: issue 27), else of the region vertex of that label
    whose box holds it (the smallest), else of the nearest within :data:`REGION_REACH`; -1 for
    none. (N,) int64."""
    tm = scene.topomap
    n = len(xy)
    none = np.full(n, -1, dtype=np.int64)
    if tm is None or n == 0:
        return none
    if region_id is not None:
        rooms = {r.layout_id: r.id for r in tm.regions() if r.layout_id is not None}
        if rooms:
            lut = np.full(max(rooms) + 1, -1, dtype=np.int64)
            lut[list(rooms)] = list(rooms.values())
            rid = np.asarray(region_id, dtype=np.int64)
            known = (rid >= 0) & (rid < len(lut))
            room = np.full(n, -1, dtype=np.int64)
            room[known] = lut[rid[known]]
            if (room >= 0).all():
                return room
            return np.where(room >= 0, room, region_vertex_ids(scene, vocab, index, xy))
    ids, names, lo, hi = _region_boxes(tm)
    if not ids:
        return none
    of = {lab: i for i, lab in enumerate(vocab)}
    region_label = np.array([of.get(name, -1) for name in names])  # (R,) vocabulary index
    area = np.prod(hi - lo, axis=1)  # (R,)
    best = np.zeros(n, np.int64)
    ok = np.zeros(n, bool)
    step = 16384  # (N, R) temporaries in the cache
    for s in range(0, n, step):
        p = xy[s : s + step]
        gap = np.maximum(0.0, np.maximum(lo[None] - p[:, None], p[:, None] - hi[None]))
        dist = np.sqrt(np.einsum("nrk,nrk->nr", gap, gap))  # (n, R)
        cost = np.where(region_label[None] == index[s : s + step, None], dist, np.inf)
        cost += np.where(dist == 0, area[None] * 1e-9, 0.0)
        b = np.argmin(cost, axis=1)
        best[s : s + step] = b
        ok[s : s + step] = cost[np.arange(len(p)), b] <= REGION_REACH
    ok &= index >= 0  # no region: no vertex
    return np.where(ok, np.asarray(ids, dtype=np.int64)[best], -1)


def region_vertices_of(
    scene: Scene,
    vocab: list[str],
    index: np.ndarray,
    xy: np.ndarray,
    region_id: np.ndarray | None = None,
) -> list[int | None]:
    """:func:`region_vertex_ids` as a list, None for none (the JSON answer's ``vertex``)."""
    return _none_where_negative(region_vertex_ids(scene, vocab, index, xy, region_id))


def _none_where_negative(a: np.ndarray) -> list[Any]:
    """``a.tolist()`` with None where ``a`` is negative (one Python step per None only)."""
    out: list[Any] = a.tolist()
    for i in np.flatnonzero(a < 0).tolist():
        out[i] = None
    return out


def _labels_of(labels: list[str], index: np.ndarray) -> list[str | None]:
    """The label of each index (None for -1), by one array lookup rather than per point."""
    table = np.array([*labels, None], dtype=object)  # index -1 picks the None
    out: list[str | None] = table[index].tolist()
    return out


def _round(a: np.ndarray, decimals: int = 5) -> Any:
    """float32 arrays as JSON-friendly lists of short float64s."""
    return np.round(np.asarray(a, dtype=np.float64), decimals).tolist()


def infer_regions(scene: Scene, req: RegionQuery, limits: Limits) -> RegionResult:
    """Region label, index, vertex and probabilities of each point."""
    _check_count(len(req.points), limits)
    pts = np.asarray(req.points, dtype=np.float64)
    return RegionResult.model_validate_json(
        _regions_answer(scene, pts, req.wants_probabilities, req.compact)
    )


_REGION_KEYS = frozenset(RegionQuery.model_fields)


_collector = threading.Lock()
_collector_holders = 0
_collector_was_on = False


@contextmanager
def _collector_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off for the block (unless something else turned it
    off already), for a parse that makes a list per point. 100k points are 100k new
    containers: enough to start a full collection of the service's heap (~600k objects with
    a scene loaded: 0.2-0.5 s on 2 cores) every request or two. The lists are freed by
    reference counting when the block ends (no cycles), the collector never needs to see
    them. The collector is process-wide: the first of concurrent parses turns it off, the
    last turns it back on (one parse ending must not turn it on under another)."""
    global _collector_holders, _collector_was_on
    with _collector:
        if _collector_holders == 0:
            _collector_was_on = gc.isenabled()
            if _collector_was_on:
                gc.disable()
        _collector_holders += 1
    try:
        yield
    finally:
        with _collector:
            _collector_holders -= 1
            if _collector_holders == 0 and _collector_was_on:
                gc.enable()


def _fast_region_query(raw: bytes) -> tuple[np.ndarray, bool, bool] | None:
    """A :class:`RegionQuery` body read straight into numpy (orjson, then checks that accept
    exactly what the model accepts), or None when anything about it is unusual — the model
    then reads it and says what is wrong. The model refuses booleans and strings as
    coordinates, which numpy would convert: no string may appear but the keys (the body's
    quote marks are counted) and no ``true`` / ``false`` but the flags' own."""
    with _collector_paused():  # the parse's lists are gone when it returns
        return _read_region_query(raw)


def _read_region_query(raw: bytes) -> tuple[np.ndarray, bool, bool] | None:
    try:
        doc = orjson.loads(raw)
    except orjson.JSONDecodeError:
        return None
    if type(doc) is not dict or not doc.keys() <= _REGION_KEYS:
        return None
    prob, compact, pts = doc.get("probabilities"), doc.get("compact", False), doc.get("points")
    if (prob is not None and type(prob) is not bool) or type(compact) is not bool:
        return None
    if type(pts) is not list or not pts or raw.count(b'"') != 2 * len(doc):
        return None
    if raw.count(b"true") + raw.count(b"false") != (prob is not None) + ("compact" in doc):
        return None
    try:
        arr = np.array(pts, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        return None
    if arr.ndim != 2 or arr.shape[1] != 3 or not np.isfinite(arr).all():
        return None
    if np.abs(arr).max() > MAX_COORD:
        return None
    return arr, (not compact) if prob is None else prob, compact


def parse_region_query(raw: bytes) -> tuple[np.ndarray, bool, bool]:
    """A region query's JSON body -> ``(points (N, 3) float64, probabilities, compact)``, with
    the model's checks and errors."""
    fast = _fast_region_query(raw)
    if fast is not None:
        return fast
    req = RegionQuery.model_validate_json(raw)  # says what is wrong, NaN and bad JSON too
    return np.asarray(req.points, dtype=np.float64), req.wants_probabilities, req.compact


def _regions_answer(scene: Scene, pts: np.ndarray, probabilities: bool, compact: bool) -> bytes:
    """The :class:`RegionResult` JSON of the points, written by orjson from the arrays (the
    model's fields, checked against the model in the tests). Answered by the scene's
    :class:`~topofield.query.free_space.RegionLocator`: the region layout inside a room's
    polygon, the field near one (or where the scene has no layout), ``null`` with its reason
    outside (issue 25)."""
    ans = scene.region_locator().locate(pts)
    labels = list(ans.labels)
    index = ans.index
    none = index < 0
    reason = ans.reason if none.any() else None
    doc = {
        "labels": labels,
        "region": None if compact else _labels_of(labels, index),
        "index": index,
        "vertex": region_vertices_of(scene, labels, index, pts[:, :2], ans.region_id),
        "confidence": np.round(ans.confidence.astype(np.float64), 5),
        "probabilities": (
            np.round(ans.probabilities.astype(np.float64), 5) if probabilities else None
        ),
        "reason": reason,
        "revision": scene.revision,
    }
    return orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)


def regions_json(scene: Scene, raw: bytes, limits: Limits) -> bytes:
    """A region query from its raw JSON body to the JSON answer (HTTP and zenoh alike)."""
    pts, probabilities, compact = parse_region_query(raw)
    _check_count(len(pts), limits)
    return _regions_answer(scene, pts, probabilities, compact)


NPY = "application/x-npy"
"""numpy's ``.npy`` format (NEP 1: a magic string, a header dict, the raw array) as a media
type: the region query's points in, the region answer out (issue 28's bulk path)."""
_NPY_POINT_DTYPES = frozenset({np.dtype("<f4"), np.dtype("<f8"), np.dtype(">f4"), np.dtype(">f8")})
_NPY_MAX_HEADER = 4096
"""A points header is ~70 bytes; numpy's own reader allows 10,000 before it refuses."""
REGION_NPY_DTYPE = np.dtype([("index", "<i4"), ("confidence", "<f4"), ("vertex", "<i4")])
"""The binary region answer, one record per point: the region's index into the labels (-1:
outside every room), the confidence and the map's region vertex (-1: none)."""


def parse_npy_points(raw: bytes, limits: Limits) -> np.ndarray:
    """An (N, 3) float32 or float64 array in the ``.npy`` format -> (N, 3) float64 points. The
    header is read and checked first (magic, version, dtype, C order, shape, N against the
    per-request limit, the data's exact size), with numpy's own header reader; only then is
    the data viewed (no copy before the checks)."""
    from numpy.lib import format as npy

    buf = io.BytesIO(raw)
    try:
        version = npy.read_magic(buf)
        read = {(1, 0): npy.read_array_header_1_0, (2, 0): npy.read_array_header_2_0}.get(version)
        if read is None:
            raise ValueError(f"unsupported .npy version {version[0]}.{version[1]}")
        shape, fortran, dtype = read(buf, max_header_size=_NPY_MAX_HEADER)
    except (ValueError, SyntaxError, OSError) as exc:
        raise InputError(f"the body is not a .npy array ({_short(exc)})") from None
    if dtype not in _NPY_POINT_DTYPES:
        raise InputError(f"send float32 or float64 points, not dtype {dtype.str}")
    if fortran or len(shape) != 2 or shape[1] != 3:
        raise InputError(f"send an (N, 3) array in C order, not shape {tuple(shape)}")
    if shape[0] == 0:
        raise InputError("send at least one point")
    _check_count(int(shape[0]), limits)
    start, need = buf.tell(), int(shape[0]) * 3 * dtype.itemsize
    if len(raw) - start != need:
        raise InputError(f"the .npy data is {len(raw) - start} bytes, its header says {need}")
    pts = np.frombuffer(raw, dtype=dtype, count=int(shape[0]) * 3, offset=start).reshape(-1, 3)
    pts = pts.astype(np.float64)
    if not np.isfinite(pts).all():
        raise InputError("points must be finite (no NaN or infinity)")
    if np.abs(pts).max() > MAX_COORD:
        raise InputError(f"coordinates must be within +-{MAX_COORD:g} m")
    return pts


def _short(exc: BaseException) -> str:
    return str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__


def regions_npy(scene: Scene, pts: np.ndarray) -> tuple[bytes, list[str]]:
    """The binary region answer of ``pts``: a ``.npy`` structured array of
    :data:`REGION_NPY_DTYPE` and the labels its indices point into (the same answer as the
    JSON's ``index`` / ``confidence`` / ``vertex``)."""
    ans = scene.region_locator().locate(pts)
    labels = list(ans.labels)
    out = np.empty(len(pts), dtype=REGION_NPY_DTYPE)
    out["index"] = ans.index
    out["confidence"] = ans.confidence
    out["vertex"] = region_vertex_ids(scene, labels, ans.index, pts[:, :2], ans.region_id)
    buf = io.BytesIO()
    np.save(buf, out, allow_pickle=False)
    return buf.getvalue(), labels


def regions_npy_of_npy(scene: Scene, raw: bytes, limits: Limits) -> tuple[bytes, list[str]]:
    """.npy points in, the binary region answer and its labels out."""
    return regions_npy(scene, parse_npy_points(raw, limits))


def regions_npy_of_json(scene: Scene, raw: bytes, limits: Limits) -> tuple[bytes, list[str]]:
    """A JSON region query in, the binary region answer and its labels out."""
    pts, _, _ = parse_region_query(raw)
    _check_count(len(pts), limits)
    return regions_npy(scene, pts)


def regions_json_of_npy(scene: Scene, raw: bytes, limits: Limits) -> bytes:
    """.npy points in, the JSON region answer out (as a query without flags: probabilities)."""
    return _regions_answer(scene, parse_npy_points(raw, limits), True, False)


def infer_objects(scene: Scene, req: ObjectQuery, limits: Limits) -> ObjectResult:
    """Object label (None = background) and scores of each point."""
    _check_count(len(req.points), limits)
    pts = np.asarray(req.points, dtype=np.float64)
    pred = scene.query.objects(pts)
    n = len(pts)
    best = pred.scores[np.arange(n), np.maximum(pred.index, 0)] if pred.scores.size else np.zeros(n)
    bg = np.where(np.isfinite(pred.background_score), pred.background_score, -1.0)
    return ObjectResult(
        labels=pred.labels,
        object=pred.label,
        index=pred.index.tolist(),
        score=_round(best),
        background_score=_round(bg),
        scores=_round(pred.scores) if req.scores else None,
        revision=scene.revision,
    )


# --- localization ---------------------------------------------------------------------------
def localize(
    scene: Scene,
    req: LocalizeRequest | None,
    limits: Limits,
    image: bytes | None = None,
    top_k: int | None = None,
    heatmap: bool = False,
) -> LocalizeResult:
    """Text or image localization: the request's text / base64 image, or raw ``image`` bytes
    (multipart uploads)."""
    q = scene.query
    if req is not None:
        top_k, heatmap = req.top_k, req.heatmap
        if req.image_base64 is not None:
            image = _b64decode(req.image_base64, "image_base64", limits.max_image_bytes)
    if req is not None and req.text is not None:
        loc = scene.localize_text(req.text, top_k=top_k, with_heatmap=heatmap)
    elif image is not None:
        loc = q.localize_image(decode_image(image, limits), top_k=top_k, with_heatmap=heatmap)
    else:
        raise InputError("give a text or an image")
    return LocalizeResult(
        query=loc.query,
        kind=loc.kind,
        heads={k: float(v) for k, v in loc.heads.items()},
        points=_round(loc.points, 4),
        scores=_round(loc.scores),
        clusters=[_finite(c.to_dict()) for c in loc.clusters],
        view_region=loc.view_region,
        region_scores={k: float(v) for k, v in loc.region_scores.items()}
        if loc.region_scores
        else None,
        heatmap=loc.heatmap.to_dict() if loc.heatmap is not None else None,
        revision=scene.revision,
    )


def _finite(d: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, list):
            out[k] = [round(float(x), 4) for x in v]
        elif isinstance(v, float | np.floating):
            out[k] = float(v) if math.isfinite(v) else 0.0
        else:
            out[k] = v
    return out


# --- planning -------------------------------------------------------------------------------
def plan_route(scene: Scene, req: PlanRequest) -> PlanResult:
    """Route + waypoints; PlanningError (422 with its reason) when there is none."""
    planner = scene.planner()
    start = req.start
    if isinstance(start, list) and len(start) == 2:
        start = [*start, 0.0]
    with scene.lock:
        result = planner.plan(start, req.goal)
    d = result.to_dict()
    d["revision"] = scene.revision
    return PlanResult.model_validate(d)


# --- the map --------------------------------------------------------------------------------
_DOCS: weakref.WeakKeyDictionary[Any, dict[tuple[str, int, int], bytes]] = (
    weakref.WeakKeyDictionary()
)
_DOCS_LOCK = threading.Lock()


def _topomap(scene: Scene) -> Any:
    if scene.topomap is None:
        raise NotFoundError(f"scene {scene.scene_id} has no topometric map", slug="no-topomap")
    return scene.topomap


def topomap_bytes(scene: Scene, fmt: str = "topofield") -> bytes:
    """The map as JSON bytes (``topofield`` document or ``node-link``), cached per revision."""
    tm = _topomap(scene)
    key = (fmt, tm.meta.revision, tm.meta.frames_seen)
    with _DOCS_LOCK:
        hit = _DOCS.get(tm, {}).get(key)
    if hit is not None:
        return hit
    with scene.lock:
        doc = tm.to_node_link() if fmt == "node-link" else tm.to_dict()
    data = json.dumps(doc, separators=(",", ":")).encode()
    with _DOCS_LOCK:
        _DOCS.setdefault(tm, {})[key] = data
    return data


def topomap_png(scene: Scene, floor: int | None = None) -> bytes:
    """A top-down picture of the map (PNG), cached per revision; ``floor``: one storey of a
    building over its own grid (404 for a storey the scene lacks)."""
    from topofield.topomap.render import render_topomap_png

    tm = _topomap(scene)
    key = ("png" if floor is None else f"png.floor{floor}", tm.meta.revision, tm.meta.frames_seen)
    grid = scene.occupancy if floor is None else storey_grid(scene, floor)
    with _DOCS_LOCK:
        hit = _DOCS.get(tm, {}).get(key)
    if hit is not None:
        return hit
    title = f"{scene.scene_id} (revision {scene.revision})"
    if floor is not None and scene.floor_count > 1:
        title = f"{scene.scene_id}, floor {floor + 1} (revision {scene.revision})"
    with scene.lock:
        data = render_topomap_png(tm, grid, title=title, floor=floor)
    with _DOCS_LOCK:
        _DOCS.setdefault(tm, {})[key] = data
    return data


def storey_grid(scene: Scene, floor: int) -> Any:
    """Storey ``floor``'s occupancy grid (404 naming the storeys there are when the scene has
    no such storey or no grid)."""
    grids = scene.occupancies
    if not grids:
        raise NotFoundError(f"scene {scene.scene_id} has no occupancy grid")
    if not 0 <= floor < len(grids):
        raise NotFoundError(
            f"scene {scene.scene_id} has {len(grids)} storey(s): floor 0..{len(grids) - 1}, "
            f"not {floor}",
            slug="no-such-floor",
        )
    return grids[floor]


def floor_height(scene: Scene, floor: int) -> float | None:
    """Height of storey ``floor``'s floor, metres (the map's floor height for a scene of one
    storey; None when it knows none)."""
    if scene.floors is not None:
        return float(scene.floors.floors[floor].floor_z)
    z = getattr(scene.topomap.meta, "floor_z", None) if scene.topomap is not None else None
    return float(z) if isinstance(z, int | float) else None


def floors_public(scene: Scene) -> FloorsPublic:
    """The scene's storeys (bottom up) with their floor and region vertices, and its stairs; a
    scene of one storey answers one floor and no stairs."""
    tm = scene.topomap
    with scene.lock:
        fv = {v.floor: v.id for v in tm.floor_vertices()} if tm is not None else {}
        regions = tm.regions() if tm is not None else []
        stairs_v = tm.stairs() if tm is not None else []
    layout = scene.floors
    floors: list[FloorPublic] = []
    if layout is None:
        z = floor_height(scene, 0)
        height = getattr(tm.meta, "region_height", None) if tm is not None else None
        z0 = z if z is not None else 0.0
        top = z0 + (float(height) if isinstance(height, int | float) else 2.5)
        floors.append(
            FloorPublic(
                index=0,
                name="floor 1",
                z_min=z0,
                z_max=top,
                floor_z=z0,
                vertex=fv.get(0),
                regions=[r.id for r in regions],
            )
        )
        return FloorsPublic(floors=floors, stairs=[])
    for f in layout.floors:
        floors.append(
            FloorPublic(
                index=f.index,
                name=f"floor {f.index + 1}",
                z_min=f.z_min,
                z_max=f.z_max,
                floor_z=f.floor_z,
                vertex=fv.get(f.index),
                regions=[r.id for r in regions if (r.floor or 0) == f.index],
            )
        )
    stairs = []
    for s in layout.stairs:
        # the stairs vertex joining the same storeys whose box holds the flight's centre
        cx, cy = (s.xy_min[0] + s.xy_max[0]) / 2, (s.xy_min[1] + s.xy_max[1]) / 2
        vid = next(
            (
                v.id
                for v in stairs_v
                if list(v.floors or []) == list(s.floors)
                and v.bbox_min[0] - 0.5 <= cx <= v.bbox_max[0] + 0.5
                and v.bbox_min[1] - 0.5 <= cy <= v.bbox_max[1] + 0.5
            ),
            None,
        )
        stairs.append(
            StairsPublic(
                index=s.index,
                floors=list(s.floors),
                xy_min=list(s.xy_min),
                xy_max=list(s.xy_max),
                vertex=vid,
            )
        )
    return FloorsPublic(floors=floors, stairs=stairs)


def read_vertex(scene: Scene, vertex_id: int) -> VertexPublic:
    """One vertex (404 when absent)."""
    tm = _topomap(scene)
    try:
        v = tm.vertex(vertex_id)
    except KeyError:
        raise NotFoundError(f"no vertex {vertex_id} in the map of {scene.scene_id}") from None
    return VertexPublic.model_validate(v.model_dump(mode="json", by_alias=True))


def read_edge(scene: Scene, edge_id: int) -> EdgePublic:
    """One edge (404 when absent)."""
    tm = _topomap(scene)
    for e in tm.edges:
        if e.id == edge_id:
            return EdgePublic.model_validate(e.model_dump(mode="json"))
    raise NotFoundError(f"no edge {edge_id} in the map of {scene.scene_id}")


# --- robots ---------------------------------------------------------------------------------
def pose_position(pose: RobotPose) -> list[float]:
    """The position of a RobotPose (a 4x4 pose's translation)."""
    if pose.position is not None:
        return list(pose.position)
    m = np.asarray(pose.pose, dtype=np.float64)
    if m.size != 16:
        raise InputError(f"pose must be 16 numbers (4x4, row-major), got {m.size}")
    return cast(list[float], m.reshape(4, 4)[:3, 3].tolist())


def robot_region(scene: Scene, robot: str, pose: RobotPose) -> RobotRegion:
    """The region a robot is in."""
    pos = pose_position(pose)
    res = infer_regions(scene, RegionQuery(points=[pos], probabilities=False), Limits(1, 1))
    return RobotRegion(
        robot=robot,
        position=pos,
        region=res.region_labels()[0],
        index=res.index[0],
        vertex=res.vertex[0],
        confidence=res.confidence[0],
        reason=res.reason[0] if res.reason is not None else None,
        stamp=pose.stamp,
        revision=res.revision,
    )


# --- frames ---------------------------------------------------------------------------------
_FLOAT32_MAX = float(np.finfo(np.float32).max)


def decode_frames(
    update: FramesUpdate, limits: Limits, first_index: int
) -> tuple[list[Frame], dict[int, str]]:
    """Wire frames -> library frames (422 on anything malformed, 413 on too large images)."""
    labels: dict[int, str] = {}
    for k, v in update.instance_labels.items():
        try:
            iid = int(k)
        except ValueError:
            raise InputError(f"instance_labels key {k!r} is not an integer id") from None
        if iid <= 0 or not v.strip():
            raise InputError(f"instance_labels: id {k} must be > 0 with a non-empty label")
        labels[iid] = v.strip()
    frames = []
    for i, f in enumerate(update.frames):
        where = f"frames[{i}]"
        rgb = decode_image(
            _b64decode(f.rgb_base64, f"{where}.rgb_base64", limits.max_image_bytes),
            limits,
            f"{where}.rgb",
        )
        scale32 = float(np.float32(f.depth_scale))  # what the division uses
        if scale32 <= 0.0 or 65535.0 / scale32 > _FLOAT32_MAX:
            raise InputError(f"{where}.depth_scale {f.depth_scale:g} gives non-finite depths")
        raw_depth = _b64decode(f.depth_base64, f"{where}.depth_base64", limits.max_image_bytes)
        check_image_format(raw_depth, f"{where}.depth", jpeg=False)
        depth = decode_depth_png(raw_depth, f.depth_scale, f"{where}.depth")
        inst = None
        if f.instances_base64 is not None:
            raw = _b64decode(
                f.instances_base64, f"{where}.instances_base64", limits.max_image_bytes
            )
            check_image_format(raw, f"{where}.instances", jpeg=False)
            inst = decode_label_png(raw, f"{where}.instances")
        try:
            pose = check_pose(np.asarray(f.pose, dtype=np.float64).reshape(4, 4), f"{where}.pose")
        except ValueError as exc:
            raise InputError(str(exc)) from exc
        h, w = depth.shape
        ki = f.intrinsics
        try:
            intr = Intrinsics(ki.fx, ki.fy, ki.cx, ki.cy, ki.width or w, ki.height or h)
            frames.append(
                Frame(
                    index=first_index + i,
                    name=f.name or f"update-{first_index + i}",
                    rgb=rgb,
                    depth=depth,
                    pose=pose,
                    intrinsics=intr,
                    instances=inst,
                )
            )
        except ValueError as exc:
            raise InputError(f"{where}: {exc}") from exc
    return frames, labels
