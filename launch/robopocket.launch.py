"""Every robopocket node with its parameter file from share/robopocket_ros/config.

    ros2 launch robopocket_ros robopocket.launch.py [data_root:=/srv/robopocket] \\
        [log_level:=info]

The same set of nodes as ``robopocket up`` (robopocket_ros.util.launcher.ALL_NODES).
"""

from __future__ import annotations

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from robopocket_ros.util.launcher import ALL_NODES, DATA_ROOT_NODES

PACKAGE = 'robopocket_ros'


def _nodes(context: LaunchContext) -> list[Node]:
    config = Path(get_package_share_directory(PACKAGE)) / 'config'
    data_root = LaunchConfiguration('data_root').perform(context)
    log_level = LaunchConfiguration('log_level').perform(context)
    actions = []
    for name in ALL_NODES:
        parameters: list[str | dict[str, str]] = [str(config / f'{name}.yaml')]
        if data_root and name in DATA_ROOT_NODES:
            parameters.append({'data_root': data_root})
        actions.append(Node(
            package=PACKAGE, executable=name, name=name, parameters=parameters,
            ros_arguments=['--log-level', log_level], output='screen', emulate_tty=True,
        ))
    return actions


def generate_launch_description() -> LaunchDescription:
    """The launch description ``ros2 launch`` calls."""
    return LaunchDescription([
        DeclareLaunchArgument('data_root', default_value='',
                              description='override data_root of dataset_writer and trainer'),
        DeclareLaunchArgument('log_level', default_value='info',
                              description='ROS log level of every node'),
        OpaqueFunction(function=_nodes),
    ])
