"""An arm as capsules (a segment per link with a radius) and distances between segments.

A chain link's capsule is the segment from its frame origin to the next chain frame's
origin; the last link before the tip (the flange of the default robot) reaches to the TCP,
so its capsule is the gripper. Each capsule has a radius, by link name.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from robopocket_ros.kinematics.errors import KinematicsError
from robopocket_ros.kinematics.model import VALIDATOR_TIP, FloatArray, RobotModel

_TINY = 1e-12
"""Squared lengths (m²) below this are points; smaller denominators are replaced by it."""
_ONES = np.ones(3)


def _unit(x: FloatArray) -> FloatArray:
    """``x`` clamped into [0, 1] (np.clip costs more on small arrays)."""
    return np.minimum(np.maximum(x, 0.0), 1.0)


def segment_distances(a0: FloatArray, a1: FloatArray, b0: FloatArray,
                      b1: FloatArray) -> FloatArray:
    """The distances (n×m) between segments ``a0[i]–a1[i]`` (n×3) and ``b0[j]–b1[j]`` (m×3).

    For every pair at once: the closest points of the two lines, clamped into the segments
    (an end clamped on one segment moves the other's point to the closest to that end).
    Where the closest points are not unique (parallel segments, a segment of zero length)
    any choice gives the same distance, so those cases need no branch of their own, only
    divisions kept away from zero; a zero-length second segment is a point, to which the
    first segment's closest point is taken. The dot products are matrix products (this runs
    per frame: few, small numpy calls).
    """
    d1, d2 = a1 - a0, b1 - b0
    a = ((d1 * d1) @ _ONES)[:, None]                       # |d1|², n×1
    e = ((d2 * d2) @ _ONES)[None, :]                       # |d2|², 1×m
    b = d1 @ d2.T                                          # d1·d2, n×m
    c = ((d1 * a0) @ _ONES)[:, None] - d1 @ b0.T           # d1·(a0 − b0)
    f = a0 @ d2.T - ((d2 * b0) @ _ONES)[None, :]           # d2·(a0 − b0)
    s = _unit((b * f - c * e) / np.maximum(a * e - b * b, _TINY))
    t = np.where(e > _TINY, (b * s + f) / np.maximum(e, _TINY), -1.0)
    safe_a = np.maximum(a, _TINY)
    s = np.where(t < 0, _unit(-c / safe_a), np.where(t > 1, _unit((b - c) / safe_a), s))
    t = _unit(t)
    gap = (a0[:, None, :] + s[..., None] * d1[:, None, :]
           - b0[None, :, :] - t[..., None] * d2[None, :, :])
    return np.asarray(np.sqrt((gap * gap) @ _ONES), dtype=np.float64)


class ArmCapsules:
    """The capsules of a robot model's chain, posed in the world from joint positions.

    ``links`` names the capsules in chain order (base frame … the last frame before the
    tip); ``radii`` are theirs, from ``radii`` by link name or ``default_radius`` (a name in
    ``radii`` that is not a chain link raises ``KinematicsError``).
    :meth:`points` gives the chain's frame origins (one more than there are capsules, the
    last the TCP); capsule k runs from point k to point k + 1. Uses the model's pinocchio
    Data: call it from the thread that uses the model.
    """

    def __init__(self, model: RobotModel, radii: Mapping[str, float],
                 default_radius: float) -> None:
        frames = model.model.frames
        tip = model.model.getFrameId(VALIDATOR_TIP)
        skip = model.model.getFrameId(model.tip_frame)
        base = model.model.getFrameId(model.base_frame)
        ids: list[int] = []
        index = frames[tip].parentFrame
        while True:
            if frames[index].type == pin.FrameType.BODY and index != skip:
                ids.append(index)
            if index in (base, 0):
                break
            index = frames[index].parentFrame
        ids.reverse()
        self.model = model
        self.links: tuple[str, ...] = tuple(frames[i].name for i in ids)
        unknown = sorted(set(radii) - set(self.links))
        if unknown:
            raise KinematicsError(f'capsule radii for {unknown}, which are not links of the '
                                  f'chain {list(self.links)}')
        self.radii: FloatArray = np.array([radii.get(n, default_radius) for n in self.links],
                                          dtype=np.float64)
        self._ids = [*ids, tip]

    def points(self, q: npt.ArrayLike, robot_base: FloatArray) -> FloatArray:
        """The chain's frame origins ((len(links) + 1)×3) in the world, for joints ``q`` and
        the robot base's pose in the world (4×4)."""
        raw = self.model
        pin.framesForwardKinematics(raw.model, raw.data, np.asarray(q, dtype=np.float64))
        placements = raw.data.oMf
        local = np.array([placements[i].translation for i in self._ids])
        mount = robot_base @ raw.root_in_base
        return np.asarray(local @ mount[:3, :3].T + mount[:3, 3], dtype=np.float64)
