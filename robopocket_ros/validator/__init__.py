"""The validator's core, ROS-free: one device's checks (tracking, gripper, IK feasibility)
and the two-arm check of a rig."""
