"""Visual foresight drawn into the camera image: waypoints projected with the camera's own
distortion model (OpenCV fisheye for ``fisheye``, plumb_bob for ``pinhole``), as the paper's
distortion-aware rendering does on the phone."""

from robopocket_ros.foresight.project import (
    ProjectionError,
    camera_optical_pose,
    draw_foresight,
    project_points,
    render_overlay,
)

__all__ = [
    'ProjectionError',
    'camera_optical_pose',
    'draw_foresight',
    'project_points',
    'render_overlay',
]
