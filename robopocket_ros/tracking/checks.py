"""Per-frame tracking-quality checks on one device's TCP pose stream.

Two kinds of condition:

* **events**, flagged at exactly the frame where they happen: a position jump (the pose is
  further than ``max_position_jump_m`` from where the previous velocity predicts it), an
  acceleration spike (``max_acceleration`` m/s² between adjacent frames, the paper's 15 m/s²),
  an angular-velocity jump, a stamp gap (dropped frames), stamps going backwards. After an
  event the motion model re-anchors at the new pose and keeps the velocity from before it, so
  a teleport that stays is flagged once, at its frame, and a one-frame outlier twice (out and
  back); a second event in a row drops the old velocity, so nothing stays flagged for ever.
* **sustained** conditions, with hysteresis so that one noisy frame does not flap: ARKit's
  tracking state (flagged at once, held ``tracking_hold_frames`` frames after it is normal
  again), a low feature count and the speed limits (flagged after ``enter_frames``
  consecutive bad frames, cleared when the value is back past a clear threshold).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.verdict import CheckResult, Level
from robopocket_ros.tracking.errors import TrackingConfigError, TrackingError
from robopocket_ros.util.config_meta import setting
from robopocket_ros.wire.topics import TRACKING_STATES

FloatArray = npt.NDArray[np.float64]

NORMAL = 'normal'

LOW_FEATURES = 'low_features'
POSITION_JUMP = 'position_jump'
ACCELERATION_SPIKE = 'acceleration_spike'
ANGULAR_JUMP = 'angular_velocity_jump'
SPEED = 'speed_limit'
ANGULAR_SPEED = 'angular_speed_limit'
STAMP_GAP = 'stamp_gap'
STAMP_ORDER = 'stamp_not_increasing'

WARN_REASONS = frozenset({STAMP_GAP})
"""Reasons that warn but keep the frame valid; every other tracking reason invalidates it."""


@dataclass(frozen=True)
class TrackingConfig:
    """Thresholds of the tracking checks (docs/validator.md explains each one)."""

    min_features: int = setting(30, 'feature count below which tracking is flagged',
                                range=(0, 100000))
    features_clear: int = setting(45, 'feature count that clears a low-feature flag',
                                  range=(0, 100000))
    max_position_jump_m: float = setting(
        0.02, 'distance from the constant-velocity prediction that is a jump (m)',
        range=(1e-4, 10.0))
    max_acceleration: float = setting(
        15.0, 'acceleration between adjacent frames that is a spike (m/s²)', range=(0.1, 1e4))
    max_speed: float = setting(2.5, 'TCP speed limit (m/s)', range=(0.01, 100.0))
    max_angular_speed: float = setting(8.0, 'TCP angular speed limit (rad/s)',
                                       range=(0.01, 1000.0))
    max_angular_velocity_jump: float = setting(
        10.0, 'change of angular velocity between adjacent frames that is a jump (rad/s)',
        range=(0.01, 1e4))
    speed_clear_ratio: float = setting(
        0.8, 'a speed flag clears below this fraction of the limit', range=(0.01, 1.0))
    max_frame_gap_s: float = setting(
        0.1, 'stamp gap that counts as dropped frames (s)', range=(0.001, 60.0))
    enter_frames: int = setting(
        2, 'consecutive bad frames before low features or a speed limit is flagged',
        range=(1, 1000))
    tracking_hold_frames: int = setting(
        3, 'frames still flagged after ARKit tracking is normal again', range=(0, 1000))

    def __post_init__(self) -> None:
        positive = {
            'max_position_jump_m': self.max_position_jump_m,
            'max_acceleration': self.max_acceleration, 'max_speed': self.max_speed,
            'max_angular_speed': self.max_angular_speed,
            'max_angular_velocity_jump': self.max_angular_velocity_jump,
            'max_frame_gap_s': self.max_frame_gap_s,
        }
        for name, value in positive.items():
            if not value > 0:
                raise TrackingConfigError(f'{name} must be > 0, got {value}')
        if self.min_features < 0 or self.features_clear < self.min_features:
            raise TrackingConfigError(
                f'need 0 <= min_features <= features_clear, got {self.min_features} and '
                f'{self.features_clear}')
        if not 0 < self.speed_clear_ratio <= 1:
            raise TrackingConfigError(
                f'speed_clear_ratio must be in (0, 1], got {self.speed_clear_ratio}')
        if self.enter_frames < 1 or self.tracking_hold_frames < 0:
            raise TrackingConfigError(
                f'need enter_frames >= 1 and tracking_hold_frames >= 0, got '
                f'{self.enter_frames} and {self.tracking_hold_frames}')


class Latch:
    """Hysteresis for a sustained condition.

    It sets after ``enter`` consecutive bad frames and, once set, clears at the first frame
    that is clear; ``hold`` further frames stay flagged after that.
    """

    def __init__(self, enter: int = 1, hold: int = 0) -> None:
        self._enter = enter
        self._hold = hold
        self._bad_run = 0
        self._hold_left = 0
        self.active = False

    def update(self, bad: bool, clear: bool) -> bool:
        """Feed one frame (``bad``: over the flag threshold; ``clear``: past the clear one)."""
        self._bad_run = self._bad_run + 1 if bad else 0
        if self.active:
            if bad or not clear:
                self._hold_left = self._hold
                return True
            if self._hold_left > 0:
                self._hold_left -= 1
                return True
            self.active = False
            return False
        if self._bad_run >= self._enter:
            self.active = True
            self._hold_left = self._hold
        return self.active

    def reset(self) -> None:
        """Forget the history."""
        self._bad_run = 0
        self._hold_left = 0
        self.active = False


def _norm(v: FloatArray) -> float:
    return math.sqrt(float(v @ v))


def rotation_vector(rot: FloatArray) -> FloatArray:
    """The axis-angle vector (log map) of a 3×3 rotation matrix."""
    cos = max(-1.0, min(1.0, (float(np.trace(rot)) - 1.0) / 2.0))
    angle = math.acos(cos)
    skew = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    if angle < 1e-6:
        return np.asarray(skew / 2.0, dtype=np.float64)
    if angle < math.pi - 1e-3:
        return np.asarray(skew * (angle / (2.0 * math.sin(angle))), dtype=np.float64)
    # Near pi: a aᵀ = (sym(R) - cos θ I) / (1 - cos θ); take its largest column.
    outer = ((rot + rot.T) / 2.0 - cos * np.eye(3)) / (1.0 - cos)
    axis = outer[int(np.argmax(np.diag(outer)))]
    axis = axis / np.linalg.norm(axis)
    if float(axis @ skew) < 0:
        axis = -axis
    return np.asarray(axis * angle, dtype=np.float64)


class TrackingChecker:
    """Stateful tracking checks of one device's pose stream, one call per frame in order."""

    def __init__(self, config: TrackingConfig | None = None) -> None:
        self.config = config or TrackingConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the stream (a new episode or a reconnected phone)."""
        c = self.config
        self._tracking = Latch(enter=1, hold=c.tracking_hold_frames)
        self._features = Latch(enter=c.enter_frames)
        self._speed = Latch(enter=c.enter_frames)
        self._angular_speed = Latch(enter=c.enter_frames)
        self._bad_state = NORMAL
        self._stamp_ns: int | None = None
        self._position: FloatArray | None = None
        self._rotation: FloatArray | None = None
        self._velocity: FloatArray | None = None
        self._angular_velocity: FloatArray | None = None
        self._period_s: float | None = None
        self._events_in_row = 0

    def check(self, pose: FloatArray, stamp_ns: int, state: str | None = None,
              features: int | None = None) -> CheckResult:
        """Check one frame: its TCP pose (4×4, world), stamp, ARKit state and feature count.

        ``state`` and ``features`` may be None when the phone sent no tracking status.
        """
        c = self.config
        reasons: list[str] = []
        metrics: dict[str, float] = {}

        if state is not None:
            if state not in TRACKING_STATES:
                raise TrackingError(f'tracking state {state!r} is not one of {TRACKING_STATES}')
            if state != NORMAL:
                self._bad_state = state
            if self._tracking.update(bad=state != NORMAL, clear=state == NORMAL):
                reasons.append(f'tracking_{self._bad_state}')
        if features is not None:
            metrics['features'] = float(features)
            if self._features.update(bad=features < c.min_features,
                                     clear=features >= c.features_clear):
                reasons.append(LOW_FEATURES)

        position = np.asarray(pose[:3, 3], dtype=np.float64)
        rotation = np.asarray(pose[:3, :3], dtype=np.float64)
        if self._stamp_ns is None or self._position is None or self._rotation is None:
            self._anchor(stamp_ns, position, rotation, None, None)
            return self._result(reasons, metrics)
        dt = (stamp_ns - self._stamp_ns) * 1e-9
        metrics['dt'] = dt
        if dt <= 0:
            # Out of order or repeated: no motion can be measured; keep the previous anchor.
            reasons.append(STAMP_ORDER)
            return self._result(reasons, metrics)
        if dt > c.max_frame_gap_s:
            reasons.append(STAMP_GAP)
            if self._period_s is not None:
                metrics['dropped_frames'] = float(max(0, round(dt / self._period_s) - 1))
            # Across a gap the previous velocity predicts nothing: restart the motion model.
            self._anchor(stamp_ns, position, rotation, None, None)
            self._speed.reset()
            self._angular_speed.reset()
            return self._result(reasons, metrics)
        self._period_s = dt if self._period_s is None else 0.9 * self._period_s + 0.1 * dt

        velocity = (position - self._position) / dt
        angular_velocity = rotation_vector(rotation @ self._rotation.T) / dt
        event = False
        if self._velocity is not None and self._angular_velocity is not None:
            accel = _norm(velocity - self._velocity) / dt
            jump = accel * dt * dt
            omega_jump = _norm(angular_velocity - self._angular_velocity)
            metrics['acceleration'] = accel
            metrics['position_jump'] = jump
            metrics['angular_velocity_jump'] = omega_jump
            if jump > c.max_position_jump_m:
                reasons.append(POSITION_JUMP)
            if accel > c.max_acceleration:
                reasons.append(ACCELERATION_SPIKE)
            if omega_jump > c.max_angular_velocity_jump:
                reasons.append(ANGULAR_JUMP)
            event = (jump > c.max_position_jump_m or accel > c.max_acceleration
                     or omega_jump > c.max_angular_velocity_jump)
        if event:
            # Re-anchor here and keep the motion from before the event (its speed is not
            # real): a teleport that stays is flagged once, an outlier twice (out and back).
            # A second event in a row means the old motion is stale: forget it.
            self._events_in_row += 1
            keep = self._events_in_row == 1
            self._anchor(stamp_ns, position, rotation, self._velocity if keep else None,
                         self._angular_velocity if keep else None)
            return self._result(reasons, metrics)
        self._events_in_row = 0

        speed = _norm(velocity)
        angular_speed = _norm(angular_velocity)
        metrics['speed'] = speed
        metrics['angular_speed'] = angular_speed
        if self._speed.update(bad=speed > c.max_speed,
                              clear=speed <= c.max_speed * c.speed_clear_ratio):
            reasons.append(SPEED)
        if self._angular_speed.update(
                bad=angular_speed > c.max_angular_speed,
                clear=angular_speed <= c.max_angular_speed * c.speed_clear_ratio):
            reasons.append(ANGULAR_SPEED)
        self._anchor(stamp_ns, position, rotation, velocity, angular_velocity)
        return self._result(reasons, metrics)

    def _anchor(self, stamp_ns: int, position: FloatArray, rotation: FloatArray,
                velocity: FloatArray | None, angular_velocity: FloatArray | None) -> None:
        self._stamp_ns = stamp_ns
        self._position = position
        self._rotation = rotation
        self._velocity = velocity
        self._angular_velocity = angular_velocity

    @staticmethod
    def _result(reasons: list[str], metrics: dict[str, float]) -> CheckResult:
        level = Level.OK
        for reason in reasons:
            level = max(level, Level.WARN if reason in WARN_REASONS else Level.ERROR)
        return CheckResult(level=level, reasons=tuple(reasons), metrics=metrics)
