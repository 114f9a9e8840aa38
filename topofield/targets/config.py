"""Configuration of LOP target processing."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from topofield.config.records import config_from_dict, config_to_dict

__all__ = ["TargetConfig"]


@dataclass
class TargetConfig:
    """How per-pixel LOP targets are computed from a scan (paper: "Target Feature Processing")."""

    mode: Literal["topofield", "clipfield"] = "topofield"
    """"topofield": layout-aware targets ("<label> in the <region>", region head, background
    pixels labelled with their region). "clipfield": the CLIP-Field baseline — semantic target
    "<label>", no region head, background without region text."""
    frame_step: int = 2
    """Every ``frame_step``-th frame is used for training; the others can be held out."""
    holdout_every: int = 2
    """Every ``holdout_every``-th of the remaining frames is held out for evaluation (0 = none)."""
    pixel_probability: float = 0.12
    """Share of each frame's valid pixels sampled as training points."""
    voxel_size: float | None = None
    """When set (metres), samples in the same voxel with the same targets are merged into one
    (mean position and weight) — the paper's "averagely counted" distilled point cloud."""
    text_encoder: str = "sbert"
    """Registry name of the sentence encoder (semantic head targets)."""
    text_encoder_options: dict[str, Any] = field(default_factory=dict)
    """Options for the text encoder (e.g. ``{"model": "/path/to/all-mpnet-base-v2"}``)."""
    image_encoder: str = "appearance"
    """Registry name of the image encoder (visual head targets): "clip" or "appearance"."""
    image_encoder_options: dict[str, Any] = field(default_factory=dict)
    """Options for the image encoder (e.g. ``{"model": "openai/clip-vit-base-patch32"}``)."""
    detector: str = "auto"
    """Registry name of the detector that yields object masks, or "auto": the scan's
    annotations when it has them, else a configured open-vocabulary model
    (``detector_options={"family": "owlv2", "model": DIR}``), else "geometric"
    (:func:`topofield.perception.choice.choose_detector`; a build records what it chose)."""
    detector_options: dict[str, Any] = field(default_factory=dict)
    """Options for the detector."""
    vocabulary: str = "default"
    """Object classes of the open-vocabulary detectors and of the geometric detector's labels:
    "default" (the shipped indoor vocabulary) or a text file, one class a line."""
    min_score: float = 0.3
    """Detections below this confidence are ignored for targets (the map uses 0.6)."""
    min_mask_pixels: int = 20
    """Detections with fewer mask pixels are ignored."""
    crop_padding: float = 0.1
    """Object crops grow by this share of the box size per side before encoding."""
    distance_decay: float = 0.5
    """c in the visual weight exp(-c * distance to camera) (metres^-1; 0.5 upstream)."""
    prompt: str = "{label} in the {region}"
    """Semantic prompt of object pixels in topofield mode."""
    seed: int = 0
    """Seed of the pixel sampling."""
    max_points: int | None = 1_500_000
    """Budget of sampled pixels a build keeps (:mod:`topofield.targets.budget`: a stratified
    reservoir per region and per object), so a build's memory is bounded by it, not by the
    scan's length; None: every sampled pixel. The default keeps every sample of the default
    synthetic apartment (150 frames at 320x240: ~0.5 M) and of scans up to ~300 frames of that
    size; each sample costs ~52 bytes while the frames are sampled."""
    min_object_points: int = 256
    """Samples every object (instance id) keeps under the budget whatever its region's share:
    an object seen in few frames is not thinned away."""

    def __post_init__(self) -> None:
        if self.mode not in ("topofield", "clipfield"):
            raise ValueError(f"mode must be 'topofield' or 'clipfield', got {self.mode!r}")
        if not 0.0 < self.pixel_probability <= 1.0:
            raise ValueError("pixel_probability must be in (0, 1]")
        if self.frame_step < 1:
            raise ValueError("frame_step must be >= 1")
        if self.voxel_size is not None and self.voxel_size <= 0:
            raise ValueError("voxel_size must be positive")
        if self.max_points is not None and self.max_points < 1:
            raise ValueError("max_points must be >= 1, or None (no budget)")
        if self.min_object_points < 0:
            raise ValueError("min_object_points must be >= 0")

    def to_dict(self) -> dict[str, Any]:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TargetConfig:
        """Unknown keys are dropped (manifests of other versions)."""
        return config_from_dict(cls, d, strict=False)
