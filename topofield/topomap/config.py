"""Configuration of topometric mapping and the interface to the field it queries."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["MapConfig", "RegionOracle", "oracle_labels"]


@runtime_checkable
class RegionOracle(Protocol):
    """What mapping needs from the trained field: region scores of 3D points.

    :class:`topofield.query.SceneQuery` is one; tests use the ground-truth layout
    (:class:`topofield.evaluation.topomap.LayoutOracle`).
    """

    @property
    def region_labels(self) -> list[str]:
        """The region vocabulary; column r of :meth:`region_scores` scores ``region_labels[r]``."""
        ...

    def region_scores(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points, metres -> (N, R) scores, higher = more likely."""
        ...


def oracle_labels(
    oracle: RegionOracle, points: np.ndarray, min_margin: float = 0.0, batch: int = 65536
) -> np.ndarray:
    """Index into ``oracle.region_labels`` of each point's best region, -1 when unsure.

    A point is unsure when its best score beats the second best by no more than ``min_margin``
    (a ground-truth oracle scores points outside every region all alike).

    Args:
        points: (N, 3) world coordinates, metres.

    Returns:
        (N,) int64.
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    out = np.full(len(pts), -1, dtype=np.int64)
    n_labels = len(oracle.region_labels)
    for s in range(0, len(pts), batch):
        scores = np.asarray(oracle.region_scores(pts[s : s + batch]), dtype=np.float64)
        if scores.shape != (min(batch, len(pts) - s), n_labels):
            raise ValueError(
                f"oracle returned scores of shape {scores.shape}, expected "
                f"({min(batch, len(pts) - s)}, {n_labels})"
            )
        scores = np.nan_to_num(scores, nan=-np.inf)
        best = np.argmax(scores, axis=1)
        if n_labels > 1:
            part = np.partition(scores, -2, axis=1)
            margin = part[:, -1] - part[:, -2]
        else:
            margin = np.where(np.isfinite(scores[:, 0]), np.inf, -np.inf)
        out[s : s + batch] = np.where(margin > min_margin, best, -1)
    return out


@dataclass
class MapConfig:
    """How :func:`~topofield.topomap.build_topomap` turns a field and a scan into a map.

    Lengths in metres, world frame (z up).
    """

    # --- regions ---------------------------------------------------------------------------
    sample_height: float = 0.05
    """Height above the floor at which the free-space samples are labelled, metres. Just above
    the floor by default: a field is trained on observed surfaces, and the floor under free
    space is observed everywhere while the air at robot height (1 m) never is (a hash-grid
    field answers there from whatever shares its hash cells). Set 1.0 for robot height when
    the oracle is defined in free space (a layout, a voxel map)."""
    region_resolution: float = 0.1
    """Spacing of the free-space samples that the field labels, metres. The paper samples
    every 0.5 m; on the synthetic apartments that grid gives region boxes 0.15 IoU worse (boxes
    stop up to 0.25 m short of the walls) and finds only part of the 0.9 m doors (a door is
    under two samples wide, and shrinking free space by a robot radius erases it); 0.25 m still
    misses doors. Entrances need about 0.1 m (the default; labelling 10k-50k samples)."""
    region_box_pad: float | None = None
    """Padding of region boxes beyond the outermost sample centres; None = half a sample cell
    (the sample stands for its whole cell)."""
    label_smoothing: float = 0.5
    """Side of the window of the majority filter applied to the sample labels (0 = off); it
    removes patches of wrong labels smaller than about half the window."""
    min_label_margin: float = 0.0
    """A sample whose best region score beats the second best by no more than this is
    unlabelled."""
    regions_from_layout: bool = True
    """With a region layout (drawn, proposed or edited), one region vertex per room polygon
    (:mod:`topofield.topomap.room_vertices`; issue 27): rooms of one type stay apart. False:
    region vertices from the field's labels of the free space alone (the paper's mapping,
    also what a scene without a layout gets)."""
    layout_reach: float = 0.3
    """Free cells outside every polygon of the layout belong to the nearest room within this
    many metres through free space (polygons drawn along the middle of walls)."""
    min_region_area: float = 1.0
    """Connected pieces of one label smaller than this (m²) are noise, not region vertices."""
    min_region_fraction: float = 0.2
    """A piece of a label also needs this share of the area of the label's largest piece (two
    bedrooms both count; a wrongly labelled patch beside a room does not)."""
    core_clearance: float = 0.5
    """Region pieces keep only their cells at least this far inside them (from walls,
    furniture and other labels: their cores) and then regrow through free space, so that wrong
    labels near walls and doors (where fields err) and thin leaks through doors do not decide
    the partition; narrow pieces use 60% of their largest depth."""
    object_extent_margin: float = 0.6
    """A region box grows to cover its objects' footprints, beyond its free-space samples by
    at most this much (furniture against a wall leaves no free floor to sample beside it)."""
    extent_opening: float = 0.2
    """Radius of the morphological opening that trims protrusions from region boxes once
    objects are assigned (wrong labels leaking through a door are narrow; furniture strips the
    opening trims come back through the objects' footprints); 0 = off."""
    wall_extension: float = 1.5
    """A region box side grows towards the room's wall through cells the camera never saw (and
    furniture), by at most this much, metres: floor hidden by a low or narrow view still
    belongs to the room (:func:`~topofield.topomap.region_boxes.extend_region_boxes`); 0 = off."""
    wall_extension_share: float = 0.5
    """Share of a box side's cells whose outward run must end on a wall (not on another
    region's free space, not beyond ``wall_extension``) for the side to grow."""
    hidden_extension: float = 2.5
    """A region box also covers the unobserved and furniture cells (no walls) that the field
    labels with the region's label, connected to its cells through such cells within this many
    metres (a bed or a wardrobe that hid the floor behind it from a low camera); 0 = off."""
    wall_line_share: float = 0.3
    """A row (column) of cells beyond a region box's side in which walls cover this share of
    the box's width (height) is a wall line: unseen cells beyond it are not the region's."""
    floor_z: float | None = None
    """World z of the floor; None = estimated from the scan's points (1st percentile)."""
    region_height: float | None = None
    """Floor-to-ceiling height of region boxes; None = from the scan's points (99.5th
    percentile of z above the floor)."""
    storeys: bool = True
    """Find the scan's storeys (:func:`topofield.floors.find_floors`) and, where it has more
    than one, map each on its own (:mod:`topofield.topomap.floors_map`: a grid, rooms,
    entrances and objects per storey, floor and stairs vertices); False: one plane, as before
    floors."""

    same_room_opening: float = 0.8
    """Pieces of one label are one room (one region vertex) when the space between them, with
    furniture (occupied cells under an object) and unobserved cells counted open and walls
    (occupied cells under no object) closed, is wide enough for a disk of this radius (wider
    than a double door) within the pieces' joint extent; pieces that touch only through a
    narrow opening in walls (a door between two bedrooms) stay apart. Used when the build
    knows the walls (:func:`~topofield.topomap.build_topomap`); 0 = off."""

    same_room_arm: float = 0.25
    """Two parts of one label cut apart at a narrows are one room when the narrower part's
    largest clearance exceeds the narrows' clearance by at most this many metres: an arm of an
    L-shaped room is about as wide as where it joins the rest, a room behind a door is wider
    than the door; 0 = off."""

    # --- entrances -------------------------------------------------------------------------
    entrance_robot_radius: float = 0.15
    """Free space is shrunk by this radius before region boundaries are searched, so that two
    regions meet only where a robot can pass (doors, open boundaries), not through walls."""
    min_entrance_width: float = 0.3
    """A boundary between two regions shorter than this is noise, not an entrance."""
    entrance_merge_distance: float = 0.3
    """Boundary pieces of the same two regions closer than this form one entrance."""
    entrance_height: float = 2.1
    """Height of entrance boxes above the floor (door height)."""
    trajectory_entrances: bool = True
    """The camera's own path is evidence of entrances: where it crosses from one region vertex
    into another (between two frames at most ``trajectory_max_gap`` apart along the path, never
    through a wall) and no entrance of that pair is near, an entrance is added there."""
    trajectory_max_gap: float = 2.5
    """Longest path (metres) between the last frame in one region and the first in the next
    for the crossing to count."""
    trajectory_entrance_distance: float = 1.0
    """A crossing this close to an entrance of the same two regions confirms it (no new one)."""
    doorway_entrances: bool = True
    """With a region layout (drawn, proposed or edited), each entrance moves into its doorway:
    the gap of free cells on the boundary its two rooms' polygons share nearest to it (within
    ``doorway_reach``), not where the field's labels meet (issue 25)."""
    doorway_reach: float = 3.0
    """Farthest an entrance moves to its doorway, metres (farther: it stays)."""

    # --- objects ---------------------------------------------------------------------------
    min_detection_score: float = 0.6
    """Detections below this confidence are ignored (paper: 60%)."""
    min_observations: int = 3
    """Objects detected in fewer frames do not become vertices."""
    frame_stride: int = 1
    """Use every n-th frame for object detection."""
    max_object_depth: float = 6.0
    """Object pixels farther than this from the camera are dropped (depth noise grows)."""
    max_points_per_detection: int = 1500
    """Back-projected pixels kept per detection (evenly subsampled)."""
    min_object_points: int = 15
    """Detections with fewer valid 3D points are ignored."""
    erode_min_pixels: int = 120
    """Masks at least this large lose a one-pixel rim before back-projection (edge pixels mix
    object and background depth)."""
    box_percentile: float = 2.0
    """Per-axis percentile trimmed from each side of a detection's points (robust boxes)."""
    object_voxel: float = 0.04
    """Voxel size of the merged point set of an object."""
    max_object_voxels: int = 4000
    """Voxels kept per object (evenly subsampled beyond this)."""
    merge_distance: float = 0.1
    """A detection point lies on a tracked object when closer than this to one of its points."""
    merge_overlap: float = 0.25
    """Share of a detection's points on a tracked object (same class) to merge them."""
    merge_iou: float = 0.2
    """Or 3D box IoU with the tracked object at least this."""
    merge_containment: float = 0.6
    """Or this share of the detection's box inside the tracked object's box (partial views)."""
    merge_touching: float = 0.06
    """A track seen in fewer than ``min_observations`` frames whose points come this close to
    a track of the same class is a partial view of it and joins it (0 = off)."""

    # --- edges -----------------------------------------------------------------------------
    object_next_to: float = 0.3
    """Objects whose boxes are closer than this are "next to" each other."""
    object_near: float = 1.0
    """Objects whose boxes are closer than this are "near" each other; farther: no edge."""
    max_object_neighbors: int = 4
    """Object-object edges per object, nearest first."""
    second_region_votes: float = 0.25
    """When an object-region edge is rejected, the next region is tried if at least this share
    of the object's points fall in it."""
    validated_edge_types: tuple[str, ...] = ("object_object", "object_region")
    """Edge types sent to the edge validator; the others follow from geometry and are kept."""
    caption_objects: int = 3
    """Objects named in a region's caption."""

    def __post_init__(self) -> None:
        for name in (
            "region_resolution",
            "sample_height",
            "entrance_height",
            "object_voxel",
            "merge_distance",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"MapConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.min_observations < 1 or self.frame_stride < 1:
            raise ValueError("min_observations and frame_stride must be >= 1")
        if not 0.0 <= self.min_detection_score <= 1.0:
            raise ValueError("min_detection_score must be in [0, 1]")
        if not 0.0 <= self.box_percentile < 50.0:
            raise ValueError("box_percentile must be in [0, 50)")
