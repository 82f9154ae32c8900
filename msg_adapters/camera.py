"""CameraModel ↔ sensor_msgs/CameraInfo.

fisheye (OpenCV's equidistant model, k1..k4) is ``equidistant``; pinhole is ``plumb_bob``
(k1, k2, p1, p2[, k3]), or ``rational_polynomial`` when it has 8 coefficients.
"""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header

from msg_adapters import AdapterError
from msg_adapters.time import to_time_msg
from robopocket_ros.camera import CameraModel

_TO_ROS = {'fisheye': 'equidistant', 'pinhole': 'plumb_bob'}
_FROM_ROS = {'equidistant': 'fisheye', 'fisheye': 'fisheye', 'plumb_bob': 'pinhole',
             'rational_polynomial': 'pinhole', '': 'pinhole'}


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


def camera_info_from_msg(msg: CameraInfo) -> CameraModel:
    """The camera model of a CameraInfo (intrinsics from K; raises on skew or unknown models)."""
    kind = _FROM_ROS.get(msg.distortion_model)
    if kind is None:
        raise AdapterError(
            f'camera distortion model {msg.distortion_model!r} is not one of {sorted(_FROM_ROS)}'
        )
    k = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    if not k.any():
        raise AdapterError('CameraInfo is uncalibrated (K is all zeros)')
    if k[0, 1] != 0.0 or k[1, 0] != 0.0 or not np.array_equal(k[2], [0.0, 0.0, 1.0]):
        raise AdapterError(f'camera K must be [fx 0 cx; 0 fy cy; 0 0 1], got {k.tolist()}')
    return CameraModel(
        model=kind,  # type: ignore[arg-type]
        width=int(msg.width), height=int(msg.height),
        fx=float(k[0, 0]), fy=float(k[1, 1]), cx=float(k[0, 2]), cy=float(k[1, 2]),
        distortion=tuple(float(c) for c in msg.d),
    )
