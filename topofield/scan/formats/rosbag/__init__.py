"""ROS bags as scans: ROS 1 ``.bag`` files and ROS 2 bag directories (sqlite3 or MCAP), read
with the pure-Python ``rosbags`` library (no ROS install).

What is read:

- colour: ``sensor_msgs/Image`` (``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono8``) or
  ``sensor_msgs/CompressedImage`` (JPEG / PNG);
- depth: ``sensor_msgs/Image`` in ``16UC1`` / ``mono16`` (millimetres, ``depth_scale``) or
  ``32FC1`` (metres), or a ``compressedDepth`` ``CompressedImage`` (PNG of ``16UC1``, or of
  ``32FC1`` quantised as inverse depth, as ``compressed_depth_image_transport`` writes them).
  The depth must be registered to the colour camera (the ``aligned_depth_to_color`` topics);
  colour is resized to the depth's size when the two differ;
- the camera: ``sensor_msgs/CameraInfo`` (K; scaled to the depth's size). ``plumb_bob`` and
  ``rational_polynomial`` distortion is undone (both images are resampled to the same pinhole
  camera K: colour bilinearly, depth by nearest neighbour so no depth is made up across an
  edge); any other distortion model is refused with a message naming it;
- poses: the camera's frame (the images' ``header.frame_id``) in a fixed frame (``map`` by
  default, or ``odom``) through the TF tree of ``/tf`` and ``/tf_static``, interpolated at each
  depth image's stamp (translation linearly, rotation by slerp); an optional
  ``geometry_msgs/PoseStamped`` or ``nav_msgs/Odometry`` topic adds its pose as one more
  transform (``header.frame_id`` -> ``child_frame_id``, or ``pose_child_frame`` for a
  PoseStamped), so a robot that publishes odometry but no TF still works.

Conventions, converted once here: REP 103 / 105 fixed frames are metres with z up, as ours
are. A camera frame named ``*optical*`` has the ROS optical axes (z forward, x right, y down),
which are our OpenCV camera axes, so its pose is used as it is; a camera frame without
``optical`` in its name is taken to have REP 103 body axes (x forward, y left, z up) and is
rotated to optical axes (``camera_axes`` overrides the guess).

Reading is two passes over the bag: the first reads TF, camera info and only the stamps of the
image messages (the first 12 bytes of a message: its header), pairs colour with depth by stamp
(``pair_tolerance``), looks up the poses and thins the frames (``min_interval`` seconds,
``min_translation`` metres / ``min_rotation_deg`` degrees since the last kept frame, and
``max_frames``); the second decodes only the kept images and streams them into a native scan
(:class:`~topofield.scan.formats.native.NativeScanWriter`). :func:`read_rosbag` does that into
a temporary directory (removed when the scan is garbage-collected), so ``open_scan(bag)`` and
``topofield build BAG`` read a bag directly; ``topofield scan import`` writes the scan where
it is asked to.

The package, by job: :mod:`.bag` (opening a bag, its topics and messages),
:mod:`.transforms` (quaternions, the TF buffer), :mod:`.images` (image and camera messages to
pixels, metres and frames), :mod:`.importer` (the two passes, :func:`import_rosbag`,
:func:`read_rosbag`).
"""

from __future__ import annotations

from topofield.scan.formats.rosbag.bag import TopicSummary, bag_topics, is_rosbag
from topofield.scan.formats.rosbag.images import (
    Undistorter,
    camera_from_info,
    decode_color,
    decode_depth,
    ros_frame,
)
from topofield.scan.formats.rosbag.importer import (
    BagImportConfig,
    BagImportReport,
    import_rosbag,
    read_rosbag,
)
from topofield.scan.formats.rosbag.transforms import (
    BODY_TO_OPTICAL,
    TransformTree,
    matrix_to_quat,
    quat_to_matrix,
)

__all__ = [
    "BODY_TO_OPTICAL",
    "BagImportConfig",
    "BagImportReport",
    "TopicSummary",
    "TransformTree",
    "Undistorter",
    "bag_topics",
    "camera_from_info",
    "decode_color",
    "decode_depth",
    "import_rosbag",
    "is_rosbag",
    "matrix_to_quat",
    "quat_to_matrix",
    "read_rosbag",
    "ros_frame",
]
