"""A live scene: created with no frames, fed frame batches, trained online, snapshotted while
it learns (issue 26).

:class:`LiveScene` owns the growing scan (its frames in memory, each batch also written to a
checkpoint folder as it arrives), the per-frame targets, the field and its optimizer, and
writes snapshots: the point index, the region layout and the topometric map re-derived with the
build's own stages (:func:`topofield.pipeline.index_stage` / :func:`~topofield.pipeline.map_stage`)
and written as a new bundle revision, which loads like any built scene.

How it keeps what it saw first (iMAP keeps a keyframe set and replays it; NICE-SLAM samples
pixels of the whole history): every frame's samples are kept, and each step draws
``new_share`` of its batch from the frames of the last ``recent_frames`` and the rest uniformly
from every frame seen, so the first rooms keep their share of the steps. The field is created
once, over bounds that cover the first frames plus a margin (or given), and trained in place
from then on; the optimizer's moments carry over.

Targets that depend on the layout (the region head; the semantic text "<object> in the
<region>") are not frozen per frame: a batch's samples are computed once in the layout-free
form (``clipfield`` targets: crops and views embedded, detections labelled) and re-assigned to
the current layout's regions whenever it changes — proposed rooms grow and split as the robot
explores; a drawn layout (given up front) stays as it is.

Threads: the trainer sets torch's intra-op threads on its own thread (``threads``); torch's
count is OpenMP's per-thread setting, so the service's query threads keep theirs.
"""

from __future__ import annotations

import copy
import dataclasses
import io
import json
import logging
import math
import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch

from topofield.atomic_files import atomic_write_bytes, atomic_write_text
from topofield.config.build import BuildConfig, preset_config
from topofield.errors import InputError
from topofield.field.model import TopoFieldModel
from topofield.field.train import Trainer, TrainResult
from topofield.perception.detectors import AnnotationDetector
from topofield.perception.pool import DEFAULT_POOL, EncoderPool
from topofield.pipeline import (
    TargetsResult,
    TrainedField,
    index_stage,
    map_stage,
)
from topofield.scan.camera import Intrinsics
from topofield.scan.frame import Frame
from topofield.scan.instances import InstanceInfo, InstanceTable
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
from topofield.targets.build import Encoders, build_targets
from topofield.targets.types import Head, HeadTargets, LOPTargets

__all__ = [
    "LIVE_DIR",
    "LiveConfig",
    "LiveScene",
    "LiveStatus",
    "live_build_config",
    "lower_thread_priority",
]

log = logging.getLogger(__name__)

T = TypeVar("T")

LIVE_DIR = ".live"
"""The store's folder of live scenes' checkpoints (``<store>/.live/<scene id>/``); a dot
folder: never listed as a scene."""
ANNEAL_TO = 0.05
"""Finishing anneals the learning rate down to this share of the config's."""
_STATE_FILE = "live.json"
_TRAINER_FILE = "trainer.safetensors"
_BATCHES = "batches"


def live_build_config(preset: str = "cpu", batch_size: int = 2048) -> BuildConfig:
    """The build config of a live scene: the preset's field, training batches of
    ``batch_size`` at its learning rate held constant (no schedule: the stream has no end),
    every frame a training frame, the instance masks as the detector, no evaluation."""
    named = preset_config(preset)
    return dataclasses.replace(
        named,
        targets=dataclasses.replace(
            named.targets, frame_step=1, holdout_every=0, detector="annotations"
        ),
        train=dataclasses.replace(
            named.train, batch_size=batch_size, lr_decay=1.0, max_seconds=None, progress=False
        ),
        evaluate=False,
    )


@dataclass
class LiveConfig:
    """How a live scene trains and when it snapshots."""

    build: BuildConfig = field(default_factory=live_build_config)
    """The stages' configs (field, targets, index, map, layout); see :func:`live_build_config`."""
    steps_per_round: int = 40
    """Optimizer steps between looks at new frames."""
    snapshot_seconds: float = 5.0
    """A new snapshot (index + layout + map, a bundle revision) at most this often, when the
    field trained since the last one."""
    checkpoint_seconds: float = 30.0
    """The field and its optimizer written to the checkpoint folder at least this often (the
    frames are written as they arrive): a crash loses at most this much training."""
    new_share: float = 0.5
    """Share of each step's batch drawn from the newest frames (the rest from all)."""
    recent_frames: int = 16
    """Frames that count as new."""
    margin: float = 4.0
    """Metres added around the first frames' points (x and y) for the field's bounds; when
    later points pass them by more than ``grow_tolerance`` the field is made anew over bounds
    that hold them, again with this margin, and trained from the replay of every sample (a
    field clamps what lies outside its bounds: a room there cannot be told from its
    neighbour)."""
    grow_tolerance: float = 0.25
    """Metres points may lie outside the field's bounds before it is made anew."""
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    """The field's world bounds (lo, hi), metres, when known up front (then no margin)."""
    threads: int | None = 1
    """torch intra-op threads of the trainer's thread (None: torch's setting)."""
    finish_steps: int = 80
    """Steps trained on all frames before the final bundle (at least)."""
    min_steps: int = 0
    """Steps the field has in all when the final bundle is written: finishing trains on until
    then (a stream that ended early still gets a whole training)."""
    max_frames: int = 5000
    """Frames a live scene takes; more is an error."""
    background_snapshots: bool = True
    """Build snapshots on a thread of their own from a copy of the field, while training goes
    on (False: between training rounds, on the trainer's thread)."""
    train_share: float = 1.0
    """Share of the trainer thread's time spent training, at most: after a round of ``s``
    seconds it rests ``s * (1 / train_share - 1)`` (frames still queue up; the queries get
    the cores). 1: no rest."""
    refresh_steps: int = 200
    """With no new frame and the same layout since the last snapshot, the next one waits
    until the field has trained this many more steps (the index and map are not rebuilt
    for a field that barely changed)."""
    yield_seconds: float = 0.25
    """While queries run (the service tells: :attr:`LiveScene.queries_running`), a training
    step waits for them, at most this long: the queries get the cores and the GIL. 0: never
    waits."""
    nice: int = 0
    """Niceness added to the trainer's thread (and so to the snapshot threads it starts) by
    :meth:`LiveScene.run`: the scheduler gives the queries' threads the cores first (Linux
    sets it per thread; elsewhere it is not applied). 0: none. Measured on a 2-core machine
    loaded by other processes (load 9-12), 10 made it worse: the niced thread, holding the GIL,
    waits behind the other processes while the queries wait for it (query p99 2-3x its
    unniced one), and the new frames' targets took 5x longer."""
    finish_idle_seconds: float | None = None
    """The stream's end: once frames came and then none for this many seconds, the service
    finishes the scene as ``POST .../finish`` does (a robot's ROS 2 stream has no last
    message). None: only an explicit finish. Kept in the checkpoint."""

    def __post_init__(self) -> None:
        if self.steps_per_round < 1 or self.finish_steps < 0 or self.min_steps < 0:
            raise ValueError("need steps_per_round >= 1, finish_steps >= 0 and min_steps >= 0")
        if self.snapshot_seconds <= 0 or self.checkpoint_seconds <= 0:
            raise ValueError("snapshot_seconds and checkpoint_seconds must be > 0")
        if not 0.0 <= self.new_share <= 1.0 or self.recent_frames < 1:
            raise ValueError("need 0 <= new_share <= 1 and recent_frames >= 1")
        if self.threads is not None and self.threads < 1:
            raise ValueError("threads must be >= 1 (or None)")
        if not 0.0 < self.train_share <= 1.0 or self.refresh_steps < 1:
            raise ValueError("need 0 < train_share <= 1 and refresh_steps >= 1")
        if self.margin < 0 or self.grow_tolerance < 0:
            raise ValueError("margin and grow_tolerance must be >= 0")
        if not 0.0 <= self.yield_seconds <= 60.0:
            raise ValueError("yield_seconds must be in 0..60")
        if not 0 <= self.nice <= 19:
            raise ValueError("nice must be in 0..19")
        if self.finish_idle_seconds is not None and not self.finish_idle_seconds > 0:
            raise ValueError("finish_idle_seconds must be > 0 (or None)")

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (the checkpoint's ``live.json``): the build config as a manifest
        records it."""
        own = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "build"}
        own = json.loads(json.dumps(own))  # tuples as lists
        return {**own, "build": self.build.to_record().model_dump(mode="json")}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LiveConfig:
        from topofield.store import BuildRecord

        record = BuildRecord.model_validate(data["build"])
        build = BuildConfig.from_record(record, str(record.build.get("preset", "cpu")))
        build = dataclasses.replace(build, train=dataclasses.replace(build.train, progress=False))
        rest = {k: v for k, v in data.items() if k != "build"}
        if rest.get("bounds") is not None:
            lo, hi = rest["bounds"]
            rest["bounds"] = (tuple(lo), tuple(hi))
        return cls(build=build, **rest)


@dataclass
class LiveStatus:
    """Where a live scene stands."""

    scene_id: str
    frames_received: int
    frames_trained: int
    rounds: int
    steps: int
    snapshots: int
    revision: int | None
    """The bundle revision of the latest snapshot (None: none yet)."""
    rooms: int
    """Regions of the current layout."""
    training_seconds: float
    finished: bool
    ready: bool = False
    """The encoders are loaded: frames are taken in as they come."""
    stage_seconds: dict[str, float] = field(default_factory=dict)
    """Seconds spent so far per stage: ``targets`` (new frames' samples), ``layout`` (rooms
    proposed), ``train`` (``yield`` included), ``snapshot`` (index + map + bundle),
    ``checkpoint``, ``rest`` (the trainer's rests, ``train_share``), ``yield`` (steps waiting
    for queries, ``yield_seconds``)."""
    yields: int = 0
    """Training steps that waited for running queries (``yield_seconds``)."""
    rests: int = 0
    """Rests the trainer took after a round (``train_share`` < 1)."""
    snapshots_skipped: int = 0
    """Snapshots not taken when due: nothing new since the last but ``refresh_steps``."""
    regrows: int = 0
    """Times the field was made anew over larger bounds (``margin``)."""


class _LiveTrainer(Trainer):
    """The trainer with its targets swapped as frames arrive and each batch split between the
    newest points and all of them."""

    new_from: int = 0
    new_share: float = 0.5
    lr_scale: float = 1.0
    """Multiplier of the config's learning rate (finishing anneals it)."""

    def _set_lr(self, lr: float) -> None:
        super()._set_lr(lr * self.lr_scale)

    def set_targets(self, targets: LOPTargets, new_from: int) -> None:
        """Train on ``targets`` from now on; points ``new_from:`` are the new frames'."""
        self._load_targets(targets)
        self.new_from = int(min(max(new_from, 0), self.n_points))

    def sample_batch(self) -> tuple[torch.Tensor, dict[str, Any]]:
        from topofield.field.loss import HeadBatch

        b = self.config.batch_size
        n_new = self.n_points - self.new_from
        k = round(b * self.new_share) if 0 < n_new < self.n_points else 0
        old = torch.randint(0, self.n_points, (b - k,), generator=self.generator)
        parts = [old]
        if k:
            parts.append(self.new_from + torch.randint(0, n_new, (k,), generator=self.generator))
        idx = torch.cat(parts).to(self.device)
        batch = {
            h: HeadBatch(
                table=d.table, index=d.index[idx].long(), label=d.label[idx], weight=d.weight[idx]
            )
            for h, d in self.data.items()
        }
        return self.xyz[idx], batch


def _noop(_: float) -> None:
    return None


class LiveScene:
    """A scene that grows from frame batches while its field trains (see the module).

    Args:
        scene_id: the scene the snapshots are written as.
        store: the scene store.
        config: training and snapshot settings.
        regions: a drawn region layout (None: rooms proposed from the growing depth).
        pool: the encoders.
        workdir: the checkpoint folder (None: ``<store>/.live/<scene_id>``; False-y paths are
            not allowed: a live scene always checkpoints).
    """

    def __init__(
        self,
        scene_id: str,
        store: SceneStore,
        config: LiveConfig | None = None,
        *,
        regions: RegionLayout | None = None,
        pool: EncoderPool | None = None,
        workdir: Path | None = None,
    ) -> None:
        self.scene_id = validate_scene_id(scene_id)
        self.store = store
        self.config = config or LiveConfig()
        self.pool = pool or DEFAULT_POOL
        self.workdir = workdir or (store.root / LIVE_DIR / scene_id)
        self.drawn = regions
        self.layout: RegionLayout | None = regions
        self._lock = threading.Lock()
        self._pending: list[Frame] = []
        self._received = 0
        self.frames: list[Frame] = []
        self.instance_table = InstanceTable()
        self._chunks: list[LOPTargets] = []
        self._enc: Encoders | None = None
        self._text_cache: dict[str, np.ndarray] = {}
        self._targets: LOPTargets | None = None
        self._targets_key: tuple[int, int] | None = None
        self._layout_version = 0
        self._layout_frames = -1
        self.trainer: _LiveTrainer | None = None
        self.rounds = 0
        self.snapshots = 0
        self.revision: int | None = None
        self.training_seconds = 0.0
        self.stage_seconds: dict[str, float] = dict.fromkeys(
            ("targets", "layout", "train", "snapshot", "checkpoint", "rest", "yield"), 0.0
        )
        self.queries_running: Callable[[], bool] | None = None
        """Whether queries are being answered now (set by the service): training steps wait
        for them (``yield_seconds``)."""
        self.yields = 0
        self.rests = 0
        self.snapshots_skipped = 0
        self.pending_rest = 0.0
        """Seconds the trainer rests before its next turn (:meth:`run` waits them out)."""
        self._snap_key: tuple[int, int] | None = None
        self._snap_step = 0
        self.field_bounds: tuple[np.ndarray, np.ndarray] | None = None
        """The field's world bounds (lo, hi), once it exists (kept in the checkpoint)."""
        self.regrows = 0
        self._objects: tuple[Any, list[np.ndarray], list[int]] | None = None
        """The snapshots' object tracker before consolidation, its frames' point heights and
        the frames it has seen (:meth:`_track_objects`)."""
        self._hold_until_step = 0
        """After a regrow: no snapshot before the new field trained this many steps."""
        self.finished = False
        self._trained_since_snapshot = False
        self._last_snapshot = 0.0
        self._last_checkpoint = time.monotonic()
        self._batches_written = 0
        self._on_snapshot: Callable[[SceneBundle], None] | None = None
        self._snap_thread: threading.Thread | None = None
        self._snapshot_error: BaseException | None = None

    # --- frames in ----------------------------------------------------------------------------
    def add_frames(
        self, frames: Sequence[Frame], labels: dict[int, str] | None = None, *, queue: bool = True
    ) -> int:
        """Queue ``frames`` (posed, world frame) with the labels of their instance ids; they
        are written to the checkpoint folder now and trained on from the next round. Returns
        the frames received so far. ``queue=False``: written and counted only (a trainer in
        another process reads the batch: :meth:`read_batches`)."""
        if self.finished:
            raise InputError(f"live scene {self.scene_id} is finished; it takes no frames")
        with self._lock:
            if self._received + len(frames) > self.config.max_frames:
                raise InputError(
                    f"live scene {self.scene_id} takes at most {self.config.max_frames} frames"
                )
            first = self._received
            numbered = [
                dataclasses.replace(f, index=first + i, name=f"{first + i:06d}")
                for i, f in enumerate(frames)
            ]
            self._write_batch(numbered, labels or {})
            for iid, label in (labels or {}).items():
                self.instance_table = _with_label(self.instance_table, int(iid), label)
            if queue:
                self._pending.extend(numbered)
            self._received += len(numbered)
            return self._received

    def _write_batch(self, frames: Sequence[Frame], labels: dict[int, str]) -> None:
        """One batch of frames as one compressed ``.npz``, written atomically."""
        folder = self.workdir / _BATCHES
        folder.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {
            "rgb": np.stack([f.rgb for f in frames]),
            "depth": np.stack([f.depth for f in frames]),
            "pose": np.stack([f.pose for f in frames]),
            "intrinsics": np.array(
                [
                    [
                        f.intrinsics.fx,
                        f.intrinsics.fy,
                        f.intrinsics.cx,
                        f.intrinsics.cy,
                        f.intrinsics.width,
                        f.intrinsics.height,
                    ]
                    for f in frames
                ],
                dtype=np.float64,
            ),
            "labels": np.array(json.dumps({str(k): v for k, v in labels.items()})),
        }
        if all(f.instances is not None for f in frames):
            arrays["instances"] = np.stack([f.instances for f in frames])  # type: ignore[misc]
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
        atomic_write_bytes(folder / f"{self._batches_written:06d}.npz", buf.getvalue())
        self._batches_written += 1

    def read_batches(self, queue: bool = True) -> int:
        """Read the checkpoint folder's frame batches from the next one not read yet on (those
        another process wrote, or a crashed run's), their frames queued (``queue=False``:
        counted only); returns how many frames came in."""
        n = 0
        with self._lock:
            folder = self.workdir / _BATCHES
            while (path := folder / f"{self._batches_written:06d}.npz").is_file():
                if queue:
                    frames, labels = _read_batch(path, self._received)
                    count = len(frames)
                    self._pending.extend(frames)
                else:
                    count, labels = _count_batch(path)
                for iid, label in labels.items():
                    self.instance_table = _with_label(self.instance_table, iid, label)
                self._received += count
                self._batches_written += 1
                n += count
        return n

    @property
    def frames_received(self) -> int:
        with self._lock:
            return self._received

    def status(self) -> LiveStatus:
        """Where the scene stands now."""
        return LiveStatus(
            scene_id=self.scene_id,
            frames_received=self.frames_received,
            frames_trained=len(self.frames),
            rounds=self.rounds,
            steps=self.trainer.step if self.trainer is not None else 0,
            snapshots=self.snapshots,
            revision=self.revision,
            rooms=len(self.layout) if self.layout is not None else 0,
            training_seconds=round(self.training_seconds, 2),
            finished=self.finished,
            ready=self._enc is not None,
            stage_seconds={k: round(v, 2) for k, v in self.stage_seconds.items()},
            yields=self.yields,
            rests=self.rests,
            snapshots_skipped=self.snapshots_skipped,
            regrows=self.regrows,
        )

    # --- the growing scan ---------------------------------------------------------------------
    def scan(self, frames: Sequence[Frame] | None = None) -> Scan:
        """The frames so far as a scan (in memory), with the current layout."""
        frames = list(self.frames if frames is None else frames)
        return Scan(
            name=self.scene_id,
            frame_names=[f.name for f in frames],
            poses=np.stack([f.pose for f in frames])
            if frames
            else np.zeros((0, 4, 4), dtype=np.float64),
            intrinsics=[f.intrinsics for f in frames],
            loader=lambda i: frames[i],
            regions=self.layout,
            instance_table=self.instance_table,
            format="live",
        )

    def _encoders(self) -> Encoders:
        if self._enc is None:
            self._enc = self.pool.encoders(self.config.build.targets, self.config.build.device)
        return self._enc

    def ingest(self) -> int:
        """Move the queued frames into the scan and compute their (layout-free) samples;
        returns how many frames came in."""
        with self._lock:
            new, self._pending = self._pending, []
        if not new:
            return 0
        enc = self._encoders()
        if isinstance(enc.detector, AnnotationDetector):
            # a stream's frame that came without its mask (a robot's mask lost or late on the
            # wire) has no objects annotated: its regions and views still train (the detector
            # refuses a frame without a mask, which stopped the whole scene)
            new = [
                f
                if f.instances is not None
                else dataclasses.replace(f, instances=np.zeros(f.depth.shape, np.int32))
                for f in new
            ]
        self.frames.extend(new)
        scan = dataclasses.replace(self.scan(), regions=None)
        cfg = self.config.build.targets
        clip = dataclasses.replace(cfg, mode="clipfield", seed=cfg.seed + len(self._chunks))
        chunk = build_targets(scan, clip, enc, [f.index for f in new])
        if len(chunk):
            self._chunks.append(chunk)
        return len(new)

    def propose_layout(self) -> bool:
        """Rooms proposed from the frames so far (no-op with a drawn layout or no new
        frames); returns whether the layout changed."""
        if self.drawn is not None or len(self.frames) == self._layout_frames or not self.frames:
            return False
        from topofield.pipeline import layout_stage

        scan = dataclasses.replace(self.scan(), regions=None)
        try:
            proposal = layout_stage(scan, self.config.build, self.pool, _noop)
        except (InputError, ValueError) as exc:  # too little seen yet to find a room
            log.info("live scene %s: no rooms yet (%s)", self.scene_id, exc)
            return False
        self._layout_frames = len(self.frames)
        if len(proposal.layout) == 0:
            return False
        changed = self.layout is None or proposal.layout.to_dict() != self.layout.to_dict()
        self.layout = proposal.layout
        if changed:
            self._layout_version += 1
        return changed

    def _assemble(self) -> LOPTargets | None:
        """The Topo-Field targets of every sample against the current layout (cached until
        frames or the layout change); None while there is no layout or no sample in it."""
        key = (len(self._chunks), self._layout_version)
        if self._targets_key == key:
            return self._targets
        if self.layout is None or not self._chunks:
            return None
        targets = assemble_targets(
            self._chunks,
            self.layout,
            self._encoders(),
            self.config.build.targets.prompt,
            self._text_cache,
        )
        self._targets_key = key
        self._targets = targets if len(targets) >= 2 else None
        return self._targets

    # --- training -----------------------------------------------------------------------------
    def _bounds(self, targets: LOPTargets) -> tuple[np.ndarray, np.ndarray]:
        """The given bounds; else the targets' with the margin, and the field's so far."""
        if self.config.bounds is not None:
            lo, hi = self.config.bounds
            return np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        pad = np.array([self.config.margin, self.config.margin, 0.5])
        lo = targets.xyz.min(axis=0).astype(np.float64) - pad
        hi = targets.xyz.max(axis=0).astype(np.float64) + pad
        if self.field_bounds is not None:
            lo, hi = np.minimum(lo, self.field_bounds[0]), np.maximum(hi, self.field_bounds[1])
        return lo, hi

    def _outgrown(self, targets: LOPTargets) -> bool:
        """Whether ``targets`` reach past the field's bounds by more than the tolerance (never
        with bounds given up front)."""
        if self.config.bounds is not None or self.field_bounds is None or len(targets) == 0:
            return False
        lo, hi = self.field_bounds
        tol = self.config.grow_tolerance
        return bool(
            np.any(targets.xyz.min(axis=0) < lo - tol) or np.any(targets.xyz.max(axis=0) > hi + tol)
        )

    def _make_trainer(
        self, targets: LOPTargets, bounds: tuple[np.ndarray, np.ndarray] | None = None
    ) -> _LiveTrainer:
        b = self.config.build
        bounds = self._bounds(targets) if bounds is None else bounds
        model = TopoFieldModel(
            b.field, targets.head_dims(), bounds, device=b.device, seed=b.train.seed
        )
        self.field_bounds = bounds
        trainer = _LiveTrainer(model, targets, b.train, b.device)
        trainer.new_share = self.config.new_share
        return trainer

    def train_round(self, steps: int | None = None, anneal: bool = False) -> int:
        """Train ``steps`` (default ``steps_per_round``) on the targets so far; 0 when there
        is nothing to train on yet. ``anneal``: the learning rate falls from the config's to
        :data:`ANNEAL_TO` of it along a cosine over the steps (as a batch build's schedule
        ends low)."""
        targets = self._assemble()
        if targets is None:
            return 0
        new_from = _first_of_frames(targets, len(self.frames) - self.config.recent_frames)
        if self.trainer is not None and self._outgrown(targets):
            old_steps = self.trainer.step
            self.trainer = self._make_trainer(targets)  # bounds: the old ones and the new points
            self.regrows += 1
            self._hold_until_step = min(old_steps, 2 * self.config.steps_per_round)
            log.info(
                "live scene %s: points past the field's bounds; made anew over %s .. %s",
                self.scene_id,
                np.round(self.field_bounds[0], 2).tolist() if self.field_bounds else None,
                np.round(self.field_bounds[1], 2).tolist() if self.field_bounds else None,
            )
        if self.trainer is None:
            # a checkpoint's field keeps the bounds it was trained over
            resuming = (self.workdir / _TRAINER_FILE).is_file() and self.field_bounds is not None
            self.trainer = self._make_trainer(targets, self.field_bounds if resuming else None)
            self._resume_trainer()
        self.trainer.set_targets(targets, new_from)
        n = self.config.steps_per_round if steps is None else steps
        t0 = time.perf_counter()
        old = torch.get_num_threads()
        if self.config.threads is not None:
            torch.set_num_threads(self.config.threads)
        try:
            for i in range(n):
                if anneal:
                    cos = 0.5 * (1.0 + math.cos(math.pi * i / max(1, n - 1)))
                    self.trainer.lr_scale = ANNEAL_TO + (1.0 - ANNEAL_TO) * cos
                self._yield_to_queries()
                self.trainer.train_step()
        finally:
            if self.config.threads is not None:
                torch.set_num_threads(old)
        self.training_seconds += time.perf_counter() - t0
        self.rounds += 1
        self._trained_since_snapshot = self._trained_since_snapshot or n > 0
        return n

    def _resume_trainer(self) -> None:
        path = self.workdir / _TRAINER_FILE
        if self.trainer is not None and path.is_file():
            self.trainer.load_checkpoint(path)
            log.info(
                "live scene %s: resumed the field at step %d", self.scene_id, self.trainer.step
            )

    def checkpoint(self) -> None:
        """The field, its optimizer and the scene's state written to the checkpoint folder
        (each file atomically)."""
        if self.trainer is not None:
            self.trainer.save_checkpoint(self.workdir / _TRAINER_FILE)
        self._write_state()
        self._last_checkpoint = time.monotonic()

    def _write_state(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        state = {
            "format": "topofield-live",
            "version": 1,
            "scene_id": self.scene_id,
            "config": self.config.to_dict(),
            "regions": self.drawn.to_dict() if self.drawn is not None else None,
            "batches": self._batches_written,
            "field_bounds": [b.tolist() for b in self.field_bounds]
            if self.field_bounds is not None
            else None,
        }
        atomic_write_text(self.workdir / _STATE_FILE, json.dumps(state, indent=1))

    # --- snapshots ----------------------------------------------------------------------------
    def snapshot(self) -> SceneBundle | None:
        """Index + layout + map of the field as it is now, written as a new bundle revision
        (None when nothing is trained yet)."""
        job = self._capture()
        return job() if job is not None else None

    def _capture(self) -> Callable[[], SceneBundle] | None:
        """What a snapshot needs, taken now (a copy of the field, the targets, the layout and
        the frames so far), and the function that builds and writes it: the training goes on
        while it runs (on another thread, see :meth:`work`)."""
        targets = self._assemble()
        if self.trainer is None or targets is None:
            return None
        b = self.config.build
        model = copy.deepcopy(self.trainer.model).eval()
        scan, layout = self.scan(), self.layout
        frames = [f.index for f in self.frames]
        number, step, rounds = self.snapshots, self.trainer.step, self.rounds
        seconds, finished = self.training_seconds, self.finished
        self.snapshots += 1
        self._snap_key = (len(self.frames), self._layout_version)
        self._snap_step = self.trainer.step
        self._trained_since_snapshot = False
        self._last_snapshot = time.monotonic()
        threads = self.config.threads

        def build() -> SceneBundle:
            t0 = time.perf_counter()
            t = TargetsResult(self._encoders(), targets, frames, [])
            samples = step * b.train.batch_size
            result = TrainResult(
                steps=step,
                step=step,
                total_steps=step,
                samples=samples,
                seconds=seconds,
                samples_per_second=samples / max(seconds, 1e-9),
            )
            trained = TrainedField(model, b.field, b.train, result)
            old = torch.get_num_threads()
            if threads is not None:
                torch.set_num_threads(threads)
            try:
                with torch.no_grad():
                    indexed = index_stage(trained, t, b, _noop)
                    # the objects: tracked on from the last snapshot's frames (the final
                    # bundle tracks them all anew, with the labels as they are at the end)
                    tracked = None if finished else self._track_objects(scan, frames, t.encoders)
                    mapped = map_stage(scan, t, indexed, b, None, tracked=tracked)
            finally:
                if threads is not None:
                    torch.set_num_threads(old)
            mapped.topomap.meta.revision = number
            lo, hi = targets.xyz.min(axis=0), targets.xyz.max(axis=0)
            manifest = SceneManifest(
                mode=b.mode,
                preset=b.preset,
                encoders=t.encoders.describe(),
                heads=model.head_dims,
                config=b.to_record(),
                scan=ScanRecord(
                    name=self.scene_id,
                    source=None,
                    format="live",
                    frames=len(frames),
                    train_frames=frames,
                    test_frames=[],
                    bounds=(lo.tolist(), hi.tolist()),
                ),
                region_labels=targets.region_labels,
                object_labels=targets.object_labels,
                metrics={
                    "live": {
                        "frames": len(frames),
                        "steps": step,
                        "rounds": rounds,
                        "snapshot": number,
                        "training_seconds": round(seconds, 2),
                        "finished": finished,
                        "layout": "drawn" if self.drawn is not None else "proposed",
                    },
                    "targets": {"points": len(targets)},
                    "index": {"points": len(indexed.index)},
                    "topomap": mapped.topomap.counts(),
                },
                build_seconds=round(seconds, 2),
            )
            parts = SceneParts(
                model,
                indexed.index,
                indexed.vocab,
                mapped.topomap,
                mapped.occupancy,
                layout,
                floors=mapped.floors,
                occupancies=mapped.occupancies,
            )
            bundle = write_scene(self.store, self.scene_id, parts, manifest)
            self.revision = int(bundle.manifest["revision"])
            log.info(
                "live scene %s: snapshot %d (revision %d, %d frames, %d rooms) in %.1f s",
                self.scene_id,
                number + 1,
                self.revision,
                len(frames),
                len(layout or []),
                time.perf_counter() - t0,
            )
            return bundle

        return build

    def _track_objects(
        self, scan: Scan, frames: Sequence[int], encoders: Encoders
    ) -> tuple[Any, np.ndarray]:
        """The map's object tracks over ``frames`` (``track_objects``'s result), from the
        tracks of the last snapshot's frames and the new frames' detections: the frames
        come in order, so this is what one pass over all of them makes, without the pass
        (1.7 of a snapshot's 5 s at 75 frames). Called by the snapshots, one at a time."""
        from topofield.topomap.mapping import default_detector, observe_objects
        from topofield.topomap.objects import ObjectTracker

        cfg = self.config.build.map
        used = [int(i) for i in frames][:: cfg.frame_stride]
        raw, heights, done = self._objects or (ObjectTracker(cfg), [], [])
        if used[: len(done)] != done:  # not a continuation: track them all
            raw, heights, done = ObjectTracker(cfg), [], []
        # as build_topomap picks it
        detector: Any = encoders.detector
        if detector is None:
            detector = default_detector(scan, cfg)
        heights = heights + observe_objects(scan, used[len(done) :], detector, cfg, raw)
        self._objects = (raw, heights, used)
        tracked = copy.deepcopy(raw)
        tracked.consolidate()
        z = np.concatenate(heights) if heights else np.zeros(0, np.float32)
        return tracked, z

    def _start_snapshot(self, job: Callable[[], SceneBundle]) -> None:
        """Run a captured snapshot on its own thread; its bundle goes to ``on_snapshot``."""

        def run() -> None:
            try:
                bundle = self._timed("snapshot", job)
                if self._on_snapshot is not None:
                    self._on_snapshot(bundle)
            except BaseException as exc:  # raised on the trainer's thread at its next turn
                log.exception("live scene %s: snapshot failed", self.scene_id)
                self._snapshot_error = exc

        self._snap_thread = threading.Thread(
            target=run, name=f"topofield-live-snapshot-{self.scene_id}", daemon=True
        )
        self._snap_thread.start()

    def wait_snapshot(self, timeout: float | None = None) -> None:
        """Wait for a snapshot that runs on its own thread."""
        thread = self._snap_thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)

    def _snapshot_running(self) -> bool:
        return self._snap_thread is not None and self._snap_thread.is_alive()

    # --- the loop -----------------------------------------------------------------------------
    def work(self) -> SceneBundle | None:
        """One turn of the loop: take new frames in, propose rooms again when a snapshot is
        due and frames came since, a training round, the snapshot when due (or the first), a
        checkpoint when due. Returns the snapshot's bundle when it wrote one."""
        self._timed("targets", self.ingest)
        due = time.monotonic() - self._last_snapshot >= self.config.snapshot_seconds
        stale = self._layout_frames != len(self.frames)
        if self.drawn is None and self.frames and stale and (self.layout is None or due):
            self._timed("layout", self.propose_layout)
        if self._snapshot_error is not None:
            error, self._snapshot_error = self._snapshot_error, None
            raise error
        trained = self.training_seconds
        self._timed("train", self.train_round)
        self.pending_rest += self.rest_after(self.training_seconds - trained)
        bundle = None
        if self._trained_since_snapshot and (self.snapshots == 0 or due):
            if not self._snapshot_wanted():
                self.snapshots_skipped += 1
                self._last_snapshot = time.monotonic()  # looked at again when due again
            elif not self.config.background_snapshots:
                bundle = self._timed("snapshot", self.snapshot)
            elif not self._snapshot_running():
                job = self._capture()
                if job is not None:
                    self._start_snapshot(job)
        if time.monotonic() - self._last_checkpoint >= self.config.checkpoint_seconds:
            self._timed("checkpoint", self.checkpoint)
        return bundle

    def _yield_to_queries(self) -> float:
        """Wait while queries run, at most ``yield_seconds``; the seconds waited."""
        running, cap = self.queries_running, self.config.yield_seconds
        if running is None or cap <= 0 or not running():
            return 0.0
        t0 = time.perf_counter()
        waited = 0.0
        while waited < cap and running():
            time.sleep(0.001)
            waited = time.perf_counter() - t0
        self.yields += 1
        self.stage_seconds["yield"] += waited
        return waited

    def rest_after(self, seconds: float) -> float:
        """The rest owed after ``seconds`` of training (``train_share``), counted in
        :attr:`rests` and ``stage_seconds["rest"]``; 0 at share 1."""
        share = self.config.train_share
        if share >= 1.0 or seconds <= 0:
            return 0.0
        rest = seconds * (1.0 / share - 1.0)
        self.rests += 1
        self.stage_seconds["rest"] += rest
        return rest

    def _snapshot_wanted(self) -> bool:
        """A due snapshot is taken when frames came or the layout changed since the last one,
        or the field trained ``refresh_steps`` since; not while a field made anew (a regrow)
        has trained fewer steps than its predecessor had (up to two rounds)."""
        step = self.trainer.step if self.trainer is not None else 0
        if self.snapshots and step < self._hold_until_step:
            return False
        if self._snap_key != (len(self.frames), self._layout_version):
            return True
        return step - self._snap_step >= self.config.refresh_steps

    def _timed(self, stage: str, fn: Callable[[], T]) -> T:
        t0 = time.perf_counter()
        try:
            return fn()
        finally:
            self.stage_seconds[stage] += time.perf_counter() - t0

    def idle(self) -> bool:
        """Nothing to do but train more: no frames queued."""
        with self._lock:
            return not self._pending

    def run(
        self,
        stop: threading.Event,
        on_snapshot: Callable[[SceneBundle], None] | None = None,
        idle_wait: float = 0.5,
        on_round: Callable[[], None] | None = None,
    ) -> None:
        """:meth:`work` until ``stop`` is set; waits on ``stop`` while there is nothing to
        train on yet. ``on_snapshot(bundle)`` after each snapshot (the service reloads it);
        ``on_round()`` after each turn (a trainer process sends its status)."""
        self._on_snapshot = on_snapshot
        lower_thread_priority(self.config.nice)
        self._write_state()
        self._timed("targets", self._encoders)  # loaded before the first frames come
        while not stop.is_set():
            bundle = self.work()
            if bundle is not None and on_snapshot is not None:
                on_snapshot(bundle)
            if on_round is not None:
                on_round()
            rest, self.pending_rest = self.pending_rest, 0.0
            if rest > 0:
                stop.wait(rest)  # the duty cycle (train_share): the cores are the queries'
            if self.trainer is None and self.idle():
                stop.wait(idle_wait)  # no field yet: wait for frames (or the stop)

    def finish(self, remove_checkpoint: bool = True) -> SceneBundle:
        """Take in the queued frames, train ``finish_steps`` more on all of them (no weight on
        the newest; on until ``min_steps`` in all; the learning rate annealed), write the
        final bundle and remove the checkpoint folder."""
        self.wait_snapshot()
        self._timed("targets", self.ingest)
        if self.drawn is None:
            self._timed("layout", self.propose_layout)
        if self._assemble() is None:
            raise InputError(
                f"live scene {self.scene_id} has no frames it could train on: nothing to finish"
            )
        if self.trainer is not None:
            self.trainer.new_share = 0.0
        done = self.trainer.step if self.trainer is not None else 0
        steps = max(self.config.finish_steps, self.config.min_steps - done)
        self._timed("train", lambda: self.train_round(steps, anneal=True))
        self.finished = True
        bundle = self._timed("snapshot", self.snapshot)
        assert bundle is not None
        if remove_checkpoint:
            shutil.rmtree(self.workdir, ignore_errors=True)
        return bundle

    # --- after a crash ------------------------------------------------------------------------
    @classmethod
    def resume(
        cls,
        workdir: Path,
        store: SceneStore,
        pool: EncoderPool | None = None,
        queue: bool = True,
    ) -> LiveScene:
        """The live scene of a checkpoint folder: its settings, every frame batch written and
        the field and optimizer of its last checkpoint (training goes on from there).
        ``queue=False``: the batches counted, not read (a trainer in another process reads
        them)."""
        state = json.loads((workdir / _STATE_FILE).read_text())
        if state.get("format") != "topofield-live":
            raise InputError(f"{workdir} is not a live scene's checkpoint")
        regions = RegionLayout.from_dict(state["regions"]) if state.get("regions") else None
        scene = cls(
            state["scene_id"],
            store,
            LiveConfig.from_dict(state["config"]),
            regions=regions,
            pool=pool,
            workdir=workdir,
        )
        scene.read_batches(queue)
        if state.get("field_bounds"):  # the checkpoint's field was trained over these
            lo, hi = state["field_bounds"]
            scene.field_bounds = (
                np.asarray(lo, dtype=np.float64),
                np.asarray(hi, dtype=np.float64),
            )
        return scene


def lower_thread_priority(nice: int) -> bool:
    """Add ``nice`` to the calling thread's niceness (Linux: threads have their own, and the
    threads it starts inherit it); whether it was applied (False elsewhere, or for 0)."""
    if nice <= 0 or not sys.platform.startswith("linux"):
        return False
    tid = threading.get_native_id()
    try:
        now = os.getpriority(os.PRIO_PROCESS, tid)
        os.setpriority(os.PRIO_PROCESS, tid, min(19, now + nice))
    except OSError as exc:  # not allowed here: train at the process's priority
        log.warning("cannot lower the live trainer's priority: %s", exc)
        return False
    return True


def _read_batch(path: Path, first: int) -> tuple[list[Frame], dict[int, str]]:
    with np.load(path, allow_pickle=False) as z:
        rgb, depth, pose, intr = z["rgb"], z["depth"], z["pose"], z["intrinsics"]
        inst = z["instances"] if "instances" in z.files else None
        labels = {int(k): str(v) for k, v in json.loads(str(z["labels"])).items()}
    frames = []
    for i in range(len(rgb)):
        fx, fy, cx, cy, w, h = intr[i].tolist()
        frames.append(
            Frame(
                index=first + i,
                name=f"{first + i:06d}",
                rgb=rgb[i],
                depth=depth[i],
                pose=pose[i],
                intrinsics=Intrinsics(fx, fy, cx, cy, int(w), int(h)),
                instances=inst[i] if inst is not None else None,
            )
        )
    return frames, labels


def _count_batch(path: Path) -> tuple[int, dict[int, str]]:
    """A batch's frame count and labels, its images not read."""
    with np.load(path, allow_pickle=False) as z:
        labels = {int(k): str(v) for k, v in json.loads(str(z["labels"])).items()}
        return len(z["pose"]), labels


def _with_label(table: InstanceTable, iid: int, label: str) -> InstanceTable:
    if table.label(iid) == label:
        return table
    items = {info.id: info for info in table}
    items[iid] = InstanceInfo(id=iid, label=label)
    return InstanceTable(items)


def _first_of_frames(targets: LOPTargets, first_frame: int) -> int:
    """Index of the first point from frame ``first_frame`` on (points are in frame order)."""
    return int(np.searchsorted(targets.frame_index, max(first_frame, 0), side="left"))


def assemble_targets(
    chunks: Sequence[LOPTargets],
    layout: RegionLayout,
    encoders: Encoders,
    prompt: str,
    text_cache: dict[str, np.ndarray] | None = None,
) -> LOPTargets:
    """Topo-Field targets from layout-free (``clipfield``) samples and a layout: each point's
    region from the layout (points outside every region dropped), the semantic text
    ``prompt`` of its object and region (the region's name on background), the region head's
    target its region's name — what :func:`~topofield.targets.build.build_targets` makes in
    ``topofield`` mode, without embedding the frames again. ``text_cache`` keeps text
    embeddings between calls."""
    cache = {} if text_cache is None else text_cache
    labels = layout.labels
    max_id = max((r.id for r in layout), default=-1)
    label_of_id = np.full(max_id + 2, -1, dtype=np.int64)
    for region in layout:
        label_of_id[region.id] = labels.index(region.label)

    xyz, vis, vis_w, sem_li, obj, obj_w, rid, iid, frame = ([] for _ in range(9))
    vis_tables: list[np.ndarray] = []
    offset = 0
    object_labels: dict[str, None] = {}
    obj_code: dict[str, int] = {"": 0}
    for chunk in chunks:
        v, s = chunk.heads[Head.VISUAL.value], chunk.heads[Head.SEMANTIC.value]
        r = np.asarray(layout.region_of(chunk.xyz), dtype=np.int64)
        keep = r >= 0
        texts = s.texts or []
        # an object's label, or "" on background (clipfield's "background" text, weight 0)
        is_obj = np.array([t != "background" for t in texts], dtype=bool)
        point_obj = is_obj[s.index] & (s.weight > 0)
        xyz.append(chunk.xyz[keep])
        vis.append(v.index[keep].astype(np.int64) + offset)
        vis_w.append(v.weight[keep])
        sem_li.append(label_of_id[r[keep]])
        # object names as codes (0: none) — one string per label, not per point
        codes = np.array(
            [obj_code.setdefault(t, len(obj_code)) if t != "background" else 0 for t in texts]
            + [0],
            dtype=np.int64,
        )
        obj.append(np.where(point_obj, codes[s.index], 0)[keep])
        obj_w.append(np.where(point_obj, s.weight, 1.0)[keep].astype(np.float32))
        rid.append(r[keep])
        iid.append(chunk.instance_id[keep])
        frame.append(chunk.frame_index[keep])
        vis_tables.append(v.table)
        offset += len(v.table)
        for t in texts:
            if t != "background":
                object_labels[t] = None

    cat_li = np.concatenate(sem_li)
    cat_obj = np.concatenate(obj)
    # semantic texts: "<object> in the <region>" or "<region>"
    # (one per distinct pair: the points' pairs as integer codes, sorted without the GIL),
    # in the texts' sorted order
    n_labels = max(len(labels), 1)
    pairs, pair_index = np.unique(cat_obj * n_labels + cat_li, return_inverse=True)
    obj_name = dict.fromkeys(range(len(obj_code)), "")
    obj_name.update({c: t for t, c in obj_code.items()})
    pair_text = [
        prompt.format(label=obj_name[o], region=labels[li]) if o else labels[li]
        for o, li in (divmod(int(p), n_labels) for p in pairs)
    ]
    sem_texts = sorted(set(pair_text))
    position = {t: i for i, t in enumerate(sem_texts)}
    sem_index = np.array([position[t] for t in pair_text], dtype=np.int64)[pair_index.ravel()]
    new_sem = [t for t in sem_texts if t not in cache]
    if new_sem:
        for t, e in zip(new_sem, encoders.text.encode_texts(new_sem), strict=True):
            cache[t] = np.asarray(e, dtype=np.float32)
    region_key = "\x00region:"  # the region head's texts: another encoder's space
    new_reg = [t for t in labels if region_key + t not in cache]
    if new_reg:
        for t, e in zip(new_reg, encoders.region_text.encode_texts(new_reg), strict=True):
            cache[region_key + t] = np.asarray(e, dtype=np.float32)
    region_rows = [cache[region_key + t] for t in labels]
    sem_index = sem_index.ravel().astype(np.int32)
    cat_vis = np.concatenate(vis)
    heads = {
        Head.VISUAL.value: HeadTargets(
            table=np.concatenate(vis_tables).astype(np.float32),
            index=cat_vis.astype(np.int32),
            weight=np.concatenate(vis_w).astype(np.float32),
            label=cat_vis,
        ),
        Head.SEMANTIC.value: HeadTargets(
            table=np.stack([cache[t] for t in sem_texts]).astype(np.float32)
            if sem_texts
            else np.zeros((0, encoders.text.dim), np.float32),
            index=sem_index,
            weight=np.concatenate(obj_w).astype(np.float32),
            label=sem_index.astype(np.int64),
            texts=sem_texts,
        ),
        Head.REGION.value: HeadTargets(
            table=np.stack(region_rows).astype(np.float32),
            index=cat_li.astype(np.int32),
            weight=np.ones(len(cat_li), dtype=np.float32),
            label=cat_li.astype(np.int64),
            texts=list(labels),
        ),
    }
    out = LOPTargets(
        xyz=np.concatenate(xyz).astype(np.float32).reshape(-1, 3),
        heads=heads,
        region_id=np.concatenate(rid).astype(np.int64),
        instance_id=np.concatenate(iid).astype(np.int64),
        frame_index=np.concatenate(frame).astype(np.int32),
        region_labels=list(labels),
        object_labels=sorted(object_labels),
        mode="topofield",
    )
    if len(out) > 1 and np.any(np.diff(out.frame_index) < 0):  # voxel merging reorders
        out = out.subset(np.argsort(out.frame_index, kind="stable"))
    return out
