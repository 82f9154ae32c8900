"""CameraModel → sensor_msgs/CameraInfo.

The fields are the frame contract's (robopocket_ros.wire.encode.camera_info_fields: fisheye
is ``equidistant``, pinhole ``plumb_bob`` or ``rational_polynomial``); decoding is
robopocket_ros.wire.decode.camera_of.
"""

from __future__ import annotations

from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.msg_adapters.time import to_time_msg
from robopocket_ros.wire.encode import camera_info_fields


def camera_info_to_msg(model: CameraModel, stamp_ns: int, frame_id: str) -> CameraInfo:
    """The CameraInfo of a camera model: K and P from the intrinsics, R the identity."""
    f = camera_info_fields(model)
    return CameraInfo(header=Header(stamp=to_time_msg(stamp_ns), frame_id=frame_id),
                      width=f.width, height=f.height, distortion_model=f.distortion_model,
                      d=list(f.d), k=f.k, r=f.r, p=f.p)
