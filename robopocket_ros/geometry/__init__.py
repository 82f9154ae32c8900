"""Poses, rotations and the ARKit ↔ ROS frame conventions (docs/design.md, Frames).

Poses are 4×4 homogeneous matrices (``float64``) inside the core; at boundaries they are
``[x, y, z, qx, qy, qz, qw]``. Batched functions take ``(..., 4, 4)`` arrays.
"""

from robopocket_ros.geometry.errors import GeometryError
from robopocket_ros.geometry.frames import (
    ARKIT_CAMERA_TO_OPTICAL,
    ARKIT_TO_WORLD,
    arkit_camera_to_world_optical,
    arkit_to_world,
    optical_in_tcp,
    tcp_from_arkit_camera,
    world_to_arkit,
)
from robopocket_ros.geometry.poses import (
    check_matrix,
    invert,
    matrix_from_pose7,
    matrix_to_pose7,
    normalize_quaternion,
    quaternion_to_matrix,
    relative,
    rotation_to_quaternion,
)
from robopocket_ros.geometry.rotations import (
    matrix_from_rot6d,
    pose9_from_matrix,
    pose9_to_matrix,
    rot6d_from_matrix,
    rotation_angle,
    rotation_exp,
    rotation_log,
)

__all__ = [
    'ARKIT_CAMERA_TO_OPTICAL',
    'ARKIT_TO_WORLD',
    'GeometryError',
    'arkit_camera_to_world_optical',
    'arkit_to_world',
    'check_matrix',
    'invert',
    'matrix_from_pose7',
    'matrix_from_rot6d',
    'matrix_to_pose7',
    'normalize_quaternion',
    'optical_in_tcp',
    'pose9_from_matrix',
    'pose9_to_matrix',
    'quaternion_to_matrix',
    'relative',
    'rot6d_from_matrix',
    'rotation_angle',
    'rotation_exp',
    'rotation_log',
    'rotation_to_quaternion',
    'tcp_from_arkit_camera',
    'world_to_arkit',
]
