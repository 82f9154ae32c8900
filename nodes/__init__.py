"""rclpy nodes: parameters, QoS, topics and executors wired to the robopocket_ros core."""
