"""RoboPocket core: ROS-free algorithms (protocol, geometry, kinematics, dataset, policy, sim)."""

__version__ = '0.1.0'
