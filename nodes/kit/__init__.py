"""What the node programs share: parameters, QoS, the main() pattern, the ROS graph, logs."""
