"""4×4 poses and PoseStamped ↔ geometry_msgs/TransformStamped (TF and the camera extrinsic).

A TransformStamped from ``parent`` to ``child`` carries the pose of ``child`` in ``parent``
(``header.frame_id`` = parent, ``child_frame_id`` = child), as tf2 defines it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from geometry_msgs.msg import PoseStamped, Transform, TransformStamped, Vector3
from std_msgs.msg import Header

from robopocket_ros.msg_adapters.pose import transform_from_msg, transform_to_msg
from robopocket_ros.msg_adapters.time import to_time_msg
from robopocket_ros.wire.decode import stamp_of


def transform_stamped_to_msg(matrix: npt.ArrayLike, stamp_ns: int, parent: str,
                             child: str) -> TransformStamped:
    """The TransformStamped ``parent → child`` of ``child``'s 4×4 pose in ``parent``."""
    return TransformStamped(header=Header(stamp=to_time_msg(stamp_ns), frame_id=parent),
                            child_frame_id=child, transform=transform_to_msg(matrix))


def transform_stamped_from_msg(msg: TransformStamped
                               ) -> tuple[npt.NDArray[np.float64], int, str, str]:
    """``(4×4 pose of the child in the parent, stamp_ns, parent, child)``."""
    return (transform_from_msg(msg.transform), stamp_of(msg.header), msg.header.frame_id,
            msg.child_frame_id)


def pose_to_transform_msg(msg: PoseStamped, child: str) -> TransformStamped:
    """The TransformStamped ``header.frame_id → child`` of a PoseStamped (same stamp,
    values copied as they are)."""
    p, q = msg.pose.position, msg.pose.orientation
    return TransformStamped(header=msg.header, child_frame_id=child, transform=Transform(
        translation=Vector3(x=p.x, y=p.y, z=p.z), rotation=q))
