"""ROS 2 interoperability: the rmw_zenoh bridge (``hysense node ros2``) and the MCAP export (docs/ROS2.md)."""
