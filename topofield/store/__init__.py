"""Scene bundles on disk: the atomic store (:mod:`.bundle`) and what a scene bundle holds
(:mod:`.scene_bundle`: file names, the typed manifest, read / write / update)."""

from __future__ import annotations

from topofield.store.bundle import SCHEMA_VERSION, SceneBundle, SceneStore, validate_scene_id
from topofield.store.scene_bundle import (
    BuildRecord,
    ScanRecord,
    SceneManifest,
    SceneParts,
    read_changes,
    read_manifest,
    read_regions,
    read_scene_parts,
    write_regions,
    write_scene,
    write_topomap,
)

__all__ = [
    "SCHEMA_VERSION",
    "BuildRecord",
    "ScanRecord",
    "SceneBundle",
    "SceneManifest",
    "SceneParts",
    "SceneStore",
    "read_manifest",
    "read_scene_parts",
    "validate_scene_id",
    "write_scene",
    "read_changes",
    "write_topomap",
    "read_regions",
    "write_regions",
]
