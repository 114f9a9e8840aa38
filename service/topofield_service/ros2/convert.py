"""Our scene <-> ROS 2 messages (the rosbags typestore's message objects).

- The occupancy grid as Nav2's map server publishes it (``nav2_map_server/src/map_io.cpp``):
  ``info.resolution`` metres per cell, ``info.origin`` the pose of the lower corner of cell
  (0, 0), ``data`` row-major from that corner (row 0 = lowest y), 0 free, 100 occupied,
  -1 unknown. Our grid's ``cells[iy, ix]`` is laid out the same way, so it is copied as is.
  A building's storeys each have their grid, its origin at the storey's floor height.
- The topometric map as a MarkerArray for RViz: one ``CUBE`` per region (``regions``), object
  (``objects``), entrance (``entrances``) and flight of stairs (``stairs``) with the vertex
  id as the marker id, one ``LINE_LIST`` of the edges (``edges``; a building's floor-region
  edges left out: each storey's box holds its rooms), one ``TEXT_VIEW_FACING`` label per region and object
  (``labels``), after a ``DELETEALL`` so markers of removed vertices disappear.
- Poses in: ``geometry_msgs/PoseStamped`` and ``nav_msgs/Odometry`` -> (frame id, stamp, x, y, z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from topofield.scan.occupancy import FREE, OCCUPIED, OccupancyGrid
from topofield.topomap.schema import TopoMap
from topofield_service.ros2.types import make

__all__ = [
    "RosPose",
    "marker_array",
    "occupancy_grid",
    "path",
    "pose_stamped",
    "read_pose",
    "stamp_of",
    "string",
]

_COLORS = {
    "regions": (0.2, 0.5, 1.0, 0.15),
    "objects": (1.0, 0.55, 0.1, 0.6),
    "entrances": (0.1, 0.85, 0.3, 0.8),
    "stairs": (0.48, 0.24, 0.72, 0.5),
    "edges": (0.9, 0.9, 0.9, 0.8),
    "labels": (1.0, 1.0, 1.0, 1.0),
}


def stamp_of(seconds: float) -> Any:
    """builtin_interfaces/Time of a UNIX time in seconds."""
    sec = math.floor(seconds)
    return make("builtin_interfaces/msg/Time", sec=int(sec), nanosec=int((seconds - sec) * 1e9))


def _header(frame_id: str, stamp: float) -> Any:
    return make("std_msgs/msg/Header", stamp=stamp_of(stamp), frame_id=frame_id)


def _pose(x: float, y: float, z: float) -> Any:
    return make(
        "geometry_msgs/msg/Pose",
        position=make("geometry_msgs/msg/Point", x=float(x), y=float(y), z=float(z)),
        orientation=make("geometry_msgs/msg/Quaternion", w=1.0),
    )


def occupancy_grid(grid: OccupancyGrid, frame_id: str, stamp: float, z: float = 0.0) -> Any:
    """``nav_msgs/OccupancyGrid`` of our grid (Nav2's conventions, module docstring); ``z``:
    the height of its origin (a building's storey: its floor height)."""
    h, w = grid.shape
    data = np.full((h, w), -1, dtype=np.int8)
    data[grid.cells == FREE] = 0
    data[grid.cells == OCCUPIED] = 100
    info = make(
        "nav_msgs/msg/MapMetaData",
        map_load_time=stamp_of(stamp),
        resolution=float(grid.resolution),
        width=w,
        height=h,
        origin=_pose(grid.origin[0], grid.origin[1], float(z)),
    )
    return make(
        "nav_msgs/msg/OccupancyGrid",
        header=_header(frame_id, stamp),
        info=info,
        data=data.reshape(-1),
    )


def _marker(ns: str, mid: int, kind: int, frame_id: str, stamp: float, **fields: Any) -> Any:
    r, g, b, a = _COLORS.get(ns, (1.0, 1.0, 1.0, 1.0))
    return make(
        "visualization_msgs/msg/Marker",
        header=_header(frame_id, stamp),
        ns=ns,
        id=int(mid),
        type=kind,
        action=0,  # ADD
        color=make("std_msgs/msg/ColorRGBA", r=r, g=g, b=b, a=a),
        **fields,
    )


CUBE, LINE_LIST, TEXT_VIEW_FACING, DELETEALL = 1, 5, 9, 3


def marker_array(tm: TopoMap, frame_id: str, stamp: float) -> Any:
    """``visualization_msgs/MarkerArray`` of the map (module docstring)."""
    markers = [
        make("visualization_msgs/msg/Marker", header=_header(frame_id, stamp), action=DELETEALL)
    ]
    vertices = tm.vertices
    for ns, group in (
        ("regions", tm.regions()),
        ("objects", tm.objects()),
        ("entrances", tm.entrances()),
        ("stairs", tm.stairs()),
    ):
        for v in group:
            ex = [max(float(e), 0.01) for e in v.bbox_extent]
            markers.append(
                _marker(
                    ns,
                    v.id,
                    CUBE,
                    frame_id,
                    stamp,
                    pose=_pose(*v.bbox_center),
                    scale=make("geometry_msgs/msg/Vector3", x=ex[0], y=ex[1], z=ex[2]),
                    text=v.display_name,
                )
            )
    points = []
    for e in tm.edges:
        if e.edge_type == "floor_region":
            continue  # a storey's box holds its rooms: no line from its middle to each
        for vid in (e.start_node, e.end_node):
            c = vertices[vid].bbox_center
            points.append(
                make("geometry_msgs/msg/Point", x=float(c[0]), y=float(c[1]), z=float(c[2]))
            )
    if points:
        markers.append(
            _marker(
                "edges",
                0,
                LINE_LIST,
                frame_id,
                stamp,
                pose=_pose(0.0, 0.0, 0.0),
                scale=make("geometry_msgs/msg/Vector3", x=0.03),
                points=points,
            )
        )
    for v in [*tm.regions(), *tm.objects()]:
        x, y, z = v.bbox_center
        top = z + float(v.bbox_extent[2]) / 2 + 0.15
        markers.append(
            _marker(
                "labels",
                v.id,
                TEXT_VIEW_FACING,
                frame_id,
                stamp,
                pose=_pose(x, y, top),
                scale=make("geometry_msgs/msg/Vector3", z=0.25),
                text=v.class_name,
            )
        )
    return make("visualization_msgs/msg/MarkerArray", markers=markers)


def string(text: str) -> Any:
    return make("std_msgs/msg/String", data=text)


def pose_stamped(x: float, y: float, z: float, frame_id: str, stamp: float) -> Any:
    return make(
        "geometry_msgs/msg/PoseStamped", header=_header(frame_id, stamp), pose=_pose(x, y, z)
    )


def path(waypoints: list[tuple[float, float, float]], frame_id: str, stamp: float) -> Any:
    """``nav_msgs/Path`` through the waypoints (identity orientations)."""
    return make(
        "nav_msgs/msg/Path",
        header=_header(frame_id, stamp),
        poses=[pose_stamped(x, y, z, frame_id, stamp) for x, y, z in waypoints],
    )


@dataclass(frozen=True)
class RosPose:
    """What a pose message says, unchecked."""

    frame_id: str
    stamp: float
    """Seconds (header stamp)."""
    position: tuple[float, float, float]


def read_pose(msg: Any) -> RosPose:
    """A PoseStamped's or an Odometry's frame, stamp and position."""
    header = msg.header
    pose = msg.pose.pose if hasattr(msg.pose, "covariance") else msg.pose
    p = pose.position
    return RosPose(
        frame_id=str(header.frame_id),
        stamp=float(header.stamp.sec) + float(header.stamp.nanosec) * 1e-9,
        position=(float(p.x), float(p.y), float(p.z)),
    )
