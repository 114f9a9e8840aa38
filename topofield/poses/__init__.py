"""Global pose consistency and pose refinement (issue 29).

``consistency.py``: revisits (frames whose views overlap but are far apart in time), the depth of
the two registered, their disagreement (``scan check``, the build's input check).
``refine.py``: consecutive-frame registration plus loop closures from the revisits as a pose graph,
optimised globally (``topofield build --refine-poses``, ``topofield scan refine``).

Registration is small_gicp's (GICP, Koide et al. 2024); the pose graph is GTSAM's
(Levenberg-Marquardt over ``BetweenFactorPose3``, robust Cauchy loop closures). Both come with the
optional extra ``topofield[poses]``; without it these raise one :class:`MissingExtraError`.
"""

from __future__ import annotations

from topofield.poses.consistency import (
    DRIFT_THRESHOLD_M,
    ConsistencyReport,
    Revisit,
    measure_consistency,
)
from topofield.poses.refine import RefineConfig, RefineReport, refine_poses, with_poses
from topofield.poses.registration import MissingExtraError, require_extra

__all__ = [
    "DRIFT_THRESHOLD_M",
    "ConsistencyReport",
    "MissingExtraError",
    "RefineConfig",
    "RefineReport",
    "Revisit",
    "measure_consistency",
    "refine_poses",
    "require_extra",
    "with_poses",
]
