"""The one piece of code that turns a time-aligned frame into a policy observation.

Training samples from bags and live inference queries both call :func:`build_observation`,
so a policy sees exactly the same inputs offline and online (docs/design.md, The
observation contract).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.errors import ImageDecodeError, ObservationError
from robopocket_ros.geometry import pose9_from_matrix, relative


@dataclass(frozen=True)
class ObservationSpec:
    """Which observations a policy takes (part of its config and checkpoint).

    ``image_size`` None means no image. The TCP pose is expressed in the robot base frame
    (``reference``) as 9 values (position + 6-D rotation); extras keep their recorded order.
    ``arms`` () is a single-arm policy; two names (the rig's left arm, then its right) make
    a bimanual one, observing both arms (docs/policy.md, *Bimanual policies*).
    """

    image_size: int | None = 96
    tcp_pose: bool = True
    gripper: bool = True
    extras: tuple[str, ...] = ()
    arms: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.arms and (len(self.arms) != 2 or self.arms[0] == self.arms[1]):
            raise ObservationError(f'arms must be () or two different names (left, right), '
                                   f'got {list(self.arms)}')

    @property
    def arm_count(self) -> int:
        """How many arms the policy observes and acts for (1 or 2)."""
        return len(self.arms) or 1

    @property
    def image_shape(self) -> tuple[int, int, int] | None:
        """(H, W, 3) of the observation image: the arms' camera images side by side."""
        if self.image_size is None:
            return None
        return self.image_size, self.image_size * self.arm_count, 3

    def low_dim_size(self, extras_dims: Mapping[str, int]) -> int:
        """Length of the low-dimensional vector given each extras stream's length."""
        missing = [name for name in self.extras if name not in extras_dims]
        if missing:
            raise ObservationError(f'extras dims unknown for {missing}')
        n = self.arm_count
        poses = n + (n > 1)            # a rig adds the right TCP in the left TCP's frame
        return (9 * poses * self.tcp_pose + n * int(self.gripper)
                + n * sum(extras_dims[e] for e in self.extras))


@dataclass(frozen=True)
class TimedFrame:
    """One device's state at one instant: what a phone frame carries, aligned in time."""

    stamp_ns: int
    tcp_pose: npt.NDArray[np.float64]            # 4×4 in world
    gripper_width: float                          # metres
    jpeg: bytes | None = None
    extras: Mapping[str, npt.NDArray[np.float32]] = field(default_factory=dict)
    seq: int = -1
    valid: bool = True
    tracking: str | None = None                   # ARKit tracking state, where joined
    features: int | None = None                   # tracked feature count, where joined


@dataclass(frozen=True)
class Observation:
    """Policy input: an RGB image (H, W, 3) uint8 or None, and a float32 low-dim vector."""

    image: npt.NDArray[np.uint8] | None
    low_dim: npt.NDArray[np.float32]


def decode_jpeg(jpeg: bytes) -> npt.NDArray[np.uint8]:
    """RGB (H, W, 3) uint8 from JPEG bytes; raises ObservationError if undecodable."""
    data = np.frombuffer(jpeg, dtype=np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise ImageDecodeError(f'cannot decode JPEG image ({len(jpeg)} bytes)')
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def encode_jpeg(rgb: npt.NDArray[np.uint8], quality: int = 85) -> bytes:
    """JPEG bytes of an RGB (H, W, 3) uint8 image."""
    ok, buf = cv2.imencode('.jpg', cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ObservationError('JPEG encoding failed')
    return bytes(buf.tobytes())


def resize_square(rgb: npt.NDArray[np.uint8], size: int) -> npt.NDArray[np.uint8]:
    """Centre-crop to a square and resize to ``size``×``size`` (area interpolation)."""
    h, w = rgb.shape[:2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    crop = rgb[top:top + side, left:left + side]
    return np.ascontiguousarray(cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA))


RigFrames = Mapping[str, TimedFrame]
"""A rig's frames at one instant, by arm."""
RigReferences = Mapping[str, npt.NDArray[np.float64] | None]
"""Each arm's robot base pose in world (None: that arm's poses stay in world)."""


def build_observation(
    spec: ObservationSpec,
    frame: TimedFrame | RigFrames,
    reference: npt.NDArray[np.float64] | RigReferences | None = None,
) -> Observation:
    """The policy observation of one frame; ``reference`` is the robot base pose in world.

    A bimanual spec takes a rig's frames by arm and a reference by arm (or None).
    """
    if spec.arms:
        if not isinstance(frame, Mapping) or isinstance(reference, np.ndarray):
            raise ObservationError(f'a policy of arms {list(spec.arms)} takes one frame and '
                                   'one reference per arm')
        return _rig_observation(spec, frame, reference or {})
    if isinstance(frame, Mapping) or isinstance(reference, Mapping):
        raise ObservationError('a single-arm policy takes one frame and one reference')
    image = None if spec.image_size is None else _image(frame, spec.image_size)
    parts: list[npt.NDArray[np.float32]] = []
    if spec.tcp_pose:
        parts.append(_pose9(frame.tcp_pose, reference))
    if spec.gripper:
        parts.append(np.array([frame.gripper_width], dtype=np.float32))
    parts += _extras(spec, frame)
    return Observation(image=image, low_dim=_concat(parts))


def _rig_observation(spec: ObservationSpec, frames: RigFrames,
                     references: RigReferences) -> Observation:
    missing = [arm for arm in spec.arms if arm not in frames]
    if missing:
        raise ObservationError(f'no frame of arm(s) {missing} for a policy of arms '
                               f'{list(spec.arms)}')
    arm_frames = [frames[arm] for arm in spec.arms]
    image = None
    if spec.image_size is not None:
        size = spec.image_size
        image = np.ascontiguousarray(np.concatenate(
            [_image(f, size) for f in arm_frames], axis=1))
    parts: list[npt.NDArray[np.float32]] = []
    if spec.tcp_pose:
        parts += [_pose9(f.tcp_pose, references.get(arm))
                  for arm, f in zip(spec.arms, arm_frames, strict=True)]
        left, right = arm_frames
        parts.append(_pose9(right.tcp_pose, left.tcp_pose))
    if spec.gripper:
        parts.append(np.array([f.gripper_width for f in arm_frames], dtype=np.float32))
    for f in arm_frames:
        parts += _extras(spec, f)
    return Observation(image=image, low_dim=_concat(parts))


def _image(frame: TimedFrame, size: int) -> npt.NDArray[np.uint8]:
    if frame.jpeg is None:
        raise ObservationError(f'frame {frame.seq} has no image but the policy needs one')
    return resize_square(decode_jpeg(frame.jpeg), size)


def _pose9(pose: npt.NDArray[np.float64],
           reference: npt.NDArray[np.float64] | None) -> npt.NDArray[np.float32]:
    """The 9 values of ``pose`` seen from ``reference`` (world when None)."""
    local = pose if reference is None else relative(reference, pose)
    return pose9_from_matrix(local).astype(np.float32)


def _extras(spec: ObservationSpec, frame: TimedFrame) -> list[npt.NDArray[np.float32]]:
    out = []
    for name in spec.extras:
        if name not in frame.extras:
            raise ObservationError(f'frame {frame.seq} lacks extras {name!r}')
        out.append(np.asarray(frame.extras[name], dtype=np.float32).ravel())
    return out


def _concat(parts: list[npt.NDArray[np.float32]]) -> npt.NDArray[np.float32]:
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.float32)
