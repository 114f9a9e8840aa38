"""Scene bundles on disk (atomic writes, manifest, safetensors)."""

from __future__ import annotations

from topofield.store.bundle import SCHEMA_VERSION, SceneBundle, SceneStore, validate_scene_id

__all__ = ["SCHEMA_VERSION", "SceneBundle", "SceneStore", "validate_scene_id"]
