"""Pose composition on ``[x, y, z, qx, qy, qz, qw]`` in plain floats, for the frame path.

The bridge maps every phone frame (60 Hz per phone) with ``C · T_arkit_camera ·
T_camera_tcp`` (robopocket_ros.geometry.tcp_from_arkit_camera). On single poses numpy's
per-call overhead dominates (≈ 0.2 ms for matrix_from_pose7 + matrix_to_pose7); the same
composition on quaternions costs a few microseconds. A test keeps both in agreement.
"""

from __future__ import annotations

import math

from robopocket_ros.geometry import ARKIT_TO_WORLD, rotation_to_quaternion
from robopocket_ros.protocol import Pose7

Quat = tuple[float, float, float, float]

_C = rotation_to_quaternion(ARKIT_TO_WORLD[:3, :3])
ARKIT_TO_WORLD_QUAT: Quat = (float(_C[0]), float(_C[1]), float(_C[2]), float(_C[3]))
"""C (ARKit world axes → ROS world axes) as a quaternion (x, y, z, w)."""


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a ⊗ b`` (apply b, then a)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def rotate(q: Quat, v: tuple[float, float, float]) -> tuple[float, float, float]:
    """``q`` (unit) applied to the vector ``v``."""
    qx, qy, qz, qw = q
    vx, vy, vz = v
    # t = 2 q_vec × v; v' = v + w t + q_vec × t
    tx = 2.0 * (qy * vz - qz * vy)
    ty = 2.0 * (qz * vx - qx * vz)
    tz = 2.0 * (qx * vy - qy * vx)
    return (vx + qw * tx + (qy * tz - qz * ty),
            vy + qw * ty + (qz * tx - qx * tz),
            vz + qw * tz + (qx * ty - qy * tx))


def _unit(q: Quat) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    s = 1.0 / n if q[3] >= 0 else -1.0 / n
    return (q[0] * s, q[1] * s, q[2] * s, q[3] * s)


def compose(a: Pose7, b: Pose7) -> Pose7:
    """``a · b``: pose b given in frame a, expressed where a is (w ≥ 0, unit quaternion)."""
    qa = _unit((a[3], a[4], a[5], a[6]))
    qb = (b[3], b[4], b[5], b[6])
    px, py, pz = rotate(qa, (b[0], b[1], b[2]))
    q = _unit(quat_mul(qa, qb))
    return (a[0] + px, a[1] + py, a[2] + pz, q[0], q[1], q[2], q[3])


def arkit_to_world7(pose: Pose7) -> Pose7:
    """A pose in ARKit world → the same frame in ROS world (``C · T``)."""
    return compose((0.0, 0.0, 0.0, *ARKIT_TO_WORLD_QUAT), pose)


def tcp_from_arkit_camera7(camera_pose: Pose7, tcp_in_camera: Pose7) -> Pose7:
    """The TCP in ROS world: ``C · T_arkit_camera · T_camera_tcp``."""
    return arkit_to_world7(compose(camera_pose, tcp_in_camera))
