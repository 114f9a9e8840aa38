"""The wire contract of the TopoField service: request and response models, split by direction.

One definition, used by the service (FastAPI validates requests and documents responses with
these) and by the clients (HTTP and zenoh results are parsed into them). Nothing here imports
torch or the core library, so a robot can ``pip install ./clients`` and use them.

Naming: ``...Create`` / ``...Query`` / ``...Request`` go to the service, ``...Public`` /
``...Result`` come back. Geometry is in the scene's world frame: metres, z up, x = east,
y = north. Numbers must be finite: NaN and infinities are refused (Python's ``json`` reads
``NaN`` tokens, so the models reject them explicitly).

This module holds the models of scenes, jobs, region layouts, queries, planning, frames, robots
and uploads; the building blocks and the error document are :mod:`topofield_client.wire`'s,
the map's document, graph queries and change records :mod:`topofield_client.topomap`'s. Every
name users import from here still is here (re-exported from those two modules).
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field, Strict, StrictBool, StrictStr, model_validator

# re-exported: users import these from topofield_client.models
from topofield_client.topomap import (
    ChangeRecordPublic,
    EdgeChanges,
    EdgePage,
    EdgePublic,
    EdgeQuery,
    GraphSearch,
    GraphSearchResult,
    MapMetaPublic,
    NeighborsQuery,
    NeighborsResult,
    NeighborVertex,
    RegionContentsPublic,
    SearchHitPublic,
    TopoMapChanges,
    TopoMapNodeLink,
    TopoMapPublic,
    ValidationPublic,
    VertexChanges,
    VertexHitPublic,
    VertexPage,
    VertexPublic,
    VertexQuery,
    apply_changes,
)
from topofield_client.wire import (
    MAX_COORD,
    SCENE_ID_PATTERN,
    Base64,
    Coord,
    OutModel,
    PlaceText,
    Point,
    Point2or3,
    Problem,
    SceneId,
    StrictInt,
    StrictNumber,
    VertexIdIn,
    WireError,
    WireModel,
    dumps_json,
    json_integer,
    point_lists,
    points_payload,
    require_one_of,
)

__all__ = [
    "dumps_json",
    "point_lists",
    "points_payload",
    "MAX_COORD",
    "SCENE_ID_PATTERN",
    "StairsPublic",
    "BuildOptions",
    "ClusterPublic",
    "EdgePublic",
    "FloorPublic",
    "FloorsPublic",
    "FrameIn",
    "FramesUpdate",
    "Health",
    "HeatmapPublic",
    "IntrinsicsIn",
    "JobKind",
    "JobPublic",
    "JobState",
    "JobsPublic",
    "LiveScenePublic",
    "LiveSettings",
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


# --- health ---------------------------------------------------------------------------------
class Health(OutModel):
    """Liveness: the process answers."""

    status: Literal["ok"] = "ok"
    version: str


class Readiness(OutModel):
    """Readiness: the store is readable, workers run, zenoh (when enabled) is open."""

    ready: bool
    checks: dict[str, str]
    """Check name -> ``"ok"`` or what is wrong."""


# --- scenes ---------------------------------------------------------------------------------
class SyntheticSpec(WireModel):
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


class BuildOptions(WireModel):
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
    refine_poses: StrictBool = False
    """Refine drifting poses before the build (frame-to-frame GICP, loop closures at revisits,
    a pose graph; the server's ``topofield[poses]`` extra): for poses recorded in an odometry
    frame, which an upload's ``scan check`` report warns of."""


class LiveSettings(WireModel):
    """A live scene's settings (``SceneCreate.live``): it starts with no frames, takes them
    from ``POST .../frames`` and trains while they arrive (issue 26)."""

    preset: Literal["cpu", "paper"] = "cpu"
    """Field preset (its architecture and learning rate)."""
    regions: RegionLayoutUpdate | None = None
    """A drawn region layout, given up front; None: rooms proposed from the growing depth."""
    intrinsics: IntrinsicsIn | None = None
    """The camera, when known up front: frames of another camera are refused (422). None:
    each frame's own."""
    steps_per_round: StrictInt = Field(40, ge=1, le=10_000)
    """Optimizer steps between looks at new frames."""
    batch_size: StrictInt = Field(2048, ge=64, le=65_536)
    """Points per optimizer step."""
    snapshot_seconds: StrictNumber = Field(5.0, gt=0, le=3600)
    """A new snapshot (index + layout + map, a bundle revision) at most this often."""
    new_share: StrictNumber = Field(0.5, ge=0, le=1)
    """Share of each step's points drawn from the newest frames (the rest from all)."""
    recent_frames: StrictInt = Field(16, ge=1, le=5000)
    """Frames that count as new."""
    finish_steps: StrictInt = Field(80, ge=0, le=100_000)
    """Steps trained on all frames before the final bundle (``POST .../finish``), at least."""
    min_steps: StrictInt = Field(400, ge=0, le=1_000_000)
    """Steps the field has in all when the final bundle is written: finishing trains on until
    then (about the cpu preset's batch build at the default batch size)."""
    pixel_probability: StrictNumber = Field(0.12, gt=0, le=1)
    """Share of each frame's pixels sampled as training points."""
    bounds: list[list[StrictNumber]] | None = Field(None, min_length=2, max_length=2)
    """The field's world bounds ``[[x, y, z], [x, y, z]]`` (lo, hi), metres, when known;
    None: the first frames' extent plus ``margin``."""
    margin: StrictNumber = Field(4.0, ge=0, le=100)
    """Metres added around the first frames' points (x and y) for the field's bounds."""
    finish_idle_seconds: StrictNumber | None = Field(None, gt=0, le=86_400)
    """The stream's end: once frames came and then none for this many seconds, the service
    finishes the scene itself as ``POST .../finish`` does (a ROS 2 robot's stream has no last
    message; later frames update the finished scene's map). None: only an explicit finish."""

    @model_validator(mode="after")
    def _bounds(self) -> LiveSettings:
        if self.bounds is not None:
            lo, hi = self.bounds
            if len(lo) != 3 or len(hi) != 3 or any(a >= b for a, b in zip(lo, hi, strict=True)):
                raise ValueError("bounds must be [[x, y, z], [x, y, z]] with lo < hi")
        return self


class SceneCreate(WireModel):
    """Build a scene, as a job: from a scan on the server or from a synthetic spec; or create
    a live scene (``live``), trained from the frames sent to it. Give exactly one of
    ``scan_path``, ``synthetic``, ``scan_id`` and ``live`` (null counts as not given); the
    service answers 422 otherwise."""

    # A plain object: every field is a property and "exactly one source" is checked by the
    # model (422), not stated as a top-level oneOf beside the properties, of which code
    # generators keep only the branch fields (openapi-python-client 0.29, issue 28).
    scene_id: SceneId
    scan_path: str | None = Field(
        None,
        min_length=1,
        max_length=4096,
        pattern=r"^[^\x00]+$",
        description="A scan directory on the server, inside its allowed scan root (one of "
        "scan_path, synthetic, scan_id).",
    )
    synthetic: SyntheticSpec | None = Field(
        None,
        description="Generate a synthetic apartment instead of reading a scan (one of "
        "scan_path, synthetic, scan_id).",
    )
    scan_id: SceneId | None = Field(
        None,
        description="A scan uploaded with POST /v1/scans (one of scan_path, synthetic, scan_id, "
        "live).",
    )
    live: LiveSettings | None = Field(
        None,
        description="Create a live scene with no frames, trained from the frames sent to it "
        "(one of scan_path, synthetic, scan_id, live).",
    )
    build: BuildOptions = Field(default_factory=BuildOptions)
    replace: StrictBool = False
    """Rebuild a scene that exists (it keeps serving its old bundle until the new one is
    written). Without it an existing id is a conflict (409)."""

    @model_validator(mode="after")
    def _one_source(self) -> SceneCreate:
        require_one_of(self, "scan_path", "synthetic", "scan_id", "live")
        return self


class ScenePublic(OutModel):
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


class ScenesPublic(OutModel):
    """All scenes in the store."""

    scenes: list[ScenePublic]
    count: int


# --- jobs -----------------------------------------------------------------------------------
JobState = Literal["queued", "running", "succeeded", "failed", "cancelled"]
JobKind = Literal["build", "update"]


class JobPublic(OutModel):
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


class JobsPublic(OutModel):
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


class RegionIn(WireModel):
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
    name: StrictStr | None = Field(None, min_length=1, max_length=200, pattern=r"\S")
    """The room's own name ("Office 2.14"); None: the map names it from its label ("office 3"
    where several rooms share it)."""


class RegionLayoutUpdate(WireModel):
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


class RegionPublic(OutModel):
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
    name: str | None = None
    """The room's own name, where the layout gives one."""


class RegionLayoutPublic(OutModel):
    """A scene's region layout (``GET .../regions.json``, the scan's ``regions.json`` form):
    the layout it was built with, or the one saved since for its next rebuild."""

    regions: list[RegionPublic]
    meta: dict[str, Any] = Field(default_factory=dict)

    def to_update(self) -> RegionLayoutUpdate:
        """The same layout as a request body (to edit and send back)."""
        return RegionLayoutUpdate.model_validate(self.model_dump(mode="json", exclude_none=True))


class RegionsSaved(OutModel):
    """A region layout saved into a scene's bundle, and the rebuild that uses it."""

    scene_id: str
    revision: int
    """The bundle revision that holds the layout."""
    regions: int
    """Regions in the layout."""
    job: JobPublic | None = None
    """The rebuild job (None when no rebuild was asked for)."""


# --- position inference ---------------------------------------------------------------------
class RegionQuery(WireModel):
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


class RegionResult(OutModel):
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


class ObjectQuery(WireModel):
    """Points whose object to infer."""

    points: list[Point] = Field(min_length=1)
    scores: StrictBool = False
    """Return the (N, O) similarity to every object label."""


class ObjectResult(OutModel):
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


class LocalizeRequest(WireModel):
    """Where in the scene is this text, or this view? Give exactly one of ``text`` and
    ``image_base64`` (a PNG or JPEG; null counts as not given): the service answers 422
    otherwise. An image file goes as multipart to ``POST .../localize/image``."""

    # a plain object, as SceneCreate (see there): the model checks "exactly one"
    text: str | None = Field(
        None,
        min_length=1,
        max_length=1000,
        examples=["sink in the kitchen"],
        description="What to find, in words (one of text, image_base64).",
    )
    image_base64: Base64 | None = Field(
        None, description="A view: a PNG or JPEG, base64 (one of text, image_base64)."
    )
    # a StrictInt with its bounds first: after the validator they would land in the JSON
    # Schema as "ge" / "le", which are no JSON Schema keywords (minimum / maximum)
    top_k: (
        Annotated[int, Field(ge=1, le=10_000), BeforeValidator(json_integer), Strict()] | None
    ) = None
    """Best points kept (default: the scene's, 256)."""
    heatmap: StrictBool = False
    """Also return a top-down similarity heatmap."""

    @model_validator(mode="after")
    def _one_query(self) -> LocalizeRequest:
        require_one_of(self, "text", "image_base64")
        return self


class ClusterPublic(OutModel):
    """A group of best points: a box, its score and predicted region."""

    center: Point
    bbox_min: Point
    bbox_max: Point
    score: float
    """Mean similarity of its points."""
    n_points: int
    region: str | None = None
    """The region type the field predicts for its points."""
    room: str | None = None
    """The name of the room holding its centre ("office 3"), where the map names its rooms."""
    room_id: int | None = None
    """That room's region vertex id."""


class HeatmapPublic(OutModel):
    """Top-down similarity map: ``values[iy][ix]`` in [0, 1], null where no point falls; cell
    (0, 0) has its corner at ``origin`` (x, y)."""

    origin: list[float]
    resolution: float
    """Cell size, metres."""
    width: int
    height: int
    values: list[list[float | None]]


class LocalizeResult(OutModel):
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
class PlanRequest(WireModel):
    """Plan a route. ``start``: a position (x, y[, z]) in metres, a vertex id or a text;
    ``goal``: a vertex id or a text ("sink in the kitchen", "kitchen on the first floor", "the
    bathroom upstairs"). In a building a position's storey is the one its z lies in (the
    lowest without z); storeys are counted from the bottom ("floor 1", the first or ground
    floor, is the lowest); a plan between storeys takes the stairs."""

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


class RouteStepPublic(OutModel):
    """A vertex on the route."""

    id: int
    node_type: str
    class_name: str = Field(alias="class")


class WaypointPublic(OutModel):
    """A metric waypoint with the region the field predicts there."""

    x: float
    y: float
    z: float
    region: str | None = None
    region_vertex: int | None = None
    floor: int | None = None
    """The storey the waypoint is on (0 the lowest, "floor 1"); on stairs the storey of the
    steps under it. None: the scene has one storey."""
    stairs: int | None = None
    """The stairs vertex the waypoint climbs or descends; None off the stairs."""


class TextMatchPublic(OutModel):
    """How a text goal was matched to a vertex."""

    text: str
    vertex: int
    kind: str
    """``region`` or ``object``."""
    score: float
    region_named: str | None = None
    floor: int | None = None
    """The storey the text names ("kitchen on the first floor": 0), if any."""


class PlanResult(OutModel):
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


class LiveScenePublic(OutModel):
    """Where a live scene stands (``POST /v1/scenes`` with ``live``, its frames, ``GET`` and
    ``POST .../finish``)."""

    scene_id: str
    state: Literal["loading", "waiting", "training", "finished", "failed"]
    """``loading`` its encoders (frames sent meanwhile wait), ``waiting`` for frames it can
    train on, ``training``, ``finished`` (its final bundle is written) or ``failed``
    (``error`` says why)."""
    frames_received: int
    frames_trained: int
    """Frames whose targets are in training."""
    rounds: int
    steps: int
    """Optimizer steps so far."""
    snapshots: int
    revision: int | None = None
    """The bundle revision of the latest snapshot (queries answer from it); None: none yet."""
    rooms: int
    """Regions of the current layout."""
    training_seconds: float
    stage_seconds: dict[str, float] = Field(default_factory=dict)
    """Seconds spent so far per stage of the trainer's loop: ``targets``, ``layout``,
    ``train``, ``snapshot``, ``checkpoint``."""
    error: str | None = None


# --- map updates ----------------------------------------------------------------------------
class IntrinsicsIn(WireModel):
    """Pinhole intrinsics in pixels (width/height default to the image's)."""

    fx: StrictNumber = Field(gt=0)
    fy: StrictNumber = Field(gt=0)
    cx: StrictNumber
    cy: StrictNumber
    # bounds before the validator, as LocalizeRequest.top_k
    width: Annotated[int, Field(ge=1), BeforeValidator(json_integer), Strict()] | None = None
    height: Annotated[int, Field(ge=1), BeforeValidator(json_integer), Strict()] | None = None


class FrameIn(WireModel):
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


class FramesUpdate(WireModel):
    """New frames to fold into the scene's map (paper: "Updating"), as a job."""

    frames: list[FrameIn] = Field(min_length=1, max_length=256)
    instance_labels: dict[Annotated[str, Field(pattern=r"^[0-9]{1,9}$")], str] = Field(
        default_factory=dict, json_schema_extra={"additionalProperties": False}
    )
    """Instance id (as a string) -> object class, for the frames' instance masks."""


# --- zenoh robot streams --------------------------------------------------------------------
class OccupancyPublic(OutModel):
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
    floor: int = 0
    """The storey this grid is of (0 the lowest; ``?floor=k`` picks a building's storey)."""
    floor_z: float | None = None
    """Height of that storey's floor, metres (None: a scene built before floors)."""


class FloorPublic(OutModel):
    """One storey of a scene (``GET /v1/scenes/{id}/floors``)."""

    index: int
    """0 the lowest; the ``floor`` of vertices, waypoints and ``?floor=`` everywhere."""
    name: str
    """"floor 1" for index 0, upwards: the name text goals use."""
    z_min: float
    """Lower end of the storey's height band, metres."""
    z_max: float
    """Upper end of the band, metres."""
    floor_z: float
    """Height of its floor, metres."""
    vertex: int | None = None
    """Its floor vertex in the map (None: a map without floors)."""
    regions: list[int] = Field(default_factory=list)
    """Its region vertices."""


class StairsPublic(OutModel):
    """A flight of stairs between two storeys."""

    index: int
    floors: list[int]
    """(lower, upper) storey."""
    xy_min: list[float]
    """World x, y of its footprint's minimum corner, metres."""
    xy_max: list[float]
    vertex: int | None = None
    """Its stairs vertex in the map."""


class FloorsPublic(OutModel):
    """A scene's storeys and stairs; a scene of one storey has one floor and no stairs."""

    floors: list[FloorPublic]
    stairs: list[StairsPublic]


class RobotPose(WireModel):
    """A robot's pose on ``topofield/<scene>/robot/<robot>/pose``: a position, or a 4x4
    camera/base-to-world pose (row-major 16 numbers or 4 rows). Give exactly one of
    ``position`` and ``pose`` (null counts as not given)."""

    # a plain object, as SceneCreate (see there): the model checks "exactly one"
    position: Point | None = Field(None, description="(x, y, z), metres (one of position, pose).")
    pose: list[Coord] | list[list[Coord]] | None = Field(
        None, description="4x4 pose, row-major: 16 numbers or 4 rows (one of position, pose)."
    )
    stamp: StrictNumber | None = None
    """Sender's timestamp (seconds), echoed back."""

    @model_validator(mode="after")
    def _one(self) -> RobotPose:
        require_one_of(self, "position", "pose")
        return self


class RobotRegion(OutModel):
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


# --- uploaded scans -------------------------------------------------------------------------


class ScanPublic(OutModel):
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


class ScansPublic(OutModel):
    """The uploaded scans."""

    scans: list[ScanPublic]
    count: int
