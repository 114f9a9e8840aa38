"""The native scan folder's layout: every file and folder name of a scan directory, in one place.

```
<scan>/scan.json              {"format": "topofield-scan", "version": 1, "intrinsics": {...},
                               "depth_scale": 1000.0, "frames": ["000000", ...]}
<scan>/rgb/<f>.png            8-bit RGB (.jpg / .jpeg also read)
<scan>/depth/<f>.png          uint16, metres = value / depth_scale, 0 = missing
<scan>/poses.txt              one line per frame: 16 numbers, row-major camera-to-world
<scan>/regions.json           optional region layout (``regions.proposed.json``: a proposal)
<scan>/instances/<f>.png      optional uint16 instance ids per pixel
<scan>/instances.json         {"<id>": {"label": ...}} (synthetic scans: 3D boxes too)
```
and the ground truth a synthetic scan carries beside it (evaluation only, never read by a
build): ``entrances.json``, ``occupancy.png`` + ``occupancy.json``, ``synthetic.json``, and for a
building of several storeys ``floors.json`` (storeys, stairs, each frame's storey) and
``occupancy.floor<k>.png`` + ``.json`` (the free space of storey k >= 1).

:mod:`topofield.scan.formats.native` reads and writes this layout; the synthetic writer, the
ground truth, :mod:`topofield.scan.withhold` and the service's uploads use these names.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "DEPTH_DIR",
    "ENTRANCES_FILE",
    "FLOORS_FILE",
    "GROUND_TRUTH_FILES",
    "INSTANCES_DIR",
    "INSTANCES_FILE",
    "NATIVE_FILES",
    "OCCUPANCY_JSON_FILE",
    "OCCUPANCY_PNG_FILE",
    "POSES_FILE",
    "PROPOSED_REGIONS_FILE",
    "REGIONS_FILE",
    "RGB_DIR",
    "RGB_EXTENSIONS",
    "SCAN_FILE",
    "SYNTHETIC_FILE",
    "ScanFolder",
    "floor_occupancy_files",
]

SCAN_FILE = "scan.json"
"""The scan's metadata: format, version, intrinsics, depth scale and range, frame names."""
POSES_FILE = "poses.txt"
"""One camera-to-world pose per frame (16 numbers, row-major, OpenCV axes)."""
RGB_DIR = "rgb"
"""Colour images, ``<frame><ext>`` with ext one of :data:`RGB_EXTENSIONS`."""
RGB_EXTENSIONS: tuple[str, ...] = (".png", ".jpg", ".jpeg")
"""Colour image extensions the reader looks for, in this order."""
DEPTH_DIR = "depth"
"""Depth images, ``<frame>.png`` (uint16)."""
INSTANCES_DIR = "instances"
"""Optional instance-id images, ``<frame>.png`` (uint16, 0 = none)."""
INSTANCES_FILE = "instances.json"
"""Instance id -> label (and the 3D box and region of synthetic scans)."""
REGIONS_FILE = "regions.json"
"""The region layout (rooms as polygons)."""
PROPOSED_REGIONS_FILE = "regions.proposed.json"
"""A layout proposed from the scan (``topofield scan regions``), to edit into ``regions.json``."""
ENTRANCES_FILE = "entrances.json"
"""Ground truth: the doors and the two regions each connects."""
OCCUPANCY_PNG_FILE = "occupancy.png"
"""Ground truth: free space at robot height (the grid's image)."""
OCCUPANCY_JSON_FILE = "occupancy.json"
"""Ground truth: the occupancy image's origin, resolution and size."""
SYNTHETIC_FILE = "synthetic.json"
"""Ground truth: the generator, its version and config, a summary of the apartment."""
FLOORS_FILE = "floors.json"
"""Ground truth of a building: its storeys (heights, regions, doors), its stairs, the storey of
every frame."""


def floor_occupancy_files(floor: int) -> tuple[str, str]:
    """Ground truth: the (image, metadata) names of storey ``floor``'s occupancy grid (storey 0:
    :data:`OCCUPANCY_PNG_FILE`, :data:`OCCUPANCY_JSON_FILE`)."""
    if floor == 0:
        return (OCCUPANCY_PNG_FILE, OCCUPANCY_JSON_FILE)
    return (f"occupancy.floor{floor}.png", f"occupancy.floor{floor}.json")


GROUND_TRUTH_FILES: tuple[str, ...] = (
    ENTRANCES_FILE,
    OCCUPANCY_PNG_FILE,
    OCCUPANCY_JSON_FILE,
    SYNTHETIC_FILE,
    FLOORS_FILE,
    *floor_occupancy_files(1),
    *floor_occupancy_files(2),
)
"""The answers beside a synthetic scan that no build reads (evaluation only; the generator's
buildings have three storeys at most)."""

NATIVE_FILES: tuple[str, ...] = (
    SCAN_FILE,
    POSES_FILE,
    REGIONS_FILE,
    INSTANCES_FILE,
    *GROUND_TRUTH_FILES,
)
"""The top-level files of a native scan (besides its frames' images)."""


@dataclass(frozen=True)
class ScanFolder:
    """The paths of one native scan directory ``root``."""

    root: Path

    def path(self, name: str) -> Path:
        """A top-level file or folder of the scan (one of the names above)."""
        return self.root / name

    def rgb(self, frame: str, ext: str = ".png") -> Path:
        """The colour image of ``frame`` with extension ``ext``."""
        return self.root / RGB_DIR / f"{frame}{ext}"

    def rgb_candidates(self, frame: str) -> list[Path]:
        """Where the colour image of ``frame`` may be, in the order the reader tries them."""
        return [self.rgb(frame, ext) for ext in RGB_EXTENSIONS]

    def depth(self, frame: str) -> Path:
        """The depth image of ``frame``."""
        return self.root / DEPTH_DIR / f"{frame}.png"

    def instances(self, frame: str) -> Path:
        """The instance-id image of ``frame``."""
        return self.root / INSTANCES_DIR / f"{frame}.png"

    def frame_files(self, frame: str) -> list[Path]:
        """Every file of ``frame`` the layout allows (colour in each extension, depth,
        instances), present or not."""
        return [*self.rgb_candidates(frame), self.depth(frame), self.instances(frame)]
