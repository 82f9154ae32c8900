"""The topics between a policy runner and its arm (defaults of both nodes' ``topics.*``)."""

from __future__ import annotations

from dataclasses import dataclass

from robopocket_ros.util.config_meta import setting


@dataclass(frozen=True)
class RobotTopics:
    """Topic names of the arm side; ros2_control's joint_trajectory_controller conventions."""

    command: str = setting('/joint_trajectory_controller/joint_trajectory',
                           'arm command: trajectory_msgs/JointTrajectory')
    gripper_command: str = setting('/gripper_controller/joint_trajectory',
                                   'gripper command: trajectory_msgs/JointTrajectory of the '
                                   'gripper joint')
    joint_states: str = setting('/joint_states', 'sensor_msgs/JointState of the arm joints')
    gripper_state: str = setting('/joint_states', 'sensor_msgs/JointState holding the '
                                 'gripper joint')
    image: str = setting('/wrist/camera/image/compressed',
                         'wrist camera: sensor_msgs/CompressedImage (JPEG)')
    camera_info: str = setting('/wrist/camera/camera_info',
                               'wrist camera: sensor_msgs/CameraInfo (latched)')
    extras_prefix: str = setting('/wrist/extras/', "extras stream <name> of a policy is "
                                 'on <extras_prefix><name> (stamped JointState)')
    enable: str = setting('/policy_runner/enable', 'std_msgs/Bool deadman: true to move')
