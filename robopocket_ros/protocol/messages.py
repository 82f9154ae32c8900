"""Protocol v1 messages (docs/phone-protocol.md): the typed values, their names and limits.

Every message is a frozen dataclass with a literal ``type``; its fields are already checked
(:mod:`robopocket_ros.protocol.codec` packs and unpacks them). The value sets of the choice
fields are Literals (the episode vocabulary comes from :mod:`robopocket_ros.domain.events`); the
tuples the codec checks against are derived from them.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Final, Literal, TypeAlias, get_args

import numpy as np

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.events import Arm, EpisodeAction, EpisodeKind, Outcome, PhoneAction
from robopocket_ros.geometry import matrix_from_pose7, matrix_to_pose7
from robopocket_ros.geometry.poses import FloatArray

PROTOCOL_VERSION: Final = 1
PATH: Final = '/v1'
JPEG_MAGIC: Final = b'\xff\xd8\xff'

QUATERNION_TOLERANCE: Final = 1e-3
"""A quaternion is accepted when | ‖q‖ − 1 | ≤ this (float32 ARKit output passes easily)."""
MAX_POSITION_M: Final = 1000.0
MAX_GRIPPER_WIDTH_M: Final = 1.0
MAX_NAME_LENGTH: Final = 64
MAX_TEXT_LENGTH: Final = 256
MAX_TOKEN_LENGTH: Final = 256
MAX_EXTRAS: Final = 32
MAX_EXTRAS_LENGTH: Final = 1024
MAX_DISTORTION: Final = 8
MAX_IMAGE_SIDE: Final = 16384
MAX_STAMP_NS: Final = 2**63 - 1
MAX_LIST: Final = 4096
MAX_FEATURES: Final = 2**31 - 1
MAX_FORESIGHT_SAMPLES: Final = 64
"""Sampled plans one ``foresight`` may carry in ``samples``."""

RIG_PATTERN = re.compile(r'([a-z][a-z0-9_]*)?')
"""A rig name like a device name; empty means the phone is not part of a rig."""
EPISODE_ID_PATTERN = re.compile(r'[A-Za-z0-9][A-Za-z0-9_-]{0,63}')
"""Client episode ids (a uuid fits); they become directory names, so no dots or slashes."""

AckStatus = Literal['recording', 'saved', 'discarded', 'rejected']
"""The dataset writer's answer to an episode action."""
ACK_STATUSES: tuple[AckStatus, ...] = get_args(AckStatus)

Pose7: TypeAlias = tuple[float, float, float, float, float, float, float]


def pose_matrix(pose: Pose7) -> FloatArray:
    """The 4×4 matrix of a checked wire pose."""
    return matrix_from_pose7(pose)


def poses_to_wire(matrices: FloatArray) -> tuple[Pose7, ...]:
    """(N, 4, 4) poses as wire poses (helper for the bridge's foresight and replay)."""
    rows: list[list[float]] = (
        np.asarray(matrix_to_pose7(matrices), dtype=np.float64).reshape(-1, 7).tolist())
    return tuple((r[0], r[1], r[2], r[3], r[4], r[5], r[6]) for r in rows)


# ---- client → server -------------------------------------------------------------------

@dataclass(frozen=True)
class Hello:
    """First message of a session: who the phone is and how its camera looks."""

    protocol: int
    token: str
    device: str
    camera: CameraModel
    tcp_in_camera: Pose7
    rig: str = ''
    arm: Arm = 'single'
    user: str = ''
    want_samples: bool = False
    """Send this phone every sampled plan of a foresight (``Foresight.samples``)."""
    type: Literal['hello'] = 'hello'


@dataclass(frozen=True)
class Pong:
    """Answer to a ``ping``: the phone's receive and send times in its own clock."""

    id: int
    server_ns: int
    client_rx_ns: int
    client_tx_ns: int
    type: Literal['pong'] = 'pong'


@dataclass(frozen=True)
class Frame:
    """One tracked camera frame: pose, tracking state, gripper, optional JPEG and extras."""

    seq: int
    stamp_ns: int
    camera_pose: Pose7
    tracking: str
    features: int
    gripper_width: float
    image: bytes | None = None
    extras: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    type: Literal['frame'] = 'frame'


@dataclass(frozen=True)
class Episode:
    """Start, stop or discard a recording; ``stamp_ns`` (optional) is the press time. A stop
    may label the take (``outcome``, ``tags``)."""

    action: PhoneAction
    episode: str
    kind: EpisodeKind = 'demo'
    task: str = ''
    scene: str = ''
    stamp_ns: int | None = None
    outcome: Outcome | None = None
    tags: tuple[str, ...] = ()
    type: Literal['episode'] = 'episode'


@dataclass(frozen=True)
class Intervene:
    """The physical button: ask for a new foresight now."""

    stamp_ns: int
    type: Literal['intervene'] = 'intervene'


@dataclass(frozen=True)
class RobotBase:
    """Where the user placed the virtual robot's base, in ARKit world."""

    pose: Pose7
    stamp_ns: int | None = None
    type: Literal['robot_base'] = 'robot_base'


ClientMessage: TypeAlias = Hello | Pong | Frame | Episode | Intervene | RobotBase


# ---- server → client -------------------------------------------------------------------

@dataclass(frozen=True)
class Welcome:
    """The server accepted the hello."""

    session: str
    server_time_ns: int
    pred_horizon: int
    exec_horizon: int
    action_dt: float
    model_version: str | None
    protocol: int = PROTOCOL_VERSION
    type: Literal['welcome'] = 'welcome'


@dataclass(frozen=True)
class Ping:
    """Clock probe: the phone answers with a ``pong`` at once."""

    id: int
    server_ns: int
    type: Literal['ping'] = 'ping'


@dataclass(frozen=True)
class Foresight:
    """A predicted TCP path, in ARKit world, ready to draw; where the policy sampled several
    plans, how far they lie apart at each waypoint."""

    query: int
    frame_seq: int
    model_version: str | None
    poses: tuple[Pose7, ...]
    gripper: tuple[float, ...]
    dt: float
    exec_horizon: int
    server_latency_ms: float
    spread: tuple[float, ...] | None = None
    """Per waypoint, how far the sampled plans lie apart (m; None: not known)."""
    gripper_disagreement: tuple[float, ...] | None = None
    """Per waypoint, 0 when the samples agree on open or closed, 1 at an even split."""
    samples: tuple[tuple[Pose7, ...], ...] | None = None
    """Every sampled plan's waypoints (ARKit world); only to a phone whose hello asked."""
    type: Literal['foresight'] = 'foresight'


@dataclass(frozen=True)
class Feedback:
    """The validator's verdict on one frame."""

    seq: int
    valid: bool
    reasons: tuple[str, ...] = ()
    joints: tuple[float, ...] | None = None
    type: Literal['feedback'] = 'feedback'


@dataclass(frozen=True)
class EpisodeAck:
    """The dataset writer's answer to an episode action."""

    episode: str
    action: EpisodeAction
    status: AckStatus
    frames: int = 0
    invalid_frames: int = 0
    reason: str = ''
    device: str | None = None
    """On the acks of a rig take (both phones get each one): the device whose action is
    answered; None (absent) otherwise."""
    type: Literal['episode_ack'] = 'episode_ack'


@dataclass(frozen=True)
class Replay:
    """A recorded trajectory (ARKit world) for AR trajectory replay, after a save."""

    episode: str
    poses: tuple[Pose7, ...]
    gripper: tuple[float, ...]
    valid: tuple[bool, ...]
    dt: float
    type: Literal['replay'] = 'replay'


@dataclass(frozen=True)
class Model:
    """The inference server switched models (None: no model loaded)."""

    version: str | None
    type: Literal['model'] = 'model'


@dataclass(frozen=True)
class Error:
    """A recoverable error: the offending message was dropped, the session lives on."""

    code: str
    message: str
    seq: int | None = None
    type: Literal['error'] = 'error'


ServerMessage: TypeAlias = (Welcome | Ping | Foresight | Feedback | EpisodeAck | Replay | Model
                            | Error)
Message: TypeAlias = ClientMessage | ServerMessage
