"""The bodies of the service's jobs: building a scene and updating its map with new frames.

Both run on job worker threads (:mod:`topofield_service.jobs`) and report progress through
the :class:`~topofield_service.jobs.JobContext`; neither touches the event loop.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from pathlib import Path
from typing import Any

from topofield.scan import Frame, InstanceInfo, InstanceTable
from topofield.scene import Scene
from topofield_client.models import BuildOptions, SyntheticSpec
from topofield_service.jobs import JobCancelled, JobContext
from topofield_service.registry import SceneRegistry, ServiceStore
from topofield_service.settings import Settings

__all__ = ["MapUpdates", "build_task", "synthetic_scan_dir"]

log = logging.getLogger(__name__)

SCANS_DIR = "scans"
"""Folder of the store where generated scans are kept (also a reserved scene id)."""


def synthetic_scan_dir(store_root: Path, scene_id: str) -> Path:
    """Where the synthetic scan of ``scene_id`` is written."""
    return Path(store_root) / SCANS_DIR / scene_id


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
    from topofield.pipeline import BuildCancelled, BuildConfig, build_scene
    from topofield.scan.formats import open_scan
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
    from topofield.targets.config import TargetConfig

    share = 0.0
    if synthetic is not None:
        share = 0.1
        ctx.progress("scan", 0.0)
        cfg = SyntheticConfig(
            seed=synthetic.seed,
            rooms=synthetic.rooms,
            frames=synthetic.frames,
            width=synthetic.width,
            height=synthetic.height,
        )
        scan_path = write_synthetic_scan(synthetic_scan_dir(store.root, scene_id), cfg)
        ctx.check()
    assert scan_path is not None
    scan = open_scan(scan_path, format=options.scan_format)
    overrides: dict[str, Any] = {}
    if options.max_seconds is not None:
        overrides["max_seconds"] = options.max_seconds
    config = BuildConfig(
        preset=options.preset,
        targets=TargetConfig(mode=options.mode),
        field_overrides=overrides,
        validator=options.validator,
        llm_url=settings.llm_url,
        llm_model=settings.llm_model,
        llm_api_key=settings.llm_api_key.get_secret_value() if settings.llm_api_key else None,
        evaluate=options.evaluate,
        device=settings.device,
    )

    def progress(stage: str, fraction: float) -> bool:
        return ctx.progress(stage, share + (1.0 - share) * fraction)

    try:
        result = build_scene(scan, scene_id, store, config, progress, pool=registry.pool)
    except BuildCancelled as exc:
        raise JobCancelled(str(exc)) from exc
    registry.reload(scene_id)
    m = result.bundle.manifest
    return {
        "scene_id": scene_id,
        "revision": m["revision"],
        "build_seconds": m.get("build_seconds"),
        "size_bytes": result.bundle.size_bytes,
        "scan": str(scan_path),
        "topomap": result.metrics.get("topomap"),
        "train": result.metrics.get("train"),
    }


class MapUpdates:
    """One :class:`~topofield.topomap.MapUpdater` per loaded scene (its object candidates
    carry over between updates), and the update itself, copy-on-write: the new map is built on
    a copy, saved into the bundle, then swapped in, so readers always see a whole map."""

    def __init__(self, settings: Settings, store: ServiceStore, registry: SceneRegistry) -> None:
        self.settings = settings
        self.store = store
        self.registry = registry
        self._updaters: dict[str, tuple[Scene, Any]] = {}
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

    def _validator(self, scene: Scene) -> Any:
        from topofield.topomap.validators import LLMValidator, PriorValidator

        prior = PriorValidator(scene.query.text_encoder)
        s = self.settings
        if s.llm_url and s.llm_model:
            key = s.llm_api_key.get_secret_value() if s.llm_api_key else None
            return LLMValidator(s.llm_url, s.llm_model, api_key=key, fallback=prior)
        return prior

    def _updater(self, scene: Scene) -> Any:
        from topofield.topomap.updating import MapUpdater, UpdateConfig

        with self._guard:
            hit = self._updaters.get(scene.scene_id)
            if hit is not None and hit[0] is scene:
                return hit[1]
        known = {f.name for f in dataclasses.fields(UpdateConfig)}
        saved = scene.manifest.get("config", {}).get("map", {})
        opts = {k: tuple(v) if isinstance(v, list) else v for k, v in saved.items() if k in known}
        config = UpdateConfig(**opts)
        detector = self.registry.pool.detector("annotations", {}, config.min_detection_score)
        updater = MapUpdater(scene.topomap, scene.query, detector, config, self._validator(scene))
        with self._guard:
            self._updaters[scene.scene_id] = (scene, updater)
        return updater

    def reserve_frame_indices(self, scene: Scene, count: int) -> int:
        """The first of ``count`` frame indices for an update: apart from the scan's own and
        from every earlier update's (the map counts frames by index)."""
        tm = scene.topomap
        with self._guard:
            first = self._next_index.get(
                scene.scene_id, 1_000_000 + (tm.meta.frames_seen if tm is not None else 0)
            )
            self._next_index[scene.scene_id] = first + count
        return first

    def run(
        self, ctx: JobContext, scene_id: str, frames: list[Frame], labels: dict[int, str]
    ) -> dict[str, Any]:
        """Fold ``frames`` into the map, save it into the bundle, swap it in, tell listeners."""
        from topofield.topomap.schema import TopoMap

        with self._lock(scene_id):
            scene = self.registry.get(scene_id)
            if scene.topomap is None:
                raise ValueError(f"scene {scene_id} has no topometric map to update")
            updater = self._updater(scene)
            with scene.lock:
                working = TopoMap.from_dict(scene.topomap.to_dict())
            updater.topomap = working
            updater.instance_table = InstanceTable(
                {i: InstanceInfo(id=i, label=lab) for i, lab in labels.items()}
            )

            def stream() -> Any:
                for i, f in enumerate(frames):
                    ctx.check()
                    ctx.progress("frames", 0.9 * i / max(1, len(frames)))
                    yield f

            try:
                report = updater.add_frames(stream())
                ctx.check()
                ctx.progress("write", 0.95)
                bundle = self.store.update_files(
                    scene_id,
                    {"topomap.json": working.to_json().encode()},
                    {"map_revision": working.meta.revision},
                )
            except BaseException:
                # its tracker saw frames whose map was never saved (failed, cancelled or the
                # write failed): the next update starts afresh from the saved map
                self.forget(scene_id)
                raise
            with scene.lock:
                scene.topomap = working
                scene.bundle = bundle
            self.registry.notify("changed", scene_id, scene)
            return {
                "scene_id": scene_id,
                "revision": bundle.manifest["revision"],
                "map_revision": report.revision,
                "frames": report.frames,
                "new_vertices": report.new_vertices,
                "observed_vertices": {str(k): v for k, v in report.observed_vertices.items()},
                "grown_regions": [int(k) for k in report.grown_regions],
                "edges_added": report.edges_added,
                "edges_removed": report.edges_removed,
                "revalidated": report.revalidated,
                "pending_candidates": report.pending_candidates,
                "changed": report.changed,
            }
