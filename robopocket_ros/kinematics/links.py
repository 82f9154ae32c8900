"""Every link of a URDF in its parent link (pinocchio): what robot_state_publisher computes.

Unlike :class:`~robopocket_ros.kinematics.model.RobotModel` (one chain, base → tip), this
keeps the whole tree. Links behind fixed joints never move relative to their parent; the
others follow the joint positions given by name (joints not named stay at their neutral
position).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pinocchio as pin

from robopocket_ros.kinematics.errors import KinematicsError
from robopocket_ros.kinematics.model import FloatArray

LinkPair = tuple[str, str]
"""``(parent link, child link)``."""


class RobotLinks:
    """The link tree of a URDF given as text.

    ``root`` is the link every other hangs from; ``fixed`` pairs the links behind fixed
    joints with their constant poses ``fixed_poses``; ``moving`` lists the other links,
    whose poses :meth:`moving_poses` computes. Poses are the child's in the parent, one
    ``[x, y, z, qx, qy, qz, qw]`` row per pair (n×7). Joints settable by name
    (``joint_names``) are the one-coordinate ones (revolute, prismatic). One pinocchio Data
    is reused by every call: use an instance from one thread at a time.
    """

    def __init__(self, urdf: str) -> None:
        try:
            model = pin.buildModelFromXML(urdf)
        except (RuntimeError, ValueError) as exc:
            raise KinematicsError(f'cannot load the robot description: {exc}') from exc
        frames = model.frames
        root = ''
        fixed: list[tuple[int, int]] = []
        moving: list[tuple[int, int]] = []
        for i, frame in enumerate(frames):
            if frame.type != pin.FrameType.BODY:
                continue
            if frame.parentFrame == 0:          # attached to pinocchio's universe
                root = frame.name
                continue
            joint = frames[frame.parentFrame]
            pair = (joint.parentFrame, i)
            (fixed if joint.type == pin.FrameType.FIXED_JOINT else moving).append(pair)
        self.model = model
        self.data = model.createData()
        self.root: str = root
        self.fixed: tuple[LinkPair, ...] = tuple(
            (frames[p].name, frames[c].name) for p, c in fixed)
        self.moving: tuple[LinkPair, ...] = tuple(
            (frames[p].name, frames[c].name) for p, c in moving)
        self._moving_ids = moving
        self._index = {name: int(joint.idx_q) for name, joint in zip(
            model.names[1:], model.joints[1:], strict=True) if joint.nq == 1}
        self.joint_names = frozenset(self._index)
        self._neutral = pin.neutral(model)
        pin.framesForwardKinematics(model, self.data, self._neutral)
        self.fixed_poses: FloatArray = self._relative(fixed)

    def moving_poses(self, names: Iterable[str], positions: Iterable[float]) -> FloatArray:
        """The poses (n×7) of the ``moving`` links at the named joint positions; raises
        ``KinematicsError`` for names that are not settable joints."""
        names, positions = list(names), list(positions)
        if len(names) != len(positions):
            raise KinematicsError(f'{len(names)} joint names but {len(positions)} positions')
        q = self._neutral.copy()
        unknown = []
        for name, value in zip(names, positions, strict=True):
            index = self._index.get(name)
            if index is None:
                unknown.append(name)
            else:
                q[index] = value
        if unknown:
            raise KinematicsError(f'joints {unknown} are not joints of the robot description '
                                  f'(it has {sorted(self.joint_names)})')
        pin.framesForwardKinematics(self.model, self.data, q)
        return self._relative(self._moving_ids)

    def _relative(self, pairs: list[tuple[int, int]]) -> FloatArray:
        placements = self.data.oMf
        out = np.empty((len(pairs), 7))
        for k, (parent, child) in enumerate(pairs):
            out[k] = pin.SE3ToXYZQUAT(placements[parent].actInv(placements[child]))
        return out
