"""4×4 poses (or ``[x, y, z, qx, qy, qz, qw]``) ↔ Pose, PoseStamped and Transform.

Conversions go through robopocket_ros.geometry: matrices must be rigid, quaternions are
normalised, and NaN or (near) zero-norm quaternions raise ``GeometryError``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Transform, Vector3
from std_msgs.msg import Header

from robopocket_ros.geometry import (
    GeometryError,
    matrix_from_pose7,
    matrix_to_pose7,
    normalize_quaternion,
)
from robopocket_ros.msg_adapters.time import to_time_msg


def _pose7(pose7: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """A checked ``[x, y, z, qx, qy, qz, qw]`` with a unit quaternion."""
    p = np.asarray(pose7, dtype=np.float64)
    if p.shape != (7,):
        raise GeometryError(f'pose must be [x, y, z, qx, qy, qz, qw], got shape {p.shape}')
    if not np.all(np.isfinite(p[:3])):
        raise GeometryError(f'pose position has non-finite components: {p[:3].tolist()}')
    return np.concatenate([p[:3], normalize_quaternion(p[3:])])


def _pose_of_pose7(p: npt.NDArray[np.float64]) -> Pose:
    x, y, z, qx, qy, qz, qw = (float(v) for v in p)
    return Pose(position=Point(x=x, y=y, z=z),
                orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def pose7_to_msg(pose7: npt.ArrayLike) -> Pose:
    """A Pose of ``[x, y, z, qx, qy, qz, qw]`` (quaternion normalised)."""
    return _pose_of_pose7(_pose7(pose7))


def pose_to_msg(matrix: npt.ArrayLike) -> Pose:
    """A Pose of a rigid 4×4 matrix."""
    p = np.asarray(matrix, dtype=np.float64)
    if p.shape != (4, 4):
        raise GeometryError(f'pose matrix must be 4×4, got {p.shape}')
    return _pose_of_pose7(matrix_to_pose7(p))


def pose_stamped_to_msg(matrix: npt.ArrayLike, stamp_ns: int, frame_id: str) -> PoseStamped:
    """A PoseStamped of a 4×4 pose in ``frame_id`` at ``stamp_ns``."""
    return PoseStamped(header=Header(stamp=to_time_msg(stamp_ns), frame_id=frame_id),
                       pose=pose_to_msg(matrix))


def transform_to_msg(matrix: npt.ArrayLike) -> Transform:
    """A Transform of a rigid 4×4 matrix."""
    p = pose_to_msg(matrix)
    o, q = p.position, p.orientation
    return Transform(translation=Vector3(x=o.x, y=o.y, z=o.z), rotation=q)


def transform_from_msg(msg: Transform) -> npt.NDArray[np.float64]:
    """The 4×4 matrix of a Transform (quaternion checked as in
    :func:`robopocket_ros.wire.decode.pose_matrix_of`)."""
    t, q = msg.translation, msg.rotation
    return matrix_from_pose7([t.x, t.y, t.z, q.x, q.y, q.z, q.w])
