"""Region layouts proposed from the scan itself: rooms from geometry
(:mod:`~topofield.rooms.segment`), names from what the rooms hold
(:mod:`~topofield.rooms.naming`).

```python
from topofield.rooms import LayoutConfig, propose_regions
proposal = propose_regions(scan, LayoutConfig(), text=sbert, detector=annotations)
proposal.layout.save("regions.json")   # edit it, then `topofield build SCAN --regions regions.json`
```
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from topofield.config.records import config_to_dict
from topofield.perception.protocols import Detector, ImageEncoder, TextEncoder
from topofield.rooms.naming import NamingConfig, RoomName, name_rooms, objects_by_room
from topofield.rooms.segment import (
    RoomSegmentation,
    SegmentConfig,
    mask_outline,
    propose_layout,
    segment_rooms,
    structure_grid,
    structure_grid_from_scan,
)
from topofield.scan.regions import RegionLayout
from topofield.scan.scan import Scan

__all__ = [
    "REGION_SOURCES",
    "LayoutConfig",
    "NamingConfig",
    "ProposedLayout",
    "RoomName",
    "RoomSegmentation",
    "SegmentConfig",
    "mask_outline",
    "name_rooms",
    "objects_by_room",
    "propose_layout",
    "propose_regions",
    "segment_rooms",
    "structure_grid",
    "structure_grid_from_scan",
]

REGION_SOURCES = ("default", "scan", "auto")
"""Where a build's regions come from: ``default`` the scan's layout when it has one, else
``auto``; ``scan`` the scan's (an error without one); ``auto`` proposed from the scan's depth
(a layout the scan has is set aside, and used only to evaluate the proposal)."""


@dataclass
class LayoutConfig:
    """Where a build's regions come from and how a proposed layout is made."""

    source: str = "default"
    """One of :data:`REGION_SOURCES`."""
    segment: SegmentConfig = field(default_factory=SegmentConfig)
    """Rooms from geometry."""
    naming: NamingConfig = field(default_factory=NamingConfig)
    """Room names."""

    def __post_init__(self) -> None:
        if self.source not in REGION_SOURCES:
            raise ValueError(
                f"unknown region source {self.source!r}; known: {', '.join(REGION_SOURCES)}"
            )

    def proposes(self, scan: Scan) -> bool:
        """Whether a build of ``scan`` proposes its layout."""
        return self.source == "auto" or (self.source == "default" and scan.regions is None)


@dataclass
class ProposedLayout:
    """A proposed layout with how it was made."""

    layout: RegionLayout
    names: list[RoomName]
    segmentation: RoomSegmentation


def propose_regions(
    scan: Scan,
    config: LayoutConfig | None = None,
    *,
    text: TextEncoder | None = None,
    image: ImageEncoder | None = None,
    detector: Detector | None = None,
    llm: Any | None = None,
) -> ProposedLayout:
    """Rooms of ``scan`` from its depth, named from its views, its objects and, with ``llm``
    (an :class:`~topofield.topomap.validators.LLMValidator`), an LLM; the layout's ``meta``
    records that it was proposed and with which settings."""
    cfg = config or LayoutConfig()
    seg = propose_layout(scan, config=cfg.segment)
    layout = RegionLayout(
        seg.layout.regions,
        meta={
            "proposed": True,
            "segment": config_to_dict(cfg.segment),
            "room_types": list(cfg.naming.room_types),
        },
    )
    named, names = name_rooms(
        scan,
        layout,
        text=text,
        image=image,
        detector=detector,
        config=cfg.naming,
        llm=llm,
        doors=seg.doors,
    )
    return ProposedLayout(named, names, dataclasses.replace(seg, layout=named))
