"""The bodies of the service's jobs: building a scene and updating its map with new frames.

Both run on job worker threads (:mod:`topofield_service.jobs`) and report progress through
the :class:`~topofield_service.jobs.JobContext`; neither touches the event loop.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import shutil
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from topofield.config.build import BuildConfig
from topofield.rooms import LayoutConfig
from topofield.scan import Frame, Scan
from topofield.scene import Scene
from topofield.store import SceneManifest, read_manifest
from topofield.targets.config import TargetConfig
from topofield.topomap.updating import MapUpdater
from topofield.topomap.validators import ValidatorConfig
from topofield.update import SceneUpdateConfig, make_updater, next_frame_index, update_scene
from topofield_client.models import BuildOptions, SyntheticSpec
from topofield_service.jobs import JobCancelled, JobContext
from topofield_service.registry import SceneRegistry, ServiceStore
from topofield_service.settings import Settings

__all__ = [
    "MapUpdates",
    "build_task",
    "from_request",
    "rebuild_config",
    "rebuild_task",
    "synthetic_scan_dir",
]

log = logging.getLogger(__name__)

SCANS_DIR = "scans"
"""Folder of the store where generated scans are kept (also a reserved scene id)."""


def synthetic_scan_dir(store_root: Path, scene_id: str) -> Path:
    """Where the synthetic scan of ``scene_id`` is written."""
    return Path(store_root) / SCANS_DIR / scene_id


def llm_validator(settings: Settings, kind: str = "llm") -> ValidatorConfig:
    """The validator config of ``kind`` with the service's LLM endpoint (``prior`` when the
    service has none and ``kind`` is ``auto``)."""
    if kind == "auto":
        kind = "llm" if settings.llm_url and settings.llm_model else "prior"
    if kind == "prior":
        return ValidatorConfig()
    key = settings.llm_api_key.get_secret_value() if settings.llm_api_key else None
    return ValidatorConfig("llm", settings.llm_url, settings.llm_model, key)


def from_request(options: BuildOptions, settings: Settings) -> BuildConfig:
    """The build config of a request's build options, on the service's device and with its
    LLM endpoint: the one place the service makes a :class:`BuildConfig` (a rebuild reads its
    scene's with :func:`rebuild_config`)."""
    return BuildConfig(
        preset=options.preset,
        targets=TargetConfig(mode=options.mode),
        validator=llm_validator(settings, options.validator),
        evaluate=options.evaluate,
        device=settings.device,
        layout=LayoutConfig(source=options.regions),
        refine_poses=options.refine_poses,
    ).with_max_seconds(options.max_seconds)


def build_task(
    ctx: JobContext,
    *,
    scene_id: str,
    scan_path: Path | None,
    synthetic: SyntheticSpec | None,
    options: BuildOptions,
    settings: Settings,
    store: ServiceStore,
    registry: SceneRegistry,
) -> dict[str, Any]:
    """Generate (synthetic) or open the scan, build the scene, swap it in."""
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    share = 0.0
    if synthetic is not None:
        share = 0.1
        ctx.progress("scan", 0.0)
        cfg = SyntheticConfig(**synthetic.model_dump())
        out = synthetic_scan_dir(store.root, scene_id)
        with _kept_on_success(out, ctx.job.id):
            scan_path = write_synthetic_scan(out, cfg)
            ctx.check()
            return _build(ctx, scene_id, scan_path, options, settings, store, registry, share)
    assert scan_path is not None
    return _build(ctx, scene_id, scan_path, options, settings, store, registry, share)


@contextlib.contextmanager
def _kept_on_success(out: Path, job_id: str) -> Iterator[None]:
    """Generate a scan at ``out`` for a build that may fail or be cancelled: a scan already
    there is moved aside (``.<name>.old-<job>``) and put back, and the new one removed, when
    the body raises; on success the old one is deleted. A kill in between leaves the
    ``.old-`` folder to start-up recovery (:meth:`topofield.store.SceneStore.recover`)."""
    aside = out.with_name(f".{out.name}.old-{job_id}")
    if out.exists():
        os.replace(out, aside)
    try:
        yield
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        if aside.exists():
            os.replace(aside, out)
        raise
    shutil.rmtree(aside, ignore_errors=True)


def _build(
    ctx: JobContext,
    scene_id: str,
    scan_path: Path,
    options: BuildOptions,
    settings: Settings,
    store: ServiceStore,
    registry: SceneRegistry,
    share: float,
) -> dict[str, Any]:
    from topofield.scan.formats import open_scan

    scan = open_scan(scan_path, format=options.scan_format)
    config = from_request(options, settings)

    def progress(stage: str, fraction: float) -> bool:
        return ctx.progress(stage, share + (1.0 - share) * fraction)

    return _build_and_load(scan, scene_id, store, config, progress, registry, scan_path)


def rebuild_config(
    manifest: SceneManifest, settings: Settings, max_seconds: float | None
) -> BuildConfig:
    """The config a scene was built with, from its manifest
    (:meth:`~topofield.config.build.BuildConfig.from_record`), on the service's device and
    with its LLM endpoint (where the scene was validated by one), reading the regions from the
    scan (``source`` ``scan``: the rebuild's scan carries the saved layout). ``max_seconds``
    replaces the training budget when given."""
    built = BuildConfig.from_record(manifest.config, manifest.preset)
    return dataclasses.replace(
        built,
        validator=llm_validator(settings, "auto" if built.validator.kind == "llm" else "prior"),
        layout=LayoutConfig(source="scan"),
        device=settings.device,
    ).with_max_seconds(max_seconds)


def rebuild_task(
    ctx: JobContext,
    *,
    scene_id: str,
    scan_path: Path,
    scan_format: str,
    max_seconds: float | None,
    settings: Settings,
    store: ServiceStore,
    registry: SceneRegistry,
) -> dict[str, Any]:
    """Rebuild a scene with the region layout saved in its bundle (``PUT .../regions.json``):
    its scan read again, the layout in place of the scan's own, the configs it was built
    with; the new bundle swapped in."""
    from topofield.errors import InputError
    from topofield.scan.formats import open_scan
    from topofield.store import read_regions

    ctx.progress("scan", 0.0)
    bundle = store.open(scene_id)
    layout = read_regions(bundle)
    if layout is None:
        raise InputError(f"scene {scene_id} keeps no region layout to rebuild with")
    config = rebuild_config(read_manifest(bundle), settings, max_seconds)
    scan = dataclasses.replace(open_scan(scan_path, format=scan_format), regions=layout)
    ctx.check()
    res = _build_and_load(scan, scene_id, store, config, ctx.progress, registry, scan_path)
    return {**res, "regions": len(layout)}


class MapUpdates:
    """The service's map updates: one at a time per scene, on the loaded scene, with one
    :class:`~topofield.topomap.MapUpdater` per loaded scene kept between updates (its object
    candidates carry over). The update itself is :func:`topofield.update.update_scene`."""

    def __init__(self, settings: Settings, store: ServiceStore, registry: SceneRegistry) -> None:
        self.settings = settings
        self.store = store
        self.registry = registry
        self._updaters: dict[str, tuple[Scene, MapUpdater]] = {}
        self._locks: dict[str, threading.Lock] = {}
        self._next_index: dict[str, int] = {}
        self._guard = threading.Lock()

    def _lock(self, scene_id: str) -> threading.Lock:
        with self._guard:
            return self._locks.setdefault(scene_id, threading.Lock())

    def forget(self, scene_id: str) -> None:
        """Drop the updater of a scene (deleted or rebuilt)."""
        with self._guard:
            self._updaters.pop(scene_id, None)

    def _updater(self, scene: Scene, config: SceneUpdateConfig) -> MapUpdater:
        with self._guard:
            hit = self._updaters.get(scene.scene_id)
            if hit is not None and hit[0] is scene:
                return hit[1]
        updater = make_updater(scene, config, self.registry.pool)
        with self._guard:
            self._updaters[scene.scene_id] = (scene, updater)
        return updater

    def reserve_frame_indices(self, scene: Scene, count: int) -> int:
        """The first of ``count`` frame indices for an update: apart from the scan's own and
        from every earlier update's (the map counts frames by index)."""
        with self._guard:
            first = self._next_index.get(scene.scene_id, next_frame_index(scene))
            self._next_index[scene.scene_id] = first + count
        return first

    def run(
        self, ctx: JobContext, scene_id: str, frames: list[Frame], labels: dict[int, str]
    ) -> dict[str, Any]:
        """Fold ``frames`` into the map, save it into the bundle, swap it in, tell listeners."""
        config = SceneUpdateConfig(validator=llm_validator(self.settings, "auto"))
        with self._lock(scene_id):
            scene = self.registry.get(scene_id)
            updater = self._updater(scene, config)

            def stream() -> Iterator[Frame]:
                for i, f in enumerate(frames):
                    ctx.check()
                    ctx.progress("frames", 0.9 * i / max(1, len(frames)))
                    yield f

            try:
                result = update_scene(
                    self.store,
                    scene_id,
                    stream(),
                    config,
                    labels=labels,
                    scene=scene,
                    updater=updater,
                    first_index=frames[0].index if frames else None,
                    pool=self.registry.pool,
                )
            except BaseException:
                # its tracker saw frames whose map was never saved (failed, cancelled or the
                # write failed): the next update starts afresh from the saved map
                self.forget(scene_id)
                raise
            self.registry.notify("changed", scene_id, scene)
            return result.summary()


def _build_and_load(
    scan: Scan,
    scene_id: str,
    store: ServiceStore,
    config: BuildConfig,
    progress: Callable[[str, float], bool],
    registry: SceneRegistry,
    scan_path: Path,
) -> dict[str, Any]:
    """Build (a cancelled build is a cancelled job), load the new revision, and the job's
    result: what build and rebuild jobs both answer."""
    from topofield.pipeline import BuildCancelled, build_scene

    try:
        result = build_scene(scan, scene_id, store, config, progress=progress, pool=registry.pool)
    except BuildCancelled as exc:
        raise JobCancelled(str(exc)) from exc
    registry.reload(scene_id)
    return {
        "scene_id": scene_id,
        "revision": result.bundle.manifest["revision"],
        "build_seconds": read_manifest(result.bundle).build_seconds,
        "size_bytes": result.bundle.size_bytes,
        "scan": str(scan_path),
        "topomap": result.metrics.get("topomap"),
        "train": result.metrics.get("train"),
        "poses": result.metrics.get("poses"),
    }
