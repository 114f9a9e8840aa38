"""The synthetic apartment: a procedural multi-room flat, rendered as a posed RGB-D scan.

The project's embedded default scene. A floor plan of 4-8 axis-aligned rooms (distinct room
types, doors forming a connected graph) is furnished from an editable plausibility table
(:mod:`~topofield.scan.synthetic.plausibility`), styled from editable looks
(:mod:`~topofield.scan.synthetic.looks`), and ray-cast along a camera tour through every room.
Ground truth (regions, instance boxes, entrances, occupancy) comes straight from the geometry.
``SyntheticConfig(floors=2|3)`` stacks storeys into a building joined by stairs
(:mod:`~topofield.scan.synthetic.building`), with ``floors.json`` beside the scan.

```python
from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
write_synthetic_scan(Path("scans/apartment"), SyntheticConfig(seed=0))
```
"""

from __future__ import annotations

from topofield.scan.synthetic.apartment import Apartment, generate_apartment
from topofield.scan.synthetic.building import (
    BuildingWalk,
    generate_building,
    plan_building_trajectory,
)
from topofield.scan.synthetic.config import SyntheticConfig
from topofield.scan.synthetic.floorplan import Door, Room, Stairs, Wall
from topofield.scan.synthetic.furnish import SceneObject
from topofield.scan.synthetic.plausibility import CORE_ROOMS, FURNITURE, ROOM_TYPES, shared_classes
from topofield.scan.synthetic.render import Renderer, camera_intrinsics, render_frames
from topofield.scan.synthetic.trajectory import camera_pose, plan_trajectory
from topofield.scan.synthetic.write import SyntheticTimings, write_synthetic_scan

__all__ = [
    "CORE_ROOMS",
    "FURNITURE",
    "ROOM_TYPES",
    "Apartment",
    "BuildingWalk",
    "Door",
    "Renderer",
    "Room",
    "SceneObject",
    "Stairs",
    "SyntheticConfig",
    "SyntheticTimings",
    "Wall",
    "camera_intrinsics",
    "camera_pose",
    "generate_apartment",
    "generate_building",
    "plan_building_trajectory",
    "plan_trajectory",
    "render_frames",
    "shared_classes",
    "write_synthetic_scan",
]
