"""The scene bundle: its files, its manifest, and reading / writing / updating it.

This module is the one place that names a bundle's files (:data:`BUNDLE_FILES`: name ->
meaning); the pipeline, :class:`~topofield.scene.Scene` and the service call its functions and
constants. On disk: ``<store>/<scene_id>/<name>`` for each of :data:`BUNDLE_FILES`, written
atomically by :class:`~topofield.store.bundle.SceneStore`. A map update replaces
``topomap.json`` (and ``changes.json``) alone (a new revision; the other files are copied).

A scene of several storeys (issue 27) adds ``floors.json`` (its
:class:`~topofield.floors.FloorLayout`) and ``occupancy.floor<k>.{png,json}`` for every
storey k (:func:`floor_occupancy_files`); ``occupancy.{png,json}`` holds the lowest storey's
grid as before, so readers that know no floors read a bundle of a building as one storey.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from topofield.errors import BundleError
from topofield.store.bundle import MANIFEST_FILE, FileSource, SceneBundle, SceneStore

if TYPE_CHECKING:
    from topofield.field.model import TopoFieldModel
    from topofield.floors import FloorLayout
    from topofield.query.index import QueryIndex
    from topofield.query.vocab import Vocabulary
    from topofield.scan.occupancy import OccupancyGrid
    from topofield.scan.regions import RegionLayout
    from topofield.topomap.schema import TopoMap

__all__ = [
    "BUNDLE_FILES",
    "CHANGES_FILE",
    "FIELD_FILE",
    "FLOORS_FILE",
    "MAX_CHANGE_RECORDS",
    "INDEX_FILE",
    "MANIFEST_FILE",
    "MEMORY_FILES",
    "OCCUPANCY_JSON_FILE",
    "OCCUPANCY_PNG_FILE",
    "REGIONS_FILE",
    "TOPOMAP_FILE",
    "VOCAB_FILE",
    "BuildRecord",
    "ScanRecord",
    "SceneManifest",
    "SceneParts",
    "floor_occupancy_files",
    "map_identity",
    "memory_estimate_bytes",
    "read_changes",
    "read_manifest",
    "read_floors",
    "read_regions",
    "read_scene_parts",
    "write_regions",
    "write_scene",
    "write_topomap",
]

FIELD_FILE = "field.safetensors"
INDEX_FILE = "index.safetensors"
VOCAB_FILE = "vocab.safetensors"
TOPOMAP_FILE = "topomap.json"
OCCUPANCY_PNG_FILE = "occupancy.png"
OCCUPANCY_JSON_FILE = "occupancy.json"
CHANGES_FILE = "changes.json"
REGIONS_FILE = "regions.json"
FLOORS_FILE = "floors.json"
MAX_CHANGE_RECORDS = 64
"""Change records a bundle keeps (older ones are dropped: "too old, fetch the whole map")."""

BUNDLE_FILES: dict[str, str] = {
    MANIFEST_FILE: "SceneManifest (below) + the store's own keys (schema_version, scene_id, "
    "created, updated, revision, files: name -> size + sha256)",
    FIELD_FILE: "the trained field (weights; its FieldConfig and head dims in the metadata)",
    INDEX_FILE: "the query index (points, region per point, features; see query/index.py)",
    VOCAB_FILE: "region / object names embedded in every head's space",
    TOPOMAP_FILE: "the topometric map (schema in openapi/topomap.schema.json)",
    OCCUPANCY_PNG_FILE: "the occupancy grid at robot height (255 free, 0 occupied, 128 unknown)",
    OCCUPANCY_JSON_FILE: "its origin, resolution and size",
    CHANGES_FILE: "the latest map change records (bounded history; see write_topomap)",
    REGIONS_FILE: "the region layout the scene was built with (the scan's, a proposed one, or "
    "one edited since: see write_regions), in the scan's regions.json form",
    FLOORS_FILE: "a scene of several storeys: its floor layout (storeys bottom up, stairs; "
    "FloorLayout.to_dict)",
    "occupancy.floor<k>.png": "a scene of several storeys: the occupancy grid of storey k "
    "(k = 0, 1, ...; floor_occupancy_files)",
    "occupancy.floor<k>.json": "its origin, resolution and size",
}
"""Every file a bundle may hold -> what it holds (only the first four are always there;
``<k>``: a storey's index)."""


def floor_occupancy_files(floor: int) -> tuple[str, str]:
    """The (image, metadata) file names of storey ``floor``'s occupancy grid in a bundle of
    several storeys (``occupancy.floor<k>.png``, ``.json``; every storey, 0 included)."""
    if floor < 0:
        raise ValueError(f"a storey index is >= 0, got {floor}")
    return (f"occupancy.floor{floor}.png", f"occupancy.floor{floor}.json")


MEMORY_FILES: tuple[str, ...] = (FIELD_FILE, INDEX_FILE)
"""The files whose sizes estimate a scene's memory once loaded."""

_STORE_KEYS = frozenset({"schema_version", "scene_id", "created", "updated", "revision", "files"})
"""Manifest keys that :meth:`SceneStore.write` sets itself."""


class _Record(BaseModel):
    # extra="allow": a manifest written by a newer version keeps what this one does not know
    model_config = ConfigDict(extra="allow")


class ScanRecord(_Record):
    """Where a scene's scan came from and how it was split."""

    name: str
    """The scan's name (usually its directory name)."""
    source: str | None = None
    """Absolute path of the scan when it was built (``topofield eval`` reads it again)."""
    format: str
    """The reader that opened it (``native``, ``replica``, ``scannet``, ``matterport3d``)."""
    frames: int = Field(ge=0)
    """Frames in the scan."""
    train_frames: list[int]
    """Frames the targets and the map were built from."""
    test_frames: list[int]
    """Held-out frames (evaluation)."""
    bounds: tuple[list[float], list[float]]
    """(min, max) corners of the target points, metres, world frame."""


class BuildRecord(_Record):
    """The config of every stage, as each config class writes itself (``config_to_dict``):
    :meth:`topofield.config.build.BuildConfig.to_record` writes it, ``from_record`` reads it."""

    build: dict[str, Any] = Field(default_factory=dict)
    """Build-level options (validator without its key, occupancy resolution, evaluate, device,
    layout; ``preset`` and ``max_seconds`` repeat the manifest's ``preset`` and the budget in
    ``train``, and are not read back)."""
    targets: dict[str, Any] = Field(default_factory=dict)
    """:class:`~topofield.targets.config.TargetConfig`."""
    field: dict[str, Any] = Field(default_factory=dict)
    """:class:`~topofield.field.model.FieldConfig`."""
    train: dict[str, Any] = Field(default_factory=dict)
    """:class:`~topofield.field.train.TrainConfig`."""
    index: dict[str, Any] = Field(default_factory=dict)
    """:class:`~topofield.query.index.IndexConfig`."""
    query: dict[str, Any] = Field(default_factory=dict)
    """:class:`~topofield.query.engine.QueryConfig`."""
    map: dict[str, Any] = Field(default_factory=dict)
    """:class:`~topofield.topomap.config.MapConfig`."""


class SceneManifest(_Record):
    """What a scene bundle says about itself (``manifest.json``)."""

    mode: str
    """``topofield`` or ``clipfield`` (the baseline)."""
    preset: str
    """Field + training preset (``cpu``, ``paper``): the one owner of the name."""
    encoders: dict[str, dict[str, Any]]
    """Role (text, image, region_text, detector) -> name, dim, ..."""
    heads: dict[str, int]
    """Head name -> output dimension."""
    config: BuildRecord
    scan: ScanRecord
    region_labels: list[str]
    object_labels: list[str]
    metrics: dict[str, Any] = Field(default_factory=dict)
    """Training, target, index and map figures; ``evaluation`` when the scan had ground truth."""
    build_seconds: float | None = None
    """Wall time of the build without the evaluation, seconds."""
    timings: dict[str, float] = Field(default_factory=dict)
    """Seconds per stage."""
    map_revision: int | None = None
    """The map's own revision after the latest update (None: never updated)."""

    # set by the store on every write
    schema_version: int | None = None
    scene_id: str | None = None
    created: str | None = None
    updated: str | None = None
    revision: int = 0
    files: dict[str, dict[str, Any]] = Field(default_factory=dict)

    def content(self) -> dict[str, Any]:
        """The JSON the build writes (without the keys the store sets)."""
        out: dict[str, Any] = self.model_dump(mode="json", exclude=set(_STORE_KEYS))
        return out


def memory_estimate_bytes(manifest: dict[str, Any]) -> int:
    """A scene's memory before loading it, bytes: the sizes of its :data:`MEMORY_FILES` as
    the store's manifest (``files``) lists them; raises ``KeyError`` / ``TypeError`` /
    ``ValueError`` when the manifest lacks them."""
    files = manifest["files"]
    return sum(int(files[n]["size"]) for n in MEMORY_FILES)


def map_identity(bundle: SceneBundle) -> tuple[str | None, tuple[int, int] | None]:
    """What identifies the map file of a bundle on disk: the sha256 of its ``topomap.json``
    as the manifest records it (None: no map) and the manifest file's (inode, mtime in ns)
    (None: it cannot be read), which differ for a scene deleted and built again within the
    same second."""
    files = bundle.manifest.get("files", {})
    entry = files.get(TOPOMAP_FILE, {}) if isinstance(files, dict) else {}
    digest = entry.get("sha256") if isinstance(entry, dict) else None
    try:
        st = (bundle.path / MANIFEST_FILE).stat()
        stat: tuple[int, int] | None = (st.st_ino, st.st_mtime_ns)
    except OSError:
        stat = None
    return digest, stat


def read_manifest(bundle: SceneBundle) -> SceneManifest:
    """The bundle's manifest, checked; raises :class:`BundleError` naming what is wrong."""
    try:
        return SceneManifest.model_validate(bundle.manifest)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise BundleError(
            f"scene {bundle.scene_id}: {MANIFEST_FILE} is not a scene manifest "
            f"({where}: {first['msg']}; {exc.error_count()} problem(s))"
        ) from exc


@dataclass
class SceneParts:
    """What a scene bundle holds, in memory."""

    model: TopoFieldModel
    index: QueryIndex
    vocab: Vocabulary
    topomap: TopoMap | None
    occupancy: OccupancyGrid | None
    regions: RegionLayout | None = None
    """The region layout the field was trained with (None: none, e.g. the baseline)."""
    floors: FloorLayout | None = None
    """The storeys and stairs (None: one storey, or a bundle written before floors)."""
    occupancies: list[OccupancyGrid] | None = None
    """One occupancy grid per storey of ``floors``, bottom up (None: one storey; then
    ``occupancy`` is the scene's grid). With floors, ``occupancy`` is ``occupancies[0]``."""


def write_scene(
    store: SceneStore, scene_id: str, parts: SceneParts, manifest: SceneManifest
) -> SceneBundle:
    """Write a whole bundle (a new revision, atomically)."""

    def write_field(path: Path) -> None:
        parts.model.save(path)

    files: dict[str, FileSource] = {
        FIELD_FILE: write_field,
        INDEX_FILE: parts.index.to_bytes(),
        VOCAB_FILE: parts.vocab.to_bytes(),
    }
    if parts.topomap is not None:
        files[TOPOMAP_FILE] = parts.topomap.to_json().encode()
    if parts.occupancy is not None:
        files[OCCUPANCY_PNG_FILE] = parts.occupancy.to_png_bytes()
        files[OCCUPANCY_JSON_FILE] = json.dumps(parts.occupancy.meta(), indent=1).encode()
    if parts.regions is not None:
        files[REGIONS_FILE] = _layout_bytes(parts.regions)
    if parts.floors is not None and len(parts.floors.floors) > 1:
        grids = parts.occupancies or []
        if len(grids) != len(parts.floors.floors):
            raise ValueError(
                f"a scene of {len(parts.floors.floors)} storeys needs as many occupancy grids, "
                f"got {len(grids)}"
            )
        files[FLOORS_FILE] = json.dumps(parts.floors.to_dict(), indent=1).encode()
        for k, grid in enumerate(grids):
            png, meta = floor_occupancy_files(k)
            files[png] = grid.to_png_bytes()
            files[meta] = json.dumps(grid.meta(), indent=1).encode()
        if OCCUPANCY_PNG_FILE not in files:
            files[OCCUPANCY_PNG_FILE] = grids[0].to_png_bytes()
            files[OCCUPANCY_JSON_FILE] = json.dumps(grids[0].meta(), indent=1).encode()
    return store.write(scene_id, files, manifest.content())


def _layout_bytes(layout: RegionLayout) -> bytes:
    return json.dumps(layout.to_dict(), indent=1).encode()


def read_regions(bundle: SceneBundle) -> RegionLayout | None:
    """The bundle's region layout (None: it keeps none; bundles written before layouts were
    stored, or built without one). Raises :class:`BundleError` when the file is malformed."""
    from topofield.errors import ScanFormatError
    from topofield.scan.regions import RegionLayout

    if not bundle.has(REGIONS_FILE):
        return None
    try:
        return RegionLayout.from_dict(bundle.read_json(REGIONS_FILE), REGIONS_FILE)
    except ScanFormatError as exc:
        raise BundleError(f"scene {bundle.scene_id}: {exc}") from exc


def write_regions(store: SceneStore, scene_id: str, layout: RegionLayout) -> SceneBundle:
    """A new revision of the bundle with ``layout`` as its ``regions.json`` (the rest copied,
    atomically). The field and the map still are those of the layout they were built with
    until a rebuild; the manifest's ``regions_pending`` says so (a rebuild drops it)."""
    return store.update_files(
        scene_id, {REGIONS_FILE: _layout_bytes(layout)}, {"regions_pending": True}
    )


def read_scene_parts(
    bundle: SceneBundle, manifest: SceneManifest, device: str = "cpu"
) -> SceneParts:
    """Load the field, the index (in the dtype its config asks for), the vocabulary, and the
    map and occupancy grid when the bundle has them."""
    from topofield.field.model import TopoFieldModel
    from topofield.query.index import QueryIndex
    from topofield.query.vocab import Vocabulary
    from topofield.scan.occupancy import OccupancyGrid
    from topofield.topomap.schema import TopoMap

    model = TopoFieldModel.load(bundle.file(FIELD_FILE), device=device)
    dtype = str(manifest.config.index.get("dtype", "auto"))
    index = QueryIndex.load(bundle.file(INDEX_FILE), dtype, device)
    vocab = Vocabulary.from_bytes(bundle.read_bytes(VOCAB_FILE))
    topomap = (
        TopoMap.from_json(bundle.read_bytes(TOPOMAP_FILE)) if bundle.has(TOPOMAP_FILE) else None
    )
    occupancy = None
    if bundle.has(OCCUPANCY_PNG_FILE):
        meta: dict[str, Any] = bundle.read_json(OCCUPANCY_JSON_FILE)
        occupancy = OccupancyGrid.from_png_bytes(bundle.read_bytes(OCCUPANCY_PNG_FILE), meta)
    floors, occupancies = read_floors(bundle)
    return SceneParts(
        model, index, vocab, topomap, occupancy, floors=floors, occupancies=occupancies
    )


def read_floors(bundle: SceneBundle) -> tuple[FloorLayout | None, list[OccupancyGrid] | None]:
    """The bundle's floor layout and one occupancy grid per storey, bottom up; (None, None)
    for a bundle of one storey (or written before floors). Raises :class:`BundleError` when
    ``floors.json`` is malformed or a storey's grid is missing."""
    from topofield.floors import FloorLayout
    from topofield.scan.occupancy import OccupancyGrid

    if not bundle.has(FLOORS_FILE):
        return None, None
    try:
        layout = FloorLayout.from_dict(bundle.read_json(FLOORS_FILE))
    except ValueError as exc:
        raise BundleError(f"scene {bundle.scene_id}: {FLOORS_FILE}: {exc}") from exc
    grids = []
    for k in range(len(layout.floors)):
        png, meta = floor_occupancy_files(k)
        if not (bundle.has(png) and bundle.has(meta)):
            raise BundleError(
                f"scene {bundle.scene_id}: {FLOORS_FILE} lists {len(layout.floors)} storeys "
                f"but {png} or {meta} is missing"
            )
        grids.append(OccupancyGrid.from_png_bytes(bundle.read_bytes(png), bundle.read_json(meta)))
    return layout, grids


def write_topomap(
    store: SceneStore,
    scene_id: str,
    topomap: TopoMap,
    previous: TopoMap | None = None,
) -> SceneBundle:
    """A new revision of the bundle with ``topomap`` in place of its map (the rest copied).

    The change record from the current revision's map (``previous``, else the one on disk) to
    ``topomap`` is appended to ``changes.json`` (the latest :data:`MAX_CHANGE_RECORDS`), in
    the same atomic write; records are keyed by bundle revision (``from_revision`` ->
    ``to_revision``)."""
    from topofield.topomap.changes import diff_maps
    from topofield.topomap.schema import TopoMap

    old = store.open(scene_id)
    old_rev = int(old.manifest.get("revision", 0))
    if previous is not None:
        old_doc = previous.to_dict()
    elif old.has(TOPOMAP_FILE):
        old_doc = TopoMap.from_json(old.read_bytes(TOPOMAP_FILE)).to_dict()
    else:
        old_doc = {"vertices": [], "edges": [], "meta": {}}
    history = read_changes(old)
    record = diff_maps(old_doc, topomap.to_dict(), old_rev, old_rev + 1)
    history = [*history, record.to_dict()][-MAX_CHANGE_RECORDS:]
    return store.update_files(
        scene_id,
        {
            TOPOMAP_FILE: topomap.to_json().encode(),
            CHANGES_FILE: json.dumps({"records": history}, separators=(",", ":")).encode(),
        },
        {"map_revision": topomap.meta.revision},
    )


def read_changes(bundle: SceneBundle) -> list[dict[str, Any]]:
    """The bundle's change records, oldest first, as far back as they follow each other up to
    the bundle's revision (a record from an interleaved write is not trusted: the history then
    starts after it). Empty when the bundle keeps none (a fresh build)."""
    if not bundle.has(CHANGES_FILE):
        return []
    try:
        records = list(bundle.read_json(CHANGES_FILE)["records"])
    except (KeyError, TypeError, ValueError, BundleError):
        return []
    out: list[dict[str, Any]] = []
    want = int(bundle.manifest.get("revision", 0))
    for r in reversed(records):
        if not isinstance(r, dict) or r.get("to_revision") != want:
            break
        out.append(r)
        want = int(r.get("from_revision", -1))
    return out[::-1]
