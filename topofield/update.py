"""Updating a built scene with new posed RGB-D frames (paper, "Updating"): the field is not
retrained; the map's objects, region extents and edges follow the new observations.

``update_scene`` folds frames into the scene's map, writes the map into a new revision of the
bundle and returns what changed. ``topofield update SCENE FRAMES_DIR`` and the service's frames
job call it. The map is updated on a copy and swapped in only once it is saved, so readers of a
loaded :class:`~topofield.scene.Scene` always see a whole map.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from topofield.config.records import config_from_dict
from topofield.perception.pool import DEFAULT_POOL, EncoderPool
from topofield.scan.frame import Frame
from topofield.scan.instances import InstanceInfo, InstanceTable
from topofield.scene import Scene
from topofield.store import SceneBundle, SceneStore, write_topomap
from topofield.topomap.schema import TopoMap
from topofield.topomap.updating import MapUpdater, UpdateConfig, UpdateReport
from topofield.topomap.validators import ValidatorConfig, build_validator

__all__ = [
    "FIRST_UPDATE_FRAME",
    "SceneUpdateConfig",
    "SceneUpdateResult",
    "make_updater",
    "next_frame_index",
    "update_scene",
]

FIRST_UPDATE_FRAME = 1_000_000
"""Frame indices of updates start here (apart from the scan's own: the map counts frames by
index)."""


@dataclass
class SceneUpdateConfig:
    """How a scene's map is updated."""

    map: dict[str, Any] | None = None
    """Overrides of :class:`~topofield.topomap.updating.UpdateConfig` fields on top of the
    scene's own map config (e.g. ``{"min_new_observations": 2}``)."""
    validator: ValidatorConfig = field(default_factory=ValidatorConfig)
    """Edge validator of new and re-validated edges."""
    detector: str = "annotations"
    """Detector of objects in the new frames (``annotations``: their instance masks)."""
    device: str = "cpu"
    """Torch device the scene is loaded on (when ``update_scene`` loads it)."""


@dataclass
class SceneUpdateResult:
    """What :func:`update_scene` did."""

    scene: Scene
    """The scene, now holding the updated map and bundle."""
    bundle: SceneBundle
    """The bundle revision that holds the updated map."""
    report: UpdateReport
    """What changed in the map."""
    updater: MapUpdater
    """The updater; pass it to the next call to carry its object candidates over."""

    def summary(self) -> dict[str, Any]:
        """The JSON summary (the service's job result, ``topofield update --json``)."""
        r = self.report
        return {
            "scene_id": self.scene.scene_id,
            "revision": self.bundle.manifest["revision"],
            "map_revision": r.revision,
            "frames": r.frames,
            "new_vertices": r.new_vertices,
            "observed_vertices": {str(k): v for k, v in r.observed_vertices.items()},
            "grown_regions": [int(k) for k in r.grown_regions],
            "edges_added": r.edges_added,
            "edges_removed": r.edges_removed,
            "revalidated": r.revalidated,
            "pending_candidates": r.pending_candidates,
            "changed": r.changed,
        }


def make_updater(
    scene: Scene, config: SceneUpdateConfig | None = None, pool: EncoderPool | None = None
) -> MapUpdater:
    """A :class:`MapUpdater` of the scene's map with the scene's own map config (plus the
    config's overrides), detector and validator; a building's updater works storey by storey
    (the scene's floors)."""
    config = config or SceneUpdateConfig()
    pool = pool or DEFAULT_POOL
    if scene.topomap is None:
        raise ValueError(f"scene {scene.scene_id} has no topometric map to update")
    saved = dict(scene.manifest.config.map)
    saved.update(config.map or {})
    update_config = config_from_dict(UpdateConfig, saved, strict=False)
    detector = pool.detector(config.detector, {}, update_config.min_detection_score)
    validator = build_validator(config.validator, scene.query.text_encoder)
    return MapUpdater(
        scene.topomap, scene.query, detector, update_config, validator, floors=scene.floors
    )


def next_frame_index(scene: Scene) -> int:
    """The first frame index of the next update of ``scene``'s map."""
    seen = scene.topomap.meta.frames_seen if scene.topomap is not None else 0
    return FIRST_UPDATE_FRAME + seen


def update_scene(
    store: SceneStore,
    scene_id: str,
    frames: Iterable[Frame],
    config: SceneUpdateConfig | None = None,
    *,
    labels: Mapping[int, str] | InstanceTable | None = None,
    scene: Scene | None = None,
    updater: MapUpdater | None = None,
    first_index: int | None = None,
    progress: Callable[[int], None] | None = None,
    pool: EncoderPool | None = None,
) -> SceneUpdateResult:
    """Fold ``frames`` into the scene's map and save it as a new bundle revision.

    Args:
        store: the scene store.
        scene_id: the scene to update.
        frames: posed RGB-D frames (world frame, OpenCV camera axes), read one at a time.
        config: detector, validator and map options (default: the scene's own).
        labels: instance id -> label of the frames' instance masks (the annotation detector).
        scene: the loaded scene (default: loaded from ``store``); its map and bundle are
            swapped for the updated ones.
        updater: the updater of an earlier call on this scene (keeps its object candidates);
            None starts afresh from the saved map.
        first_index: index of the first frame (default: after every frame the map has seen).
        progress: called with the number of frames done after each frame.
        pool: the encoders (default: the process-wide pool).
    """
    config = config or SceneUpdateConfig()
    scene = scene or Scene.load(store, scene_id, device=config.device, pool=pool)
    updater = updater or make_updater(scene, config, pool)
    if scene.topomap is None:
        raise ValueError(f"scene {scene_id} has no topometric map to update")
    with scene.lock:
        working = TopoMap.from_dict(scene.topomap.to_dict())
    updater.topomap = working
    if labels is not None:
        updater.instance_table = (
            labels
            if isinstance(labels, InstanceTable)
            else InstanceTable({i: InstanceInfo(id=i, label=lab) for i, lab in labels.items()})
        )
    start = next_frame_index(scene) if first_index is None else first_index

    def numbered() -> Iterator[Frame]:
        for i, frame in enumerate(frames):
            yield dataclasses.replace(frame, index=start + i)
            if progress is not None:
                progress(i + 1)

    report = updater.add_frames(numbered())
    bundle = write_topomap(store, scene_id, working, previous=scene.topomap)
    scene.replace_map(working, bundle)
    return SceneUpdateResult(scene, bundle, report, updater)
