"""The service as a ROS 2 node over zenoh, in rmw_zenoh's layout (ros2/rmw_zenoh
``docs/design.md``): no ROS install, CDR and type hashes from the ``rosbags`` typestore.
The core ``topofield`` package never imports this."""

from topofield_service.ros2.bridge import Ros2Bridge, ros_name

__all__ = ["Ros2Bridge", "ros_name"]
