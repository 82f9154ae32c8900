"""Two-arm rigs: which devices are the two arms of which rig, and the check between them.

Two phones with the same ``rig`` name and the arms ``left`` and ``right`` each place their
own virtual robot, each in its own AR world. The rig's world is the left arm's: the right
arm's poses are mapped into it by the rig's world alignment (the right world's pose in the
left world, docs/rigs.md), or taken as they are with ``assume_shared_world``. Each checked
frame of one arm is compared with the other arm's newest frame whose stamp lies within
``pairing_window_s`` of its own: the smallest distance between the two arms' capsules
(:mod:`robopocket_ros.kinematics.capsules`) at their IK solutions, or between the two TCPs
when either frame has no usable solution. Below ``margin`` the frame is invalid with
``arms_too_close``. docs/validator.md, *Two-arm rigs*, explains the numbers.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.events import Arm
from robopocket_ros.domain.verdict import CheckResult, Level, Verdict
from robopocket_ros.kinematics import UNREACHABLE, KinematicsError, RobotModel
from robopocket_ros.kinematics.capsules import ArmCapsules, segment_distances
from robopocket_ros.kinematics.model import FloatArray
from robopocket_ros.util.config_meta import setting

ARMS_TOO_CLOSE = 'arms_too_close'
ARM_DISTANCE = 'arm_distance'
"""The metric: clearance between the arms' capsules (negative: they overlap), or the TCP
distance when a frame has no solution (m)."""
RIG_ARMS: tuple[Arm, Arm] = ('left', 'right')
ARM_PREFIXES: dict[Arm, str] = {'left': 'left/', 'right': 'right/'}
"""Prefix of an arm's link and joint names in the rig's robot description."""
HISTORY = 16
"""Frames kept per rig device to pair with (about 0.27 s at 60 Hz)."""

RIZON4_CAPSULES: dict[str, float] = {
    'base_link': 0.08, 'link1': 0.065, 'link2': 0.065, 'link3': 0.06, 'link4': 0.055,
    'link5': 0.05, 'link6': 0.05, 'link7': 0.045, 'flange': 0.05}
"""Capsule radii (m) of the default robot by link: rounded-up estimates of the Rizon 4's
housings and, for ``flange`` (the capsule from the flange to the TCP), of a 2F-85."""


@dataclass(frozen=True)
class RigCheckConfig:
    """The check between the two arms of a rig (docs/validator.md, *Two-arm rigs*)."""

    margin: float = setting(
        0.05, 'clearance between the two arms below which a frame is arms_too_close (m)',
        range=(0.0, 1.0))
    pairing_window_s: float = setting(
        0.05, 'a frame is checked against the other arm\'s newest frame within this many '
        'seconds of its stamp', range=(0.001, 1.0))
    capsule_links: tuple[str, ...] = setting(
        tuple(RIZON4_CAPSULES), 'chain links given a capsule radius (capsule_radii, same '
        'order); the capsule runs from the link\'s origin to the next link\'s')
    capsule_radii: tuple[float, ...] = setting(
        tuple(RIZON4_CAPSULES.values()), 'capsule radius of each of capsule_links (m)')
    default_radius: float = setting(
        0.05, 'capsule radius of chain links not in capsule_links (m)', range=(0.0, 1.0))
    assume_shared_world: bool = setting(
        False, 'check a rig before its world alignment arrives, taking both phones\' worlds '
        'as one (simulated phones, phones that share an AR world)')

    def __post_init__(self) -> None:
        if len(self.capsule_links) != len(self.capsule_radii):
            raise KinematicsError(
                f'{len(self.capsule_links)} capsule_links but {len(self.capsule_radii)} '
                'capsule_radii: give one radius per link')
        if min((*self.capsule_radii, self.default_radius, self.margin)) < 0:
            raise KinematicsError('capsule radii and the margin must be >= 0')
        if not self.pairing_window_s > 0:
            raise KinematicsError(
                f'pairing_window_s must be > 0, got {self.pairing_window_s}')

    def radii(self) -> dict[str, float]:
        """Capsule radius by link name."""
        return dict(zip(self.capsule_links, self.capsule_radii, strict=True))


@dataclass(frozen=True)
class ArmSample:
    """One arm at one frame, in the world: its TCP position (3,) and, with a solution, its
    capsule chain's points (:meth:`ArmCapsules.points`)."""

    stamp_ns: int
    tcp: FloatArray
    points: FloatArray | None


@dataclass(frozen=True)
class Clearance:
    """How far apart two arms are: ``distance`` (m, negative where capsules overlap) and
    the closest pair of capsules (None when it is the TCP distance)."""

    distance: float
    links: tuple[str, str] | None = None


def clearance(capsules: ArmCapsules, a: ArmSample, b: ArmSample) -> Clearance:
    """The clearance between two arms of the same robot model."""
    if a.points is None or b.points is None:
        return Clearance(float(np.linalg.norm(a.tcp - b.tcp)))
    gaps = segment_distances(a.points[:-1], a.points[1:], b.points[:-1], b.points[1:])
    gaps -= capsules.radii[:, None] + capsules.radii[None, :]
    i, j = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
    return Clearance(float(gaps[i, j]), (capsules.links[i], capsules.links[j]))


def other_arm(arm: Arm) -> Arm | None:
    """The rig's other arm (None for ``single``)."""
    if arm == 'left':
        return 'right'
    return 'left' if arm == 'right' else None


class RigCheck:
    """The rigs' membership, their devices' recent frames, and the check of each frame.

    Not thread-safe: one thread (or a lock) at a time; uses the model's pinocchio Data.
    """

    def __init__(self, model: RobotModel, config: RigCheckConfig | None = None) -> None:
        self.model = model
        self.configure(config or RigCheckConfig())
        self._members: dict[str, tuple[str, Arm]] = {}
        self._samples: dict[str, deque[ArmSample]] = {}
        self._alignments: dict[str, tuple[str, str, FloatArray]] = {}

    def configure(self, config: RigCheckConfig) -> None:
        """New margin, window and radii from the next frame on (raises KinematicsError for
        radii of links the chain does not have)."""
        self.capsules = ArmCapsules(self.model, config.radii(), config.default_radius)
        self.config = config

    def assign(self, device: str, rig: str, arm: Arm) -> set[str]:
        """Put ``device`` in ``rig`` as ``arm`` (an empty rig, or ``single``: in none);
        a device that held that arm of the rig leaves it. Returns the rigs that changed."""
        before = self._members.get(device)
        place = (rig, arm) if rig and arm in RIG_ARMS else None
        if place == before:
            return set()
        changed = {before[0]} if before else set()
        self._members.pop(device, None)
        self._samples.pop(device, None)
        if place is not None:
            for other, held in list(self._members.items()):
                if held == place:
                    del self._members[other]
                    self._samples.pop(other, None)
            self._members[device] = place
            changed.add(rig)
        return changed

    def align(self, rig: str, left: str, right: str, right_world_in_left: FloatArray) -> None:
        """Take the rig's world alignment: the pose (4×4) of device ``right``'s world in
        device ``left``'s. It applies while those two are the rig's arms."""
        self._alignments[rig] = (left, right, np.asarray(right_world_in_left, dtype=np.float64))

    def world_of(self, device: str) -> FloatArray | None:
        """The pose (4×4) of the device's world in its rig's world (the left arm's): the
        identity for the left arm, the alignment for the right arm; None for a device in no
        rig, and for a right arm without an alignment of these two devices (unless
        ``assume_shared_world``)."""
        place = self._members.get(device)
        if place is None:
            return None
        rig, arm = place
        if arm == 'left':
            return np.eye(4)
        known = self._alignments.get(rig)
        if known is not None and known[:2] == (self.arms(rig).get('left'), device):
            return known[2]
        return np.eye(4) if self.config.assume_shared_world else None

    def rig_of(self, device: str) -> tuple[str, Arm] | None:
        """The rig and arm of a device, None when it is in none."""
        return self._members.get(device)

    def arms(self, rig: str) -> dict[Arm, str]:
        """The devices of a rig by arm (empty for an unknown rig)."""
        return {arm: device for device, (name, arm) in self._members.items() if name == rig}

    @property
    def rigs(self) -> dict[str, dict[Arm, str]]:
        """Every rig that has a device: its devices by arm."""
        out: dict[str, dict[Arm, str]] = {}
        for device, (rig, arm) in sorted(self._members.items()):
            out.setdefault(rig, {})[arm] = device
        return out

    def check(self, device: str, verdict: Verdict, tcp_world: npt.ArrayLike,
              robot_base: FloatArray) -> CheckResult | None:
        """Record the device's frame (its TCP pose and robot base in its own world) and
        check it against the other arm; None when the device is in no rig, the rig's worlds
        are not aligned, or the other arm has no frame within the window."""
        place = self._members.get(device)
        world = self.world_of(device)
        if place is None or world is None:
            return None
        sample = self._sample(verdict, world @ np.asarray(tcp_world, dtype=np.float64),
                              world @ robot_base)
        self._samples.setdefault(device, deque(maxlen=HISTORY)).append(sample)
        rig, arm = place
        opposite = other_arm(arm)
        partner = self.arms(rig).get(opposite) if opposite else None
        window_ns = self.config.pairing_window_s * 1e9
        other = next((s for s in reversed(self._samples.get(partner or '', ()))
                      if abs(s.stamp_ns - sample.stamp_ns) <= window_ns), None)
        if other is None:
            return None
        gap = clearance(self.capsules, sample, other)
        metrics = {ARM_DISTANCE: gap.distance}
        if gap.distance < self.config.margin:
            return CheckResult(Level.ERROR, (ARMS_TOO_CLOSE,), metrics)
        return CheckResult(metrics=metrics)

    def _sample(self, verdict: Verdict, tcp: FloatArray, robot_base: FloatArray) -> ArmSample:
        position = tcp[:3, 3].copy()
        joints = verdict.joints
        if joints is None or UNREACHABLE in verdict.reasons:
            return ArmSample(verdict.stamp_ns, position, None)
        return ArmSample(verdict.stamp_ns, position, self.capsules.points(joints, robot_base))
