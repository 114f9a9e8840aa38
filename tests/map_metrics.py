"""The topometric map's metrics every evaluation reports (``evaluate_topomap``; ``topofield eval``
under ``"topomap"``), as the tests expect them: one list for tests/topomap and the CLI's tests."""

from __future__ import annotations

MAP_METRICS = (
    "region_iou_mean",
    "entrance_recall",
    "entrance_precision",
    "object_recall",
    "object_region_edge_accuracy",
    "plan_success_rate",
    "plan_length_ratio",
)
