"""Visual foresight drawn into the camera image: waypoints projected with the camera's own
distortion model (OpenCV fisheye for ``fisheye``, plumb_bob for ``pinhole``), as the paper's
distortion-aware rendering does on the phone; and the spread of K sampled plans, which shows
where the policy is unsure."""

from robopocket_ros.foresight.errors import ProjectionError
from robopocket_ros.foresight.project import (
    camera_optical_pose,
    draw_foresight,
    project_points,
    render_overlay,
)
from robopocket_ros.foresight.uncertainty import GRIP_CLOSED_M, PlanSpread, plan_spread

__all__ = [
    'GRIP_CLOSED_M',
    'PlanSpread',
    'ProjectionError',
    'camera_optical_pose',
    'draw_foresight',
    'plan_spread',
    'project_points',
    'render_overlay',
]
