"""Pure converters between ROS messages and numpy / robopocket_ros core types."""
