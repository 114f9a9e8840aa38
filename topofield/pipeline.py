"""scan -> targets -> field -> query index -> topometric map -> scene bundle.

``build_scene`` runs the method's stages for one scan — targets, train, index, map, evaluate,
write — each a function with a typed result, run by one helper (:class:`StageRunner`) that
reports progress and measures time. ``topofield build`` and the service's build jobs call it.
Updating a built scene with new frames is :func:`topofield.update.update_scene`.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from topofield.config.build import BuildConfig
from topofield.field.model import FieldConfig, TopoFieldModel
from topofield.field.train import TrainConfig, TrainProgress, TrainResult
from topofield.floors import FloorLayout
from topofield.perception.pool import DEFAULT_POOL, EncoderPool
from topofield.query import QueryIndex, SceneQuery, Vocabulary, embed_fn
from topofield.query.inference import region_scores
from topofield.scan.occupancy import OccupancyGrid
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan
from topofield.store import (
    ScanRecord,
    SceneBundle,
    SceneManifest,
    SceneParts,
    SceneStore,
    validate_scene_id,
    write_scene,
)
from topofield.targets.build import Encoders
from topofield.targets.types import LOPTargets
from topofield.topomap.schema import TopoMap
from topofield.topomap.validators import build_validator

__all__ = [
    "BuildCancelled",
    "BuildConfig",  # defined in topofield.config.build; re-exported as build_scene's config
    "BuildResult",
    "Progress",
    "StageRunner",
    "build_scene",
    "check_before_build",
    "occupancy_from_scan",
]

log = logging.getLogger(__name__)

T = TypeVar("T")

Progress = Callable[[str, float], bool | None]
"""``progress(stage, fraction of the whole job)``; returning False cancels it."""


class BuildCancelled(Exception):
    """Raised inside a pipeline when the progress callback asks to stop."""


# --- stage results --------------------------------------------------------------------------


@dataclass
class TargetsResult:
    """The targets stage: the encoders used and the targets of the training frames."""

    encoders: Encoders
    targets: LOPTargets
    train_frames: list[int]
    test_frames: list[int]


@dataclass
class TrainedField:
    """The train stage: the field (in eval mode) and how training went."""

    model: TopoFieldModel
    field_config: FieldConfig
    train_config: TrainConfig
    result: TrainResult


@dataclass
class IndexedField:
    """The index stage: the vocabulary, the query index and a query engine over them."""

    vocab: Vocabulary
    index: QueryIndex
    query: SceneQuery


@dataclass
class MapResult:
    """The map stage: occupancy at robot height and the validated topometric map."""

    occupancy: OccupancyGrid
    """The scene's grid; with several storeys, the lowest storey's (``occupancies[0]``)."""
    topomap: TopoMap
    floors: FloorLayout | None = None
    """The storeys and stairs found (None: one storey)."""
    occupancies: list[OccupancyGrid] | None = None
    """One grid per storey of ``floors``, bottom up (None: one storey)."""


@dataclass
class BuildResult:
    bundle: SceneBundle
    metrics: dict[str, Any]
    timings: dict[str, float]


# --- the runner -----------------------------------------------------------------------------


class StageRunner:
    """Runs named stages in order, each over its share of the job's progress, and times them.

    ``run(name, share, fn)`` calls ``fn(report)`` where ``report(fraction)`` reports progress
    within the stage; the callback's False cancels with :class:`BuildCancelled`.
    """

    def __init__(self, job: str, progress: Progress | None = None, start: float = 0.0) -> None:
        self.job = job
        self.progress = progress
        self.done = start
        self.timings: dict[str, float] = {}
        self._t0 = time.perf_counter()

    def report(self, stage: str, fraction: float) -> None:
        if self.progress is not None and self.progress(stage, fraction) is False:
            raise BuildCancelled(f"{self.job} cancelled during {stage}")

    def run(self, name: str, share: float, fn: Callable[[Callable[[float], None]], T]) -> T:
        start = self.done
        self.report(name, start)
        t0 = time.perf_counter()
        out = fn(lambda f: self.report(name, start + share * min(1.0, max(0.0, f))))
        self.timings[name] = time.perf_counter() - t0
        self.done = start + share
        return out

    @property
    def total_seconds(self) -> float:
        return time.perf_counter() - self._t0


# --- the stages -----------------------------------------------------------------------------

CHECK_FRAMES = 30
"""Frames :func:`check_before_build` reads (spread over the scan)."""
MIN_VALID_DEPTH = 0.2
"""Below this mean share of pixels with valid depth a scan is not built (the threshold of
``topofield scan check``'s depth problem)."""


def check_before_build(scan: Scan, consistency: bool = True) -> None:
    """The checks of ``topofield scan check`` (:func:`~topofield.scan.check.check_scan`) that
    make a build impossible, run before any stage: too little valid depth (all-zero frames,
    wrong units) or a pose that is not rigid. Raises :class:`~topofield.errors.InputError`
    with the check's own messages; the check's other findings (pose convention, layout
    coverage, revisits that disagree: drifting poses, unless ``consistency`` is False) are
    logged as warnings, since a build can still run with them."""
    from topofield.errors import InputError
    from topofield.scan.camera import is_rigid
    from topofield.scan.check import check_scan

    if len(scan) == 0:
        raise InputError(f"scan {scan.name} has no frames")
    report = check_scan(scan, max_frames=CHECK_FRAMES, consistency=consistency)
    rigid = all(is_rigid(p) for p in scan.poses)
    if report.depth_valid_share < MIN_VALID_DEPTH or not rigid:
        raise InputError(
            f"scan {scan.name} cannot be built: {'; '.join(report.problems)} "
            "(`topofield scan check` reports the same)"
        )
    for problem in report.problems + report.warnings:
        log.warning("scan %s: %s", scan.name, problem)


def occupancy_from_scan(
    scan: Scan,
    frames: list[int],
    resolution: float = 0.05,
    stride: int = 2,
    path_radius: float = 0.3,
    track_radius: float = 0.15,
) -> OccupancyGrid:
    """Occupancy at robot height from the back-projected depth of ``frames``.

    Cells within ``track_radius`` metres of the camera's floor track are free, occupied or not
    (:func:`topofield.topomap.traversed.clear_track`: a wall doubled by residual pose drift
    does not close a doorway the camera walked through); 0 = off.

    Unknown cells within ``path_radius`` metres of the camera's path (the frames' positions in
    order) count as free (:meth:`OccupancyGrid.traversed`): a doorway the camera walked
    through while seeing its floor in few frames stays passable; 0 = off.

    ``stride`` 2 (every other pixel in each direction): sparser sampling leaves thin walls
    with gaps that the grid's hole closing turns into free space, and entrances then appear
    where there are none (measured: entrance recall 0.25 at stride 4, 1.0 at stride 2 on a
    128x96 scan).
    """
    pts = []
    for frame in scan.frames(frames):
        p, valid, _ = frame.points(stride, *scan.depth_range)
        pts.append(p[valid])
    # issue 27 item 4: the frames' points as they are, not one concatenated copy of them
    grid = OccupancyGrid.from_points(pts, resolution=resolution)
    if track_radius > 0 and len(frames) > 1:
        from topofield.topomap.traversed import clear_track

        grid, _opened = clear_track(grid, scan.poses[sorted(frames), :2, 3], track_radius)
    if path_radius > 0 and len(frames) > 1:
        grid = grid.traversed(scan.poses[sorted(frames), :2, 3], path_radius)
    return grid


def storey_occupancies(
    scan: Scan,
    frames: list[int],
    floors: FloorLayout,
    resolution: float = 0.05,
    stride: int = 2,
    path_radius: float = 0.3,
    track_radius: float = 0.15,
) -> list[OccupancyGrid]:
    """One occupancy grid per storey, bottom up (:func:`occupancy_from_scan` per storey): the
    points in the storey's height band of the frames whose camera stands on it or on stairs
    that reach it, its floor at the storey's floor height; the camera track and path that
    clear cells are those of the storey's own frames."""
    from topofield.topomap.floors_map import storey_frames

    own = storey_frames(scan, floors, frames)
    cams = scan.poses[:, :2, 3]
    grids = []
    for f in floors.floors:
        k = f.index
        mine = set(own[k])
        for s in floors.stairs:  # the flight's frames see the stairwell from both ends
            if k in s.floors:
                lo, hi = np.asarray(s.xy_min), np.asarray(s.xy_max)
                mine.update(i for i in frames if np.all((cams[i] >= lo) & (cams[i] <= hi)))
        pts = []
        for frame in scan.frames(sorted(mine)):
            p, valid, _ = frame.points(stride, *scan.depth_range)
            p = p[valid]
            pts.append(
                p[(p[:, 2] >= f.z_min) & (p[:, 2] < f.z_max)] if len(floors.floors) > 1 else p
            )
        grid = OccupancyGrid.from_points(pts, resolution=resolution, floor_z=f.floor_z)
        track = own[k]
        if track_radius > 0 and len(track) > 1:
            from topofield.topomap.traversed import clear_track

            grid, _opened = clear_track(grid, scan.poses[sorted(track), :2, 3], track_radius)
        if path_radius > 0 and len(track) > 1:
            grid = grid.traversed(scan.poses[sorted(track), :2, 3], path_radius)
        grids.append(grid)
    return grids


def refine_stage(scan: Scan, progress: Callable[[float], None]) -> tuple[Scan, Any]:
    """The scan with refined poses (:func:`topofield.poses.refine_poses`) and its report."""
    from topofield.poses import refine_poses, with_poses

    poses, report = refine_poses(scan, progress=progress)
    log.info("scan %s: %s", scan.name, report.to_text())
    return with_poses(scan, poses), report


def layout_stage(
    scan: Scan, config: BuildConfig, pool: EncoderPool, _: Callable[[float], None]
) -> Any:
    """Propose the scan's regions (:func:`topofield.rooms.propose_regions`): rooms from the
    depth, named from the views (when the image encoder embeds text) and the objects the
    build's detector finds."""
    from topofield.rooms import propose_regions

    enc = pool.encoders(config.targets, config.device)
    prepare_detector(enc.detector, scan)
    image = enc.image if getattr(enc.image, "supports_text", False) else None
    llm = None
    if config.validator.kind == "llm":  # the build's LLM adapter names the rooms too
        llm = build_validator(config.validator, enc.text)
    try:
        return propose_regions(
            scan, config.layout, text=enc.text, image=image, detector=enc.detector, llm=llm
        )
    finally:
        close = getattr(llm, "close", None)
        if callable(close):
            close()


def prepare_detector(detector: object, scan: Scan, frames: list[int] | None = None) -> None:
    """Let a detector that learns the scene's structure first (``geometric``) see the scan."""
    prepare = getattr(detector, "prepare", None)
    if callable(prepare):
        prepare(scan, frames)


def build_targets_stage(
    scan: Scan, config: BuildConfig, pool: EncoderPool, report: Callable[[float], None]
) -> TargetsResult:
    from topofield.targets.build import build_targets

    enc = pool.encoders(config.targets, config.device)
    train_frames, test_frames = scan.split(config.targets.frame_step, config.targets.holdout_every)
    prepare_detector(enc.detector, scan, train_frames)
    targets = build_targets(scan, config.targets, enc, train_frames, progress=report)
    return TargetsResult(enc, targets, train_frames, test_frames)


def train_stage(
    targets: LOPTargets, config: BuildConfig, report: Callable[[float], None]
) -> TrainedField:
    from topofield.field.train import Trainer

    fc, tc = config.field, config.train
    lo, hi = targets.xyz.min(axis=0), targets.xyz.max(axis=0)
    model = TopoFieldModel(fc, targets.head_dims(), (lo, hi), device=config.device, seed=tc.seed)
    trainer = Trainer(model, targets, tc, config.device)

    def on_step(p: TrainProgress) -> bool:
        frac = p.step / max(1, p.total_steps)
        if tc.max_seconds:
            frac = max(frac, min(1.0, p.elapsed_s / tc.max_seconds))
        report(frac)
        return True

    result = trainer.fit(progress_callback=on_step)
    model.eval()
    return TrainedField(model, fc, tc, result)


def index_stage(
    trained: TrainedField, t: TargetsResult, config: BuildConfig, _: Callable[[float], None]
) -> IndexedField:
    model, enc, targets = trained.model, t.encoders, t.targets
    embed = embed_fn(model)
    vocab = Vocabulary.build(
        targets.region_labels,
        targets.object_labels,
        enc.text,
        enc.region_text if "region" in targets.heads else None,
        enc.image if getattr(enc.image, "supports_text", False) else None,  # type: ignore[arg-type]
        model.head_names,
        prompt=config.targets.prompt,
    )
    index = QueryIndex.build(
        embed,
        targets.xyz,
        config.index,
        region_fn=lambda feats: region_scores(feats, vocab, config.query.inference).index,
        device=config.device,
        model=model,
    )
    query = SceneQuery(embed, index, vocab, enc.text, enc.image, config.query, model=model)
    return IndexedField(vocab, index, query)


def map_stage(
    scan: Scan,
    t: TargetsResult,
    indexed: IndexedField,
    config: BuildConfig,
    _: Any,
    tracked: Any = None,
) -> MapResult:
    """The occupancy grid and the topometric map; ``tracked``: the objects already tracked
    over the frames (:func:`~topofield.topomap.mapping.build_topomap`'s ``tracked``)."""
    from topofield.topomap.mapping import build_topomap

    enc, frames = t.encoders, t.train_frames
    validator = build_validator(config.validator, enc.text)
    floors = _storeys(scan) if config.map.storeys else None
    if floors is not None:
        from topofield.topomap.floors_map import build_floor_topomap

        grids = storey_occupancies(scan, frames, floors, config.occupancy_resolution)
        topomap = build_floor_topomap(
            scan, indexed.query, floors, grids, enc.text, validator, config.map, enc.detector,
            frames,
        )  # fmt: skip
        return MapResult(grids[0], topomap, floors, grids)
    occupancy = occupancy_from_scan(scan, frames, config.occupancy_resolution)
    topomap = build_topomap(
        scan,
        indexed.query,
        occupancy,
        enc.text,
        validator,
        config.map,
        enc.detector,
        frames,
        tracked=tracked,
    )
    return MapResult(occupancy, topomap)


def _storeys(scan: Scan) -> FloorLayout | None:
    """The scan's storeys and stairs when it has more than one storey, else None."""
    from topofield.floors import find_floors

    if len(scan) < 2:
        return None
    floors = find_floors(scan)
    if len(floors.floors) < 2:
        return None
    log.info(
        "scan %s: %d storeys, %d stairs: mapped storey by storey",
        scan.name,
        len(floors.floors),
        len(floors.stairs),
    )
    return floors


def evaluate_stage(
    scan: Scan,
    t: TargetsResult,
    indexed: IndexedField,
    mapped: MapResult,
    _: Any,
    proposed: RegionLayout | None = None,
) -> dict[str, Any]:
    """:func:`~topofield.evaluation.report.evaluate_scene` of the built parts; ``proposed``:
    the layout proposed from the depth when ``scan`` carries a drawn one to measure it by."""
    from topofield.evaluation.report import evaluate_scene
    from topofield.query.free_space import RegionLocator
    from topofield.topomap.planning import Planner

    # the rooms the map was built from: the proposal when there was one, else the scan's
    built_from = proposed if proposed is not None else scan.regions
    planner = Planner(
        mapped.topomap, mapped.occupancy, indexed.query, t.encoders.text, layout=built_from
    )
    locator = None
    if mapped.floors is not None:  # each storey answered from its rooms and grid
        locator = RegionLocator(
            indexed.query,
            built_from,
            mapped.occupancy,
            floors=mapped.floors,
            occupancies=mapped.occupancies,
        )
    return evaluate_scene(
        indexed.query,
        scan,
        t.train_frames,
        t.test_frames,
        mapped.topomap,
        planner,
        proposed=proposed,
        locator=locator,
    )


def _describe(encoders: Encoders, chosen: dict[str, Any]) -> dict[str, dict[str, object]]:
    out = encoders.describe()
    out["detector"] = {**out["detector"], **chosen}
    return out


def build_scene(
    scan: Scan,
    scene_id: str,
    store: SceneStore,
    config: BuildConfig | None = None,
    *,
    progress: Progress | None = None,
    pool: EncoderPool | None = None,
) -> BuildResult:
    """Build a scene from a scan and write its bundle (replacing an older one atomically)."""
    validate_scene_id(scene_id)
    config = config or BuildConfig()
    pool = pool or DEFAULT_POOL
    check_before_build(scan, consistency=not config.refine_poses)
    stages = StageRunner(f"build of {scene_id}", progress)
    refined = None
    if config.refine_poses:
        scan, refined = stages.run("poses", 0.05, lambda r: refine_stage(scan, r))
    from topofield.perception.choice import choose_detector

    # "auto" -> the best detector this scan allows; the manifest records the choice. The
    # build reports its own progress: no progress bar of the trainer's
    chosen = choose_detector(scan, config.targets.detector, config.targets.detector_options)
    config = dataclasses.replace(
        config,
        targets=dataclasses.replace(
            config.targets, detector=chosen.name, detector_options=chosen.options
        ),
        train=dataclasses.replace(config.train, progress=False),
    )

    truth_scan = scan  # the scan as given: its layout (if any) is ground truth for evaluation
    proposal = None
    if config.mode == "topofield" and config.layout.proposes(scan):
        proposal = stages.run("layout", 0.02, lambda r: layout_stage(scan, config, pool, r))
        scan = dataclasses.replace(scan, regions=proposal.layout)
    elif config.mode == "topofield" and scan.regions is None:
        from topofield.errors import InputError

        raise InputError(
            f"scan {scan.name} has no region layout and the build was told to use the scan's "
            "(regions source 'scan'): pass a regions.json or use regions 'auto'"
        )

    t = stages.run("targets", 0.25, lambda r: build_targets_stage(scan, config, pool, r))
    trained = stages.run("train", 0.55, lambda r: train_stage(t.targets, config, r))
    indexed = stages.run("index", 0.05, lambda r: index_stage(trained, t, config, r))
    mapped = stages.run("map", 0.08, lambda r: map_stage(scan, t, indexed, config, r))

    train = trained.result
    metrics: dict[str, Any] = {
        "train": {
            "steps": train.steps,
            "samples": train.samples,
            "seconds": round(train.seconds, 2),
            "samples_per_second": round(train.samples_per_second, 1),
            "final_loss": train.final_loss,
            "stop_reason": train.stop_reason,
        },
        "targets": {
            "points": len(t.targets),
            "megabytes": round(t.targets.nbytes() / 1e6, 2),
            # issue 27 item 4: what the targets' budget kept, per region (targets/budget.py)
            **(
                {"kept": t.targets.kept.to_dict(scan.regions.names() if scan.regions else None)}
                if t.targets.kept is not None
                else {}
            ),
        },
        "index": {"points": len(indexed.index), "megabytes": round(indexed.index.nbytes / 1e6, 2)},
        "topomap": mapped.topomap.counts(),
        "detector": chosen.record(),
    }
    if mapped.floors is not None:
        metrics["floors"] = {
            "storeys": len(mapped.floors.floors),
            "stairs": len(mapped.floors.stairs),
            "floor_z": [round(f.floor_z, 3) for f in mapped.floors.floors],
        }
    if refined is not None:
        metrics["poses"] = refined.to_dict()
    if proposal is not None:
        metrics["layout"] = {
            "source": "auto",
            "rooms": len(proposal.layout),
            "names": [
                {"id": r.id, "label": n.label, "method": n.method, "confidence": n.confidence}
                for r, n in zip(proposal.layout, proposal.names, strict=True)
            ],
        }
    if config.evaluate:
        # against the scan's own layout when it had one (a proposal is measured, not itself)
        eval_scan = truth_scan if truth_scan.regions is not None else scan
        measured = proposal.layout if proposal is not None and eval_scan is truth_scan else None
        metrics["evaluation"] = stages.run(
            "evaluate",
            0.05,
            lambda r: evaluate_stage(eval_scan, t, indexed, mapped, r, proposed=measured),
        )
    build_seconds = stages.total_seconds - stages.timings.get("evaluate", 0.0)

    lo, hi = t.targets.xyz.min(axis=0), t.targets.xyz.max(axis=0)
    manifest = SceneManifest(
        mode=config.mode,
        preset=config.preset,
        encoders=_describe(t.encoders, chosen.record()),
        heads=trained.model.head_dims,
        config=config.to_record(),
        scan=ScanRecord(
            name=scan.name,
            source=str(Path(scan.source).resolve()) if scan.source else None,
            format=scan.format,
            frames=len(scan),
            train_frames=t.train_frames,
            test_frames=t.test_frames,
            bounds=(lo.tolist(), hi.tolist()),
        ),
        region_labels=t.targets.region_labels,
        object_labels=t.targets.object_labels,
        metrics=metrics,
        build_seconds=round(build_seconds, 2),
    )
    parts = SceneParts(
        trained.model,
        indexed.index,
        indexed.vocab,
        mapped.topomap,
        mapped.occupancy,
        regions=scan.regions,  # the layout trained with: the scan's, proposed or edited
        floors=mapped.floors,
        occupancies=mapped.occupancies,
    )

    def write(_: Callable[[float], None]) -> SceneBundle:
        manifest.timings = {k: round(v, 2) for k, v in stages.timings.items()}
        manifest.timings["total"] = round(stages.total_seconds, 2)
        return write_scene(store, scene_id, parts, manifest)

    bundle = stages.run("write", 0.02, write)
    stages.report("done", 1.0)
    timings = {**stages.timings, "total": stages.total_seconds}
    log.info("built scene %s in %.1f s", scene_id, timings["total"])
    return BuildResult(bundle, metrics, timings)
