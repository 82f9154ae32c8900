"""One device's frame validator: tracking checks + kinematic feasibility → a Verdict per frame.

``Verdict.seq`` is this validator's own count of the device's checked frames (0, 1, …; it
restarts when the validator restarts); ``Verdict.stamp_ns`` is exactly the stamp of the
tcp_pose message, which is how a consumer (the phone bridge) matches a verdict to its frame.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.verdict import CheckResult, Level, Verdict, combine_checks
from robopocket_ros.geometry import check_matrix, invert
from robopocket_ros.kinematics import FeasibilityChecker, FeasibilityConfig, RobotModel
from robopocket_ros.tracking import TrackingChecker, TrackingConfig
from robopocket_ros.wire.topics import GRIPPER_JOINT, GRIPPER_STROKE_M

BAD_POSE = 'bad_pose'
GRIPPER_RANGE = 'gripper_out_of_range'
GRIPPER_TOLERANCE_M = 0.002
"""How far outside [0, gripper_max_width] a width may be before it is flagged."""


class DeviceValidator:
    """Checks one device's frames in stamp order and numbers them.

    ``robot_base`` is the robot base frame's pose in the world (4×4); IK is solved for the
    TCP in that frame. Setting a new base forgets the IK warm start. ``check_tracking``
    False leaves out the tracking checks, for poses that are exact by construction (the
    simulation's synthesised episodes: those checks judge a 30–60 Hz SLAM stream, their
    jump thresholds are per frame interval).
    """

    def __init__(self, device: str, model: RobotModel,
                 tracking: TrackingConfig | None = None,
                 feasibility: FeasibilityConfig | None = None,
                 robot_base: npt.ArrayLike | None = None,
                 gripper_max_width: float = GRIPPER_STROKE_M,
                 check_tracking: bool = True) -> None:
        self.device = device
        self._check_tracking = check_tracking
        self.model = model
        self._tracking = TrackingChecker(tracking)
        self._feasibility = FeasibilityChecker(model, feasibility)
        self._gripper_max = gripper_max_width
        self._base_inv = np.eye(4)
        self.robot_base: npt.NDArray[np.float64] = np.eye(4)
        self._seq = 0
        if robot_base is not None:
            self.set_robot_base(robot_base)

    def set_robot_base(self, robot_base: npt.ArrayLike) -> None:
        """Place the robot: its base frame's pose (4×4) in the world."""
        base = check_matrix(robot_base)
        self.robot_base = base
        self._base_inv = invert(base)
        self._feasibility.reset()

    def configure(self, tracking: TrackingConfig, feasibility: FeasibilityConfig,
                  gripper_max_width: float) -> None:
        """New thresholds from the next frame on; both checkers start afresh (as after a new
        robot base), the frame numbering and the robot base stay."""
        self._tracking = TrackingChecker(tracking)
        self._feasibility = FeasibilityChecker(self.model, feasibility)
        self._gripper_max = gripper_max_width

    def check(self, tcp_world: npt.ArrayLike, stamp_ns: int, tracking_state: str | None = None,
              features: int | None = None, gripper_width: float | None = None) -> Verdict:
        """The verdict on one frame: TCP pose in the world (4×4) and what came with it."""
        pose = np.asarray(tcp_world, dtype=np.float64)
        parts = ([self._tracking.check(pose, stamp_ns, tracking_state, features)]
                 if self._check_tracking else [])
        kin = self._feasibility.check(self._base_inv @ pose, stamp_ns)
        parts.append(kin.result)
        if gripper_width is not None:
            parts.append(self._gripper(gripper_width))
        return combine_checks(self.device, self._next_seq(), stamp_ns, parts, kin.joints)

    def reject(self, stamp_ns: int, reason: str = BAD_POSE) -> Verdict:
        """The verdict on a frame whose pose could not be used (it is counted, not checked)."""
        return Verdict(device=self.device, seq=self._next_seq(), stamp_ns=stamp_ns,
                       valid=False, level=Level.ERROR, reasons=(reason,))

    def _gripper(self, width: float) -> CheckResult:
        metrics = {GRIPPER_JOINT: float(width)}
        if -GRIPPER_TOLERANCE_M <= width <= self._gripper_max + GRIPPER_TOLERANCE_M:
            return CheckResult(metrics=metrics)
        return CheckResult(Level.WARN, (GRIPPER_RANGE,), metrics)

    def _next_seq(self) -> int:
        seq = self._seq
        self._seq += 1
        return seq
