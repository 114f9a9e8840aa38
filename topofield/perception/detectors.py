"""Detectors (registry names ``"annotations"`` and ``"none"``): where the objects in a frame are.

:class:`AnnotationDetector` reads the scan's own instance masks (synthetic scenes, Replica,
ScanNet, Matterport3D all ship them) and labels each instance from the scan's
:class:`~topofield.scan.instances.InstanceTable`, with score 1.0. :class:`NoDetector` finds
nothing: for captures with no instance masks (ROS bags, Record3D) when no open-vocabulary
detector is installed, it builds a scene of regions only (the map has no object vertices).

Adding an open-vocabulary detector (e.g. Grounding DINO + SAM, once weights exist): write a class
with ``name``, ``min_score`` and ``detect(frame, instance_table=None) -> list[Detection]`` that
runs the model on ``frame.rgb`` for a vocabulary given to its constructor, ignores
``instance_table``, returns ``Detection(mask, bbox, label, score, instance_id=None)`` (build the
box with :func:`mask_bbox`) and drops low scores with
:func:`~topofield.perception.filter_detections`; then register a factory::

    from topofield.perception import register_detector

    register_detector("grounded-sam", lambda **kw: GroundedSam(vocabulary=kw.pop("labels"), **kw))

so that ``get_detector("grounded-sam", labels=[...], min_score=0.6, device="cuda")`` builds it.
Missing weights must raise :class:`~topofield.errors.ModelNotFoundError` (see
:func:`~topofield.perception.models.resolve_model_dir`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from topofield.errors import InputError
from topofield.perception.protocols import Detection, filter_detections

if TYPE_CHECKING:  # the scan package imports scipy; keep `import topofield.perception` light
    from topofield.scan.frame import Frame
    from topofield.scan.instances import InstanceTable

__all__ = ["AnnotationDetector", "NoDetector", "mask_bbox"]


def mask_bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Tight ``(x0, y0, x1, y1)`` box of a non-empty (H, W) bool mask, ``x1``/``y1`` exclusive."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        raise InputError("mask is empty: no box")
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


class AnnotationDetector:
    """Instance annotations as detections: one per instance id present in ``frame.instances``.

    Ids absent from the instance table, and instances with fewer than ``min_pixels`` pixels in
    the frame, are skipped. Every detection scores 1.0, so ``min_score`` (<= 1) keeps them all;
    it is honoured for uniformity with learned detectors.
    """

    name: str = "annotations"

    def __init__(
        self,
        instance_table: InstanceTable | None = None,
        *,
        min_pixels: int = 50,
        min_score: float = 0.6,
        score: float = 1.0,
        device: str = "cpu",
    ) -> None:
        """Args:
        instance_table: labels for instance ids; can also be passed to each :meth:`detect`.
        min_pixels: smallest instance, pixels in this frame, that becomes a detection.
        min_score: detections below this score are dropped (paper: 0.6 for map vertices).
        score: the score given to an annotated instance (1.0: annotations are ground truth).
        device: accepted for a uniform factory signature; unused.
        """
        if min_pixels < 1:
            raise InputError(f"min_pixels must be >= 1, got {min_pixels}")
        if not 0.0 <= min_score <= 1.0 or not 0.0 <= score <= 1.0:
            raise InputError(f"min_score and score must be in [0, 1], got {min_score}, {score}")
        self.instance_table = instance_table
        self.min_pixels = int(min_pixels)
        self.min_score = float(min_score)
        self.score = float(score)

    def detect(self, frame: Frame, instance_table: InstanceTable | None = None) -> list[Detection]:
        """Detections of ``frame``, largest mask first.

        ``instance_table`` overrides the one given at construction. Raises :class:`InputError`
        when the frame has no instance mask or no table is available.
        """
        table = instance_table if instance_table is not None else self.instance_table
        if table is None:
            raise InputError(
                "the 'annotations' detector needs the scan's instance table for labels: pass "
                "instance_table= to the detector or to detect()"
            )
        if frame.instances is None:
            raise InputError(
                f"frame {frame.name} has no instance mask; the 'annotations' detector needs a scan "
                "with instance annotations (or register an open-vocabulary detector, or choose "
                "the detector 'none' for a scene of regions only: `build --detector none`)"
            )
        inst = frame.instances
        if self.score < self.min_score:
            return []
        ids, counts = np.unique(inst, return_counts=True)
        out: list[Detection] = []
        for iid, count in zip(ids.tolist(), counts.tolist(), strict=True):
            if iid <= 0 or count < self.min_pixels:
                continue
            label = table.label(iid)
            if label is None:
                continue
            mask = inst == iid
            out.append(Detection(mask, mask_bbox(mask), label, self.score, instance_id=int(iid)))
        return filter_detections(out, self.min_score)

    def __repr__(self) -> str:
        return f"AnnotationDetector(min_pixels={self.min_pixels}, min_score={self.min_score})"


class NoDetector:
    """No detections in any frame: a scene of regions only, for scans without instance masks
    (robot bags, phone captures) when no open-vocabulary detector is registered. Chosen
    explicitly (``TargetConfig(detector="none")``, ``topofield build --detector none``), never
    as a silent fallback of ``"annotations"``."""

    name: str = "none"

    def __init__(self, *, min_score: float = 0.6, **_: object) -> None:
        """Args: ``min_score`` is kept for a uniform factory signature (nothing to filter);
        other options (``device``, ``instance_table``...) are accepted and ignored."""
        self.min_score = float(min_score)

    def detect(self, frame: Frame, instance_table: InstanceTable | None = None) -> list[Detection]:
        """Always ``[]``."""
        return []

    def __repr__(self) -> str:
        return "NoDetector()"
