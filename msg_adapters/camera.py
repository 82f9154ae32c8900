"""CameraModel → sensor_msgs/CameraInfo.

fisheye (OpenCV's equidistant model, k1..k4) is ``equidistant``; pinhole is ``plumb_bob``
(k1, k2, p1, p2[, k3]), or ``rational_polynomial`` when it has 8 coefficients. Decoding is
the frame contract's (robopocket_ros.wire.decode.camera_of).
"""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header

from robopocket_ros.domain.camera import CameraKind, CameraModel
from robopocket_ros.msg_adapters.time import to_time_msg

_TO_ROS: dict[CameraKind, str] = {'fisheye': 'equidistant', 'pinhole': 'plumb_bob'}


def camera_info_to_msg(model: CameraModel, stamp_ns: int, frame_id: str) -> CameraInfo:
    """The CameraInfo of a camera model: K and P from the intrinsics, R the identity."""
    distortion_model = _TO_ROS[model.model]
    if model.model == 'pinhole' and len(model.distortion) == 8:
        distortion_model = 'rational_polynomial'
    k = model.matrix
    p = np.zeros((3, 4))
    p[:, :3] = k
    return CameraInfo(
        header=Header(stamp=to_time_msg(stamp_ns), frame_id=frame_id),
        width=model.width, height=model.height, distortion_model=distortion_model,
        d=[float(c) for c in model.distortion], k=k.ravel(), r=np.eye(3).ravel(),
        p=p.ravel(),
    )
