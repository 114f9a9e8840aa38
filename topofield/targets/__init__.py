"""LOP target feature processing (paper: "Target Feature Processing")."""

from __future__ import annotations

from topofield.targets.types import Head, HeadTargets, LOPTargets

__all__ = ["Head", "HeadTargets", "LOPTargets"]
