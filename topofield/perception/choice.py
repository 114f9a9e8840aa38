"""The build's default detector, ``"auto"``: the best one available for a scan.

1. ``annotations`` when the scan carries instance masks and labels (synthetic, Replica,
   ScanNet, Matterport3D);
2. else the configured open-vocabulary model (``detector_options={"family": "owlv2",
   "model": DIR}``; ``family`` one of ``owlv2``, ``owlvit``, ``grounding-dino``, ``model`` a
   checkpoint directory or a hub id in the local cache), when its files are on disk;
3. else ``geometric`` (weight-free, class-agnostic; labelled by the image encoder when it
   embeds text).

The choice and why it was made are recorded in the scene's manifest (``encoders.detector`` and
``metrics.detector``), so ``GET /v1/scenes/{id}`` shows which detector ran.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from topofield.errors import InputError, ModelNotFoundError

if TYPE_CHECKING:
    from topofield.scan.scan import Scan

__all__ = ["AUTO", "OPEN_VOCABULARY", "DetectorChoice", "choose_detector", "scan_has_annotations"]

log = logging.getLogger(__name__)

AUTO = "auto"
"""The detector name that asks for the best available one."""

OPEN_VOCABULARY = ("owlv2", "owlvit", "grounding-dino")
"""Registry names of the open-vocabulary detectors."""


@dataclass(frozen=True)
class DetectorChoice:
    """A registry name and options, and why they were chosen."""

    name: str
    options: dict[str, Any] = field(default_factory=dict)
    requested: str = AUTO
    reason: str = ""

    def record(self) -> dict[str, Any]:
        """For the manifest."""
        return {"requested": self.requested, "chosen": self.name, "reason": self.reason}


def scan_has_annotations(scan: Scan) -> bool:
    """Whether the scan has instance labels and its first frame an instance mask."""
    if len(scan) == 0 or len(scan.instance_table) == 0:
        return False
    return scan[0].instances is not None


def choose_detector(
    scan: Scan, name: str = AUTO, options: dict[str, Any] | None = None
) -> DetectorChoice:
    """Resolve ``name`` for ``scan``: ``"auto"`` as in the module docstring, any other name
    as given (its ``options`` unchanged)."""
    options = dict(options or {})
    if name != AUTO:
        return DetectorChoice(name, options, requested=name, reason="asked for")
    if scan_has_annotations(scan):
        return DetectorChoice("annotations", {}, reason="the scan has instance masks")
    family = options.pop("family", None)
    if family is not None:
        if family not in OPEN_VOCABULARY:
            raise InputError(
                f"detector family {family!r} is not an open-vocabulary detector; known: "
                f"{', '.join(OPEN_VOCABULARY)}"
            )
        from topofield.perception.models import resolve_model_dir
        from topofield.perception.openvocab import DEFAULT_MODELS

        model = options.get("model") or DEFAULT_MODELS[family]
        try:
            resolve_model_dir(model, what=f"{family} model", cache_dir=options.get("cache_dir"))
        except ModelNotFoundError as exc:
            log.warning("open-vocabulary detector not available, using geometric: %s", exc)
            return DetectorChoice(
                "geometric",
                {},
                reason=f"no instance masks; the configured {family} model is missing ({exc})",
            )
        return DetectorChoice(
            family, options, reason=f"no instance masks; the configured {family} model {model}"
        )
    return DetectorChoice(
        "geometric", {}, reason="no instance masks and no open-vocabulary model configured"
    )
