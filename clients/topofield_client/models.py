"""The wire contract of the TopoField service: request and response models, split by direction.

One definition, used by the service (FastAPI validates requests and documents responses with
these) and by the clients (HTTP and zenoh results are parsed into them). Nothing here imports
torch or the core library, so a robot can ``pip install ./clients`` and use them.

Naming: ``...Create`` / ``...Query`` / ``...Request`` go to the service, ``...Public`` /
``...Result`` come back. Geometry is in the scene's world frame: metres, z up, x = east,
y = north. Numbers must be finite: NaN and infinities are refused (Python's ``json`` reads
``NaN`` tokens, so the models reject them explicitly).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    Strict,
    StrictBool,
    StrictStr,
    model_validator,
)

try:  # the fast JSON writer of request bodies, when installed (the `fast` extra)
    import orjson as _orjson
except ImportError:  # pragma: no cover - depends on the install
    _orjson = None  # type: ignore[assignment, unused-ignore]

__all__ = [
    "dumps_json",
    "point_lists",
    "points_payload",
    "MAX_COORD",
    "SCENE_ID_PATTERN",
    "BuildOptions",
    "ClusterPublic",
    "EdgePublic",
    "FrameIn",
    "FramesUpdate",
    "Health",
    "HeatmapPublic",
    "IntrinsicsIn",
    "JobKind",
    "JobPublic",
    "JobState",
    "JobsPublic",
    "LocalizeRequest",
    "LocalizeResult",
    "MapMetaPublic",
    "ObjectQuery",
    "ObjectResult",
    "PlanRequest",
    "PlanResult",
    "Point",
    "Problem",
    "Readiness",
    "MAX_LAYOUT_REGIONS",
    "MAX_LAYOUT_VERTICES",
    "MAX_POLYGON_VERTICES",
    "RegionIn",
    "RegionLayoutPublic",
    "RegionLayoutUpdate",
    "RegionPublic",
    "RegionQuery",
    "RegionResult",
    "RegionsSaved",
    "OccupancyPublic",
    "RobotPose",
    "RobotRegion",
    "RouteStepPublic",
    "SceneCreate",
    "ScenePublic",
    "ScenesPublic",
    "ScanPublic",
    "ScansPublic",
    "SyntheticSpec",
    "TextMatchPublic",
    "TopoMapNodeLink",
    "TopoMapPublic",
    "ValidationPublic",
    "VertexPublic",
    "WaypointPublic",
    "WireError",
]

SCENE_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
"""Scene ids: 1-64 letters, digits, ``_``, ``-`` or ``.``, starting with a letter or digit."""


def _json_integer(value: Any) -> Any:
    """JSON Schema's ``integer`` is any number with a zero fractional part (2020-12 §6.1.1):
    ``8.0`` is one, so it is taken as ``8``; ``8.5``, ``"8"`` and ``true`` stay refused."""
    if isinstance(value, float) and value.is_integer() and abs(value) < 2**63:
        return int(value)
    return value


StrictInt = Annotated[int, BeforeValidator(_json_integer), Strict()]
"""An integer on the wire: a JSON integer (or an integral float, as JSON Schema counts it);
never a string or a boolean."""


SceneId = Annotated[str, Field(pattern=SCENE_ID_PATTERN, examples=["apartment"])]
MAX_COORD = 1e6
"""Largest coordinate magnitude accepted, metres (beyond it float32 loses the metre)."""
Coord = Annotated[float, Strict(), Field(ge=-MAX_COORD, le=MAX_COORD)]
"""A coordinate, metres: a JSON number (strict: ``true`` or ``"1"`` are refused, not coerced)."""
StrictNumber = Annotated[float, Strict()]
"""A JSON number (an integer is fine; booleans and numeric strings are refused)."""
Point = Annotated[list[Coord], Field(min_length=3, max_length=3, examples=[[1.0, 2.0, 1.0]])]
"""A 3D point (x, y, z), metres, world frame."""
Point2or3 = Annotated[list[Coord], Field(min_length=2, max_length=3)]


def _given(name: str, json_type: str) -> dict[str, Any]:
    """A ``oneOf`` branch: ``name`` present and not null (null counts as absent)."""
    return {"required": [name], "properties": {name: {"type": json_type}}}


class _Wire(BaseModel):
    """Base of every wire model: finite numbers only, unknown fields refused on requests."""

    model_config = ConfigDict(
        allow_inf_nan=False, extra="forbid", validate_by_name=True, serialize_by_alias=True
    )


class _Out(BaseModel):
    """Base of response models: unknown fields are ignored (newer servers may add some)."""

    model_config = ConfigDict(
        allow_inf_nan=False, extra="ignore", validate_by_name=True, serialize_by_alias=True
    )


# --- errors ---------------------------------------------------------------------------------
class Problem(BaseModel):
    """An error (RFC 9457 ``application/problem+json``)."""

    model_config = ConfigDict(extra="allow")

    type: str = "about:blank"
    """A URI naming the kind of problem (``urn:topofield:problem:<slug>``)."""
    title: str
    """Short summary of the kind of problem."""
    status: int
    """The HTTP status code."""
    detail: str = ""
    """What went wrong in this case, in words."""
    instance: str | None = None
    """The request path (HTTP) or key expression (zenoh) it happened on."""
    reason: str | None = None
    """A machine-readable cause where one exists (planning: ``unreachable``,
    ``unknown_target``, ``unknown_start``, ``start_not_free``, ``goal_not_free``)."""
    errors: list[dict[str, Any]] | None = None
    """Validation errors: where (``loc``), what (``msg``) and the error ``type``."""


class WireError(BaseModel):
    """The error object a zenoh queryable replies with: ``{"error": {...}}``."""

    error: Problem


# --- health ---------------------------------------------------------------------------------
class Health(_Out):
    """Liveness: the process answers."""

    status: Literal["ok"] = "ok"
    version: str


class Readiness(_Out):
    """Readiness: the store is readable, workers run, zenoh (when enabled) is open."""

    ready: bool
    checks: dict[str, str]
    """Check name -> ``"ok"`` or what is wrong."""


# --- scenes ---------------------------------------------------------------------------------
class SyntheticSpec(_Wire):
    """A procedural apartment to generate and build (the embedded default scene)."""

    seed: StrictInt = Field(0, ge=0, le=2**31 - 1)
    rooms: StrictInt = Field(6, ge=4, le=8)
    frames: StrictInt = Field(150, ge=1, le=5000)
    width: StrictInt = Field(320, ge=8, le=2048)
    height: StrictInt = Field(240, ge=8, le=2048)


ScanFormatName = Literal[
    "auto", "native", "replica", "scannet", "matterport3d", "rosbag", "record3d"
]
"""The scan readers of ``topofield.scan.formats.FORMATS`` (and ``auto``)."""


class BuildOptions(_Wire):
    """How to build a scene."""

    preset: Literal["cpu", "paper"] = "cpu"
    """Field + training preset: ``cpu`` (minutes on 2 cores) or ``paper``."""
    mode: Literal["topofield", "clipfield"] = "topofield"
    """``topofield`` (layout-aware targets) or the ``clipfield`` baseline."""
    max_seconds: StrictNumber | None = Field(None, gt=0, le=7 * 24 * 3600)
    """Training time budget, seconds (None = the preset's)."""
    evaluate: StrictBool = True
    """Measure the metrics the scan's ground truth supports (stored in the manifest)."""
    validator: Literal["prior", "llm"] = "prior"
    """Edge validator: the offline prior, or the LLM the service is configured with."""
    scan_format: ScanFormatName = "auto"
    """Reader of a server-side scan (``auto``: detected from its files)."""
    regions: Literal["default", "scan", "auto"] = "default"
    """Where the regions come from: ``default`` the scan's layout when it has one, else
    proposed from its depth; ``scan`` the scan's (an error without one); ``auto`` proposed
    (rooms from geometry, named from the objects found in them)."""


class SceneCreate(_Wire):
    """Build a scene, as a job: from a scan on the server or from a synthetic spec."""

    model_config = ConfigDict(
        **_Wire.model_config,
        json_schema_extra={
            "oneOf": [
                _given("scan_path", "string"),
                _given("synthetic", "object"),
                _given("scan_id", "string"),
            ]
        },
    )

    scene_id: SceneId
    scan_path: str | None = Field(None, min_length=1, max_length=4096, pattern=r"^[^\x00]+$")
    """A scan directory on the server, inside its allowed scan root."""
    synthetic: SyntheticSpec | None = None
    """Generate a synthetic apartment instead of reading a scan."""
    scan_id: SceneId | None = None
    """A scan uploaded with ``POST /v1/scans``."""
    build: BuildOptions = Field(default_factory=BuildOptions)
    replace: StrictBool = False
    """Rebuild a scene that exists (it keeps serving its old bundle until the new one is
    written). Without it an existing id is a conflict (409)."""

    @model_validator(mode="after")
    def _one_source(self) -> SceneCreate:
        given = [x is not None for x in (self.scan_path, self.synthetic, self.scan_id)]
        if sum(given) != 1:
            raise ValueError("give exactly one of scan_path, synthetic and scan_id")
        return self


class ScenePublic(_Out):
    """A scene as the service reports it (its manifest summarised)."""

    scene_id: str
    mode: str | None = None
    """``topofield`` or ``clipfield``."""
    preset: str | None = None
    revision: int = 0
    """Bundle revision: bumped by every rebuild and map update."""
    created: str | None = None
    """ISO 8601 UTC time the scene was first written."""
    updated: str | None = None
    """ISO 8601 UTC time of the latest revision."""
    size_bytes: int = 0
    """Size of the bundle on disk."""
    encoders: dict[str, Any] = Field(default_factory=dict)
    """The encoders the field was built with (role -> name, dims, options)."""
    metrics: dict[str, Any] = Field(default_factory=dict)
    """Build metrics (targets, training, index, map counts, evaluation)."""
    region_labels: list[str] = Field(default_factory=list)
    object_labels: list[str] = Field(default_factory=list)
    build_seconds: float | None = None
    loaded: bool = False
    """Whether the scene is in memory now."""
    memory_bytes: int | None = None
    """Resident size of the loaded field + index (when loaded)."""
    active_job: str | None = None
    """The job building or updating this scene now, if any."""


class ScenesPublic(_Out):
    """All scenes in the store."""

    scenes: list[ScenePublic]
    count: int


# --- jobs -----------------------------------------------------------------------------------
JobState = Literal["queued", "running", "succeeded", "failed", "cancelled"]
JobKind = Literal["build", "update"]


class JobPublic(_Out):
    """Long work (a build, a map update) and where it stands."""

    id: str
    kind: JobKind
    scene_id: str
    state: JobState
    stage: str | None = None
    """Current stage (build: encoders, targets, train, index, map, evaluate, write, done)."""
    progress: float = Field(0.0, ge=0.0, le=1.0)
    error: str | None = None
    """Why it failed (state ``failed``)."""
    result: dict[str, Any] | None = None
    """What it produced (state ``succeeded``)."""
    created: datetime
    started: datetime | None = None
    finished: datetime | None = None
    cancel_requested: bool = False

    @property
    def done(self) -> bool:
        """Whether the job has finished (succeeded, failed or cancelled)."""
        return self.state in ("succeeded", "failed", "cancelled")


class JobsPublic(_Out):
    """Jobs, newest first."""

    jobs: list[JobPublic]
    count: int


# --- region layouts (regions.json) ----------------------------------------------------------
MAX_LAYOUT_REGIONS = 256
"""Most regions a layout sent to the service may hold."""
MAX_POLYGON_VERTICES = 512
"""Most vertices of one region polygon."""
MAX_LAYOUT_VERTICES = 8192
"""Most vertices of all the polygons of a layout together."""

Vertex2 = Annotated[list[Coord], Field(min_length=2, max_length=2, examples=[[1.0, 2.0]])]
"""A polygon vertex (x, y), metres, world frame."""


class RegionIn(_Wire):
    """One region (room) of a layout: a simple polygon in world (x, y), metres. The service
    refuses (422) polygons that intersect themselves, repeat a vertex or have (almost) no
    area."""

    id: StrictInt = Field(ge=0, le=2**31 - 1)
    """Unique within the layout."""
    label: StrictStr = Field(min_length=1, max_length=200, pattern=r"\S")
    """The room's name / class, e.g. ``kitchen`` (rooms may share one)."""
    polygon: list[Vertex2] = Field(min_length=3, max_length=MAX_POLYGON_VERTICES)
    """Vertices in order (either winding), the closing edge implied."""
    z_min: Coord | None = None
    """Lower z bound, metres (None: unbounded)."""
    z_max: Coord | None = None
    """Upper z bound, metres (None: unbounded)."""
    name_method: StrictStr | None = Field(None, max_length=64)
    """How a proposed label was decided (``clip``, ``objects``, ...); None: drawn by hand."""
    name_confidence: StrictNumber | None = Field(None, ge=0.0, le=1.0)
    """Confidence of a proposed label; None: drawn by hand."""


class RegionLayoutUpdate(_Wire):
    """A scene's region layout as ``regions.json`` holds it (``PUT .../regions.json``)."""

    regions: list[RegionIn] = Field(min_length=1, max_length=MAX_LAYOUT_REGIONS)
    meta: dict[str, Any] = Field(default_factory=dict)
    """Free-form notes kept beside the regions."""

    @model_validator(mode="after")
    def _consistent(self) -> RegionLayoutUpdate:
        ids = [r.id for r in self.regions]
        if len(set(ids)) != len(ids):
            raise ValueError(f"region ids must be unique, got {ids}")
        total = sum(len(r.polygon) for r in self.regions)
        if total > MAX_LAYOUT_VERTICES:
            raise ValueError(f"{total} polygon vertices in all; at most {MAX_LAYOUT_VERTICES}")
        return self


class RegionPublic(_Out):
    """One region of a scene's layout."""

    id: int
    label: str
    polygon: list[list[float]]
    """(x, y) vertices, metres, world frame."""
    z_min: float | None = None
    z_max: float | None = None
    name_method: str | None = None
    """How a proposed label was decided; None: drawn by hand."""
    name_confidence: float | None = None


class RegionLayoutPublic(_Out):
    """A scene's region layout (``GET .../regions.json``, the scan's ``regions.json`` form):
    the layout it was built with, or the one saved since for its next rebuild."""

    regions: list[RegionPublic]
    meta: dict[str, Any] = Field(default_factory=dict)

    def to_update(self) -> RegionLayoutUpdate:
        """The same layout as a request body (to edit and send back)."""
        return RegionLayoutUpdate.model_validate(self.model_dump(mode="json", exclude_none=True))


class RegionsSaved(_Out):
    """A region layout saved into a scene's bundle, and the rebuild that uses it."""

    scene_id: str
    revision: int
    """The bundle revision that holds the layout."""
    regions: int
    """Regions in the layout."""
    job: JobPublic | None = None
    """The rebuild job (None when no rebuild was asked for)."""


# --- position inference ---------------------------------------------------------------------
class RegionQuery(_Wire):
    """Points whose region to infer (paper: position attribute inference)."""

    points: list[Point] = Field(min_length=1)
    """(N, 3) world points, metres."""
    probabilities: StrictBool | None = None
    """Return the per-region probabilities of every point (default: yes, or no with
    ``compact``)."""
    compact: StrictBool = False
    """The compact response for many points (a dashboard's region map): no label string per
    point (``region`` is omitted: the label is ``labels[index[i]]``) and probabilities only when
    asked for. For 100k points it is about a fifth of the full response's bytes."""

    @property
    def wants_probabilities(self) -> bool:
        return (not self.compact) if self.probabilities is None else self.probabilities


class RegionResult(_Out):
    """The region of each point."""

    labels: list[str]
    """The scene's region vocabulary (the columns of ``probabilities``)."""
    region: list[str | None] | None = None
    """Region label per point, ``null`` where the point is in no room (``reason`` says why);
    omitted in the compact response: :meth:`region_labels` gives it from ``index``."""
    index: list[int]
    """Index of the label in ``labels`` per point (the region id), -1 where none."""
    vertex: list[int | None]
    """The map's region vertex of that label holding the point (None when none is near)."""
    confidence: list[float]
    """Probability of the label per point (0 where none): inside a room's polygon it grows
    with the distance from the room's edge, elsewhere it is the field's probability."""
    probabilities: list[list[float]] | None = None
    """(N, R) probabilities over ``labels`` (when asked for; zeros where none)."""
    reason: list[str | None] | None = None
    """Why a point is in no region (``below the floor``, ``above the ceiling``, ``in a wall``,
    ``beyond the scan``, ``outside every room``), None where it is in one; omitted when every
    point is in one."""
    revision: int
    """Bundle revision that answered."""

    def region_labels(self) -> list[str | None]:
        """The label per point (None: in no region), in the full and compact response alike."""
        if self.region is not None:
            return self.region
        return [self.labels[i] if i >= 0 else None for i in self.index]


class ObjectQuery(_Wire):
    """Points whose object to infer."""

    points: list[Point] = Field(min_length=1)
    scores: StrictBool = False
    """Return the (N, O) similarity to every object label."""


class ObjectResult(_Out):
    """The object at each point (None = background)."""

    labels: list[str]
    """The scene's object vocabulary."""
    object: list[str | None]
    index: list[int]
    """Index into ``labels``, -1 for background."""
    score: list[float]
    """Best object similarity per point."""
    background_score: list[float]
    """Best similarity to a region name (what background points were trained to)."""
    scores: list[list[float]] | None = None
    revision: int


# --- localization ---------------------------------------------------------------------------
BASE64_PATTERN = r"^(?:[A-Za-z0-9+/]{4})*(?:[A-Za-z0-9+/]{2}==|[A-Za-z0-9+/]{3}=|[A-Za-z0-9+/]{4})$"
"""Standard base64 (RFC 4648 §4, padded, no line breaks), at least one quantum: what the
service decodes (``base64.b64decode(validate=True)``)."""
Base64 = Annotated[
    str,
    Field(min_length=4, pattern=BASE64_PATTERN, json_schema_extra={"contentEncoding": "base64"}),
]
VertexIdIn = Annotated[int, Strict(), Field(ge=0, le=2**31 - 1), BeforeValidator(_json_integer)]
"""A vertex id in a request (ids are >= 0)."""
WORDS_PATTERN = r"[^\s\x1c-\x1f]"
"""Some character that is not blank: Python's ``str.split`` also splits at the information
separators U+001C-U+001F, which are not Unicode White_Space (the regex class s)."""
PlaceText = Annotated[StrictStr, Field(min_length=1, max_length=1000, pattern=WORDS_PATTERN)]
"""A place named in words ("sink in the kitchen"): not blank, at most 1000 characters."""


class LocalizeRequest(_Wire):
    """Where in the scene is this text, or this view? Give exactly one of ``text`` and
    ``image_base64`` (a PNG or JPEG)."""

    model_config = ConfigDict(
        **_Wire.model_config,
        json_schema_extra={"oneOf": [_given("text", "string"), _given("image_base64", "string")]},
    )

    text: str | None = Field(None, min_length=1, max_length=1000, examples=["sink in the kitchen"])
    image_base64: Base64 | None = None
    top_k: StrictInt | None = Field(None, ge=1, le=10_000)
    """Best points kept (default: the scene's, 256)."""
    heatmap: StrictBool = False
    """Also return a top-down similarity heatmap."""

    @model_validator(mode="after")
    def _one_query(self) -> LocalizeRequest:
        if (self.text is None) == (self.image_base64 is None):
            raise ValueError("give exactly one of text and image_base64")
        return self


class ClusterPublic(_Out):
    """A group of best points: a box, its score and predicted region."""

    center: Point
    bbox_min: Point
    bbox_max: Point
    score: float
    """Mean similarity of its points."""
    n_points: int
    region: str | None = None


class HeatmapPublic(_Out):
    """Top-down similarity map: ``values[iy][ix]`` in [0, 1], null where no point falls; cell
    (0, 0) has its corner at ``origin`` (x, y)."""

    origin: list[float]
    resolution: float
    """Cell size, metres."""
    width: int
    height: int
    values: list[list[float | None]]


class LocalizeResult(_Out):
    """The answer to a text or image query."""

    query: str
    kind: Literal["text", "image"]
    heads: dict[str, float]
    """Field heads compared with the query and their weights."""
    points: list[Point]
    """Best points, best first."""
    scores: list[float]
    clusters: list[ClusterPublic]
    """Boxes of best points, best first."""
    view_region: str | None = None
    """Image queries: the region the view most likely shows."""
    region_scores: dict[str, float] | None = None
    heatmap: HeatmapPublic | None = None
    revision: int


# --- planning -------------------------------------------------------------------------------
class PlanRequest(_Wire):
    """Plan a route. ``start``: a position (x, y[, z]) in metres, a vertex id or a text;
    ``goal``: a vertex id or a text ("sink in the kitchen")."""

    start: Point2or3 | VertexIdIn | PlaceText = Field(examples=[[1.0, 1.0, 1.0]])
    goal: VertexIdIn | PlaceText = Field(examples=["kitchen"])

    @model_validator(mode="after")
    def _check(self) -> PlanRequest:
        for name, v in (("start", self.start), ("goal", self.goal)):
            if isinstance(v, int) and v < 0:
                raise ValueError(f"{name} vertex id must be >= 0")
            if isinstance(v, str) and not v.strip():
                raise ValueError(f"{name} text is empty")
            if isinstance(v, str) and len(v) > 1000:
                raise ValueError(f"{name} text is longer than 1000 characters")
        return self


class RouteStepPublic(_Out):
    """A vertex on the route."""

    id: int
    node_type: str
    class_name: str = Field(alias="class")


class WaypointPublic(_Out):
    """A metric waypoint with the region the field predicts there."""

    x: float
    y: float
    z: float
    region: str | None = None
    region_vertex: int | None = None


class TextMatchPublic(_Out):
    """How a text goal was matched to a vertex."""

    text: str
    vertex: int
    kind: str
    """``region`` or ``object``."""
    score: float
    region_named: str | None = None


class PlanResult(_Out):
    """A planned route: vertices to visit and metric waypoints."""

    start: list[float]
    """Start position (snapped to free space), metres."""
    start_vertex: int
    goal_vertex: int
    goal_position: list[float]
    route: list[RouteStepPublic]
    waypoints: list[WaypointPublic]
    length: float
    """Length of the waypoint path in x-y, metres."""
    goal_match: TextMatchPublic | None = None
    revision: int


# --- the topometric map (mirror of the core's document; openapi/topomap.schema.json) --------
class VertexPublic(_Out):
    """A region, object or entrance vertex."""

    id: int
    node_type: Literal["region", "object", "entrance"]
    class_name: str = Field(alias="class")
    caption: str = ""
    bbox_center: list[float]
    bbox_extent: list[float]
    """Full box size along x, y, z, metres."""
    regions: list[int] = Field(default_factory=list)
    observations: int = 0
    confidence: float = 1.0


class ValidationPublic(_Out):
    """Which validator kept an edge, and why."""

    source: str
    reason: str = ""
    fallback: str | None = None


class EdgePublic(_Out):
    """An edge between two vertices."""

    id: int
    edge_type: Literal["object_object", "object_region", "region_region", "region_entrance"]
    start_node: int
    end_node: int
    relationship: str
    position_relation: str = ""
    caption: str = ""
    validation: ValidationPublic | None = None


class MapMetaPublic(BaseModel):
    """Map metadata (revision, region vocabulary, frames seen, more keys allowed)."""

    model_config = ConfigDict(extra="allow")

    revision: int = 0
    region_labels: list[str] = Field(default_factory=list)
    frames_seen: int = 0


class TopoMapPublic(_Out):
    """The topometric map document (schema version 1)."""

    schema_version: int = 1
    vertices: list[VertexPublic]
    edges: list[EdgePublic]
    meta: MapMetaPublic = Field(default_factory=MapMetaPublic)

    def vertex(self, vertex_id: int) -> VertexPublic:
        """The vertex with this id (KeyError when absent)."""
        for v in self.vertices:
            if v.id == vertex_id:
                return v
        raise KeyError(f"no vertex {vertex_id} in the map")


class TopoMapNodeLink(_Out):
    """The topometric map as networkx node-link data (``format=node-link``): vertex fields
    flat on each node, edge fields flat on each link, ``graph`` holding the schema version and
    the map's meta."""

    directed: bool
    multigraph: bool
    graph: dict[str, Any]
    nodes: list[dict[str, Any]]
    links: list[dict[str, Any]]


# --- map updates ----------------------------------------------------------------------------
class IntrinsicsIn(_Wire):
    """Pinhole intrinsics in pixels (width/height default to the image's)."""

    fx: StrictNumber = Field(gt=0)
    fy: StrictNumber = Field(gt=0)
    cx: StrictNumber
    cy: StrictNumber
    width: StrictInt | None = Field(None, ge=1)
    height: StrictInt | None = Field(None, ge=1)


class FrameIn(_Wire):
    """One posed RGB-D frame."""

    name: str | None = Field(None, max_length=64)
    rgb_base64: Base64
    """PNG or JPEG colour image."""
    depth_base64: Base64
    """uint16 PNG depth; metres = value / ``depth_scale``, 0 = missing."""
    depth_scale: StrictNumber = Field(1000.0, gt=0)
    pose: list[Coord] = Field(min_length=16, max_length=16)
    """4x4 camera-to-world, row-major, OpenCV camera axes (x right, y down, z forward)."""
    intrinsics: IntrinsicsIn
    instances_base64: Base64 | None = None
    """Optional uint16 PNG of instance ids per pixel (0 = none), labelled by
    ``FramesUpdate.instance_labels`` (what the annotations detector needs)."""


class FramesUpdate(_Wire):
    """New frames to fold into the scene's map (paper: "Updating"), as a job."""

    frames: list[FrameIn] = Field(min_length=1, max_length=256)
    instance_labels: dict[Annotated[str, Field(pattern=r"^[0-9]{1,9}$")], str] = Field(
        default_factory=dict, json_schema_extra={"additionalProperties": False}
    )
    """Instance id (as a string) -> object class, for the frames' instance masks."""


# --- zenoh robot streams --------------------------------------------------------------------
class OccupancyPublic(_Out):
    """Where ``GET /v1/scenes/{id}/occupancy.png`` lies in the world (x east, y north, metres)."""

    resolution: float
    """Cell size, metres."""
    origin: list[float]
    """World x, y of the lower-left corner of cell (0, 0)."""
    width: int
    """Cells along x (image columns)."""
    height: int
    """Cells along y (image rows; row 0 = the lowest y)."""
    encoding: str = ""


class RobotPose(_Wire):
    """A robot's pose on ``topofield/<scene>/robot/<robot>/pose``: a position, or a 4x4
    camera/base-to-world pose (row-major 16 numbers or 4 rows)."""

    model_config = ConfigDict(
        **_Wire.model_config,
        json_schema_extra={"oneOf": [_given("position", "array"), _given("pose", "array")]},
    )

    position: Point | None = None
    pose: list[Coord] | list[list[Coord]] | None = None
    stamp: StrictNumber | None = None
    """Sender's timestamp (seconds), echoed back."""

    @model_validator(mode="after")
    def _one(self) -> RobotPose:
        if (self.position is None) == (self.pose is None):
            raise ValueError("give exactly one of position and pose")
        return self


class RobotRegion(_Out):
    """The answer on ``topofield/<scene>/robot/<robot>/region``."""

    robot: str
    position: Point
    region: str | None
    """The robot's region, None when it is in none (``reason`` says why)."""
    index: int
    """Index of the region label in the scene's vocabulary, -1 where none."""
    vertex: int | None = None
    confidence: float
    reason: str | None = None
    """Why the robot is in no region (see :attr:`RegionResult.reason`)."""
    stamp: float | None = None
    revision: int


def dumps_json(doc: Any) -> bytes:
    """A request body as JSON bytes. A numpy array in ``doc`` (from :func:`points_payload`)
    is written by orjson straight from its memory (100k points in ~10 ms, against ~280 ms for
    lists through the standard library); anything else by the standard library, which writes
    a NaN as ``NaN`` so that the server's refusal names it (orjson would write ``null``)."""
    if _orjson is not None and any(hasattr(v, "ndim") for v in doc.values()):
        try:
            return _orjson.dumps(doc, option=_orjson.OPT_SERIALIZE_NUMPY)
        except TypeError:
            pass  # an array orjson does not write (non-native byte order, ...): lists below
    return json.dumps(doc, default=_tolist).encode()


def _tolist(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def points_payload(points: Any) -> Any:
    """Points for a request body: a finite numeric numpy array as an (N, 3) C-contiguous array
    (for :func:`dumps_json`), anything else as :func:`point_lists`."""
    dtype = getattr(points, "dtype", None)
    ndim = getattr(points, "ndim", None)
    if _orjson is not None and dtype is not None and dtype.kind in "fiu" and ndim in (1, 2):
        arr = points.reshape(1, -1) if ndim == 1 else points
        if arr.dtype.kind == "f" and arr.dtype.itemsize not in (4, 8):
            arr = arr.astype("float64")
        # only finite arrays (NaN != NaN; inf - inf is NaN): others go as lists, see dumps_json
        if arr.dtype.kind != "f" or bool(((arr - arr) == 0).all()):
            return arr if arr.flags.c_contiguous else arr.copy(order="C")
    return point_lists(points)


def point_lists(points: Any) -> list[list[float]]:
    """Numpy arrays and sequences of (x, y, z) to JSON lists (validation is the server's)."""
    if hasattr(points, "tolist"):
        points = points.tolist()
    if (
        isinstance(points, Sequence)
        and len(points) == 3
        and all(isinstance(v, int | float) for v in points)
    ):
        points = [points]
    return [list(p) for p in points]


# --- uploaded scans -------------------------------------------------------------------------


class ScanPublic(_Out):
    """A scan uploaded with ``POST /v1/scans`` (kept as a native scan on the server)."""

    scan_id: str
    """Pass it as ``scan_id`` to ``POST /v1/scenes`` to build a scene from this scan."""
    filename: str | None = None
    """The name the client gave the upload (informational)."""
    source_format: str
    """What was uploaded: ``native``, ``rosbag1``, ``rosbag2`` or ``record3d``."""
    frames: int
    upload_bytes: int
    size_bytes: int
    """Size of the native scan kept on the server."""
    created: str
    report: dict[str, Any] | None = None
    """The ``scan check`` report (depth, trajectory, reprojection, regions); left out of
    lists."""


class ScansPublic(_Out):
    """The uploaded scans."""

    scans: list[ScanPublic]
    count: int


# --- graph retrieval (issue 18) -------------------------------------------------------------
# Revisions here are the scene's bundle revision (``revision`` of every answer), which every
# write of the map bumps.
NodeTypeName = Literal["region", "object", "entrance"]


def _xyz(v: Any) -> Any:
    """``near`` as ``"x,y,z"`` (a query string) or a list of 3 numbers."""
    if isinstance(v, str):
        v = [v]
    if isinstance(v, list) and all(isinstance(x, str) for x in v):
        parts = [p for x in v for p in x.split(",")]
        try:
            return [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"near must be x,y,z numbers, got {','.join(v)!r}") from None
    return v


_Xyz = Annotated[
    list[Annotated[float, Field(ge=-MAX_COORD, le=MAX_COORD)]], Field(min_length=3, max_length=3)
]
Near = Annotated[_Xyz | None, BeforeValidator(_xyz)]
EdgeTypeName = Literal["object_object", "object_region", "region_region", "region_entrance"]


CURSOR_PATTERN = r"^[A-Za-z0-9_-]+$"
"""Cursors are unpadded base64url (RFC 4648 §5)."""


class VertexQuery(_Wire):
    """Filters of ``GET .../topomap/vertices`` (every given filter must hold)."""

    node_type: NodeTypeName | None = None
    class_name: str | None = Field(None, alias="class", min_length=1, max_length=200)
    """The class: equal (case-insensitive) with ``class_match=exact``, or with a sentence
    similarity of at least ``class_similarity`` with ``similar``."""
    class_match: Literal["exact", "similar"] = "exact"
    class_similarity: float = Field(0.6, ge=-1.0, le=1.0)
    region: int | str | None = None
    """A region vertex id or a region name: the objects and entrances of that region."""
    near: Near = None
    """(x, y, z), metres (``near=x,y,z`` in a query string): nearest first (distance to the
    vertex box)."""
    radius: float | None = Field(
        None, ge=0.0, le=MAX_COORD, description="Only with `near` (422 without it): within "
        "this distance of it, metres.",
    )  # fmt: skip
    k: int | None = Field(
        None, ge=1, le=1000, description="Only with `near` (422 without it): the k nearest."
    )
    min_confidence: float | None = Field(None, ge=0.0, le=1.0)
    limit: int = Field(100, ge=1, le=1000)
    cursor: str | None = Field(None, max_length=400, pattern=CURSOR_PATTERN)
    """``next_cursor`` of the previous page (bound to its revision and filters): one the
    service did not issue is 404, one of an older revision or of other filters 409."""


class VertexHitPublic(VertexPublic):
    """A vertex of a filtered list."""

    distance: float | None = None
    """Distance from ``near`` to its box, metres (with ``near``)."""
    similarity: float | None = None
    """Class similarity (with ``class_match=similar``)."""


class VertexPage(_Out):
    """A page of vertices."""

    vertices: list[VertexHitPublic]
    next_cursor: str | None = None
    """Pass it as ``cursor`` for the next page (None: the last page)."""
    total: int
    """Vertices in the whole list."""
    revision: int
    """The revision the list is of (every page of one listing: the same)."""


class EdgeQuery(_Wire):
    """Filters of ``GET .../topomap/edges``."""

    edge_type: EdgeTypeName | None = None
    start: int | None = Field(None, ge=0)
    end: int | None = Field(None, ge=0)
    vertex: int | None = Field(None, ge=0)
    """Either endpoint."""
    relationship: str | None = Field(None, min_length=1, max_length=200)
    limit: int = Field(100, ge=1, le=1000)
    cursor: str | None = Field(None, max_length=400, pattern=CURSOR_PATTERN)
    """As the vertices' ``cursor`` (404 / 409 when it does not continue this listing)."""


class EdgePage(_Out):
    """A page of edges."""

    edges: list[EdgePublic]
    next_cursor: str | None = None
    total: int
    revision: int


MAX_NEIGHBOR_DEPTH = 5
"""The most hops a neighbourhood query may ask for (``topofield.topomap.retrieval.MAX_DEPTH``)."""


class NeighborsQuery(_Wire):
    """``GET .../topomap/vertices/{vid}/neighbors``."""

    depth: int = Field(1, ge=0, le=MAX_NEIGHBOR_DEPTH)
    """Hops, at most 5 (the service's limit)."""
    edge_type: list[EdgeTypeName] | None = None
    """Only through edges of these types."""


class NeighborVertex(VertexPublic):
    """A vertex of a neighbourhood."""

    hops: int
    """Edges from the centre (the centre: 0)."""


class NeighborsResult(_Out):
    """The subgraph within ``depth`` hops of a vertex (``networkx.ego_graph``)."""

    center: int
    depth: int
    vertices: list[NeighborVertex]
    edges: list[EdgePublic]
    revision: int


class RegionContentsPublic(_Out):
    """A region with its objects, entrances and adjacent regions, and the edges among them."""

    region: VertexPublic
    objects: list[VertexPublic]
    entrances: list[VertexPublic]
    adjacent: list[VertexPublic]
    edges: list[EdgePublic]
    revision: int


class GraphSearch(_Wire):
    """``POST .../topomap/search``: vertices ranked for a text."""

    text: str = Field(
        min_length=1, max_length=1000, pattern=WORDS_PATTERN, examples=["chair in the kitchen"]
    )
    """Words (not blank)."""
    node_type: NodeTypeName | None = None
    near: Point | None = None
    """(x, y, z): breaks ties between equally good matches by distance, metres."""
    limit: int = Field(10, ge=1, le=1000)


class SearchHitPublic(VertexPublic):
    """A vertex found by a text search."""

    score: float
    """Cosine similarity of the text with the vertex's text (1.0: a region named exactly)."""
    matched: bool
    """Whether the text names this vertex (the planner's goal matching), not only resembles it."""
    distance: float | None = None
    field: float | None = None
    """For a named object among several: how well the field's text localization backs it, 0-1
    (1: its best cluster of matching points inside the object's box, 1/e at 0.5 m); ``score``
    includes a quarter of it."""


class GraphSearchResult(_Out):
    """Ranked vertices: those the text names first, then the others by similarity."""

    text: str
    hits: list[SearchHitPublic]
    kind: Literal["region", "object"] | None = None
    """What the text names (None: nothing; ``unresolved`` says why)."""
    region_named: str | None = None
    unresolved: str | None = None
    revision: int


class VertexChanges(_Out):
    added: list[VertexPublic] = Field(default_factory=list)
    changed: list[VertexPublic] = Field(default_factory=list)
    """Whole vertices, as they are now."""
    removed: list[int] = Field(default_factory=list)


class EdgeChanges(_Out):
    added: list[EdgePublic] = Field(default_factory=list)
    changed: list[EdgePublic] = Field(default_factory=list)
    removed: list[int] = Field(default_factory=list)


class ChangeRecordPublic(_Out):
    """What one write of the map changed (revision ``from_revision`` -> ``to_revision``)."""

    from_revision: int
    to_revision: int
    vertices: VertexChanges
    edges: EdgeChanges
    meta: MapMetaPublic
    """The map's whole ``meta`` after the change."""


class TopoMapChanges(_Out):
    """``GET .../topomap/changes?since=REV``: the records from ``since`` to ``revision``."""

    since: int
    revision: int
    too_old: bool = False
    """The service no longer keeps records that far back: fetch the whole map."""
    detail: str | None = None
    changes: list[ChangeRecordPublic] = Field(default_factory=list)


def apply_changes(doc: dict[str, Any], changes: Sequence[ChangeRecordPublic]) -> dict[str, Any]:
    """Replay change records onto a map document (``GET .../topomap`` JSON, as a dict); returns
    the new document (``doc`` is left as it was). The records must follow each other."""
    vertices = {int(v["id"]): v for v in doc["vertices"]}
    edges = {int(e["id"]): e for e in doc["edges"]}
    meta = dict(doc.get("meta", {}))
    last: int | None = None
    for c in changes:
        if last is not None and c.from_revision != last:
            raise ValueError(
                f"change records do not follow each other: {last} then {c.from_revision}"
            )
        last = c.to_revision
        for i in c.edges.removed:
            edges.pop(i, None)
        for i in c.vertices.removed:
            vertices.pop(i, None)
        for v in (*c.vertices.added, *c.vertices.changed):
            vertices[v.id] = v.model_dump(mode="json", by_alias=True)
        for e in (*c.edges.added, *c.edges.changed):
            edges[e.id] = e.model_dump(mode="json", by_alias=True)
        meta = c.meta.model_dump(mode="json")
    return {
        **{k: v for k, v in doc.items() if k not in ("vertices", "edges", "meta")},
        "vertices": [vertices[i] for i in sorted(vertices)],
        "edges": [edges[i] for i in sorted(edges)],
        "meta": meta,
    }


__all__ += [
    "ChangeRecordPublic",
    "EdgeChanges",
    "EdgePage",
    "EdgeQuery",
    "GraphSearch",
    "GraphSearchResult",
    "NeighborVertex",
    "NeighborsQuery",
    "NeighborsResult",
    "RegionContentsPublic",
    "SearchHitPublic",
    "TopoMapChanges",
    "VertexChanges",
    "VertexHitPublic",
    "VertexPage",
    "VertexQuery",
    "apply_changes",
]
