"""LOP target feature processing (paper: "Target Feature Processing")."""

from __future__ import annotations

from typing import Any

from topofield.targets.config import TargetConfig
from topofield.targets.types import Head, HeadTargets, LOPTargets

__all__ = [
    "Encoders",
    "Head",
    "HeadTargets",
    "LOPTargets",
    "TargetConfig",
    "build_targets",
    "load_targets",
    "save_targets",
]


def __getattr__(name: str) -> Any:  # the builder imports perception (heavy); load it on first use
    if name in ("Encoders", "build_targets"):
        from topofield.targets import build

        return getattr(build, name)
    if name in ("load_targets", "save_targets"):
        from topofield.targets import io

        return getattr(io, name)
    raise AttributeError(name)
