"""The gripper as one joint: its position ↔ the opening width a policy predicts."""

from __future__ import annotations

from dataclasses import dataclass

from robopocket_ros.robot.errors import RobotError
from robopocket_ros.util.config_meta import setting
from robopocket_ros.wire.topics import GRIPPER_JOINT, GRIPPER_STROKE_M


@dataclass(frozen=True)
class GripperMapping:
    """The gripper joint and the linear map between its position and the opening width."""

    joint: str = setting(GRIPPER_JOINT, 'gripper joint in the gripper state and command')
    open_position: float = setting(GRIPPER_STROKE_M, 'joint position when fully open')
    closed_position: float = setting(0.0, 'joint position when closed')
    stroke: float = setting(GRIPPER_STROKE_M, 'opening width (m) when fully open',
                            range=(1e-4, 1.0))

    def __post_init__(self) -> None:
        if not self.joint:
            raise RobotError('gripper joint must be named')
        if self.open_position == self.closed_position or not self.stroke > 0:
            raise RobotError('gripper open_position must differ from closed_position and the '
                             f'stroke be > 0, got {self.open_position}, {self.closed_position}, '
                             f'{self.stroke}')

    def to_position(self, width: float) -> float:
        """The joint position commanding ``width`` metres (clipped to the stroke)."""
        f = min(max(width / self.stroke, 0.0), 1.0)
        return self.closed_position + f * (self.open_position - self.closed_position)

    def to_width(self, position: float) -> float:
        """The opening width (m) at a joint position."""
        return self.stroke * (position - self.closed_position) / (
            self.open_position - self.closed_position)
