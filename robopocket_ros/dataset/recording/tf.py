"""The TF an episode's recorded messages imply: ``/tf`` and ``/tf_static`` in every bag.

The episode writer derives them while it records (tf2_msgs/msg/TFMessage, serialised with
the rosbags type store, so any MCAP reader decodes them with the embedded definition):

- every ``tcp_pose`` of a device gives one ``/tf`` message ``world → <device>/tcp`` with
  the pose's header stamp, logged at the pose's log time;
- a device's ``camera/tcp_to_camera`` (``<device>/tcp → <device>/camera_optical``) and
  ``robot_base`` (``world → <device>/robot_base``) give one ``/tf_static`` message (transient
  local) carrying all the episode's static transforms known so far, whenever one of them
  changes. The recorder writes the latched values at the start of every episode, so each
  bag starts with them;
- the URDF on ``/robot_description`` (std_msgs/String) adds to ``/tf_static``, per device,
  ``<device>/robot_base → <device>/robot/<root link>`` (identity: the robot hangs from
  where the phone placed it) and every link behind a fixed joint in its parent (stamp 0);
  then every ``robot/joint_states`` gives one ``/tf`` message with the other links in their
  parents (``<device>/robot/<link>``), with the JointState's stamp. Without a URDF, or for
  joint names it does not have, no link TF is derived (a JointState naming unknown joints
  is skipped, with one warning per device and episode).

A rig take (two devices, ``(left, right)``) hangs the right arm under its own AR world:
its ``tcp`` and ``robot_base`` are children of ``<right>/world``, and ``/tf_static`` holds
``world → <right>/world``: the identity (the arms share one world) until the take records
the rig's ``/rig/<rig>/right_world_in_left``, then that transform, updated at each new one.

Derived messages are not counted in ``EpisodeMeta.message_count``; crash recovery drops
them from a salvaged bag and derives them again from what it rewrites.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from robopocket_ros.dataset.cdr import TYPESTORE, deserialize
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.kinematics import KinematicsError
from robopocket_ros.kinematics.links import LinkPair, RobotLinks
from robopocket_ros.wire.topics import (
    CAMERA_EXTRINSIC,
    JOINT_STATES,
    RIG_RIGHT_IN_LEFT,
    ROBOT_BASE,
    ROBOT_DESCRIPTION,
    TCP_POSE,
    TF,
    TF_STATIC,
    WORLD_FRAME,
    device_world_frame,
    rig_topic,
    robot_base_frame,
    robot_link_frame,
    split_device_topic,
    tcp_frame,
)

LOG = logging.getLogger(__name__)

TF_TYPE = 'tf2_msgs/msg/TFMessage'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
TRANSFORM_STAMPED = 'geometry_msgs/msg/TransformStamped'
JOINT_STATE = 'sensor_msgs/msg/JointState'
STRING = 'std_msgs/msg/String'
DERIVED_TOPICS = frozenset({TF, TF_STATIC})
"""Topics the episode writer derives itself (never written by a caller)."""
_ZERO = QosTime(0, 0)
TF_QOS = Qos(QosHistory.KEEP_LAST, 100, QosReliability.RELIABLE, QosDurability.VOLATILE,
             _ZERO, _ZERO, QosLiveliness.AUTOMATIC, _ZERO, False)
"""``/tf`` as tf2's broadcaster offers it: reliable, keep last 100, volatile."""
LATCHED_QOS = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE,
                  QosDurability.TRANSIENT_LOCAL, _ZERO, _ZERO, QosLiveliness.AUTOMATIC,
                  _ZERO, False)
"""Latched (reliable, keep last 1, transient local): ``/tf_static`` as tf2's static
broadcaster offers it, and ``/robot_description`` as the validator does."""
_TYPES = TYPESTORE.types


@dataclass(frozen=True)
class TfMessage:
    """One derived message: its topic, CDR bytes and the QoS to record it with."""

    topic: str
    data: bytes
    qos: Qos


def _tf_bytes(transforms: list[Any]) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(_TYPES[TF_TYPE](transforms=transforms), TF_TYPE))


_U32 = struct.Struct('<I')
_LITTLE_ENDIAN = (b'\x00\x01', b'\x00\x03')


def _align(offset: int, size: int) -> int:
    return (offset + size - 1) // size * size


def pose_tf_bytes(pose_cdr: bytes | memoryview, child: str, parent: str | None = None
                  ) -> bytes | None:
    """The CDR of a TFMessage holding ``parent → child`` (``parent`` None: the header's
    ``frame_id``) for the pose of a little-endian PoseStamped's CDR, assembled from its
    bytes (the writer's hot path: one per recorded frame); None for bytes it does not take,
    which the caller decodes."""
    raw = bytes(pose_cdr)
    if raw[:2] not in _LITTLE_ENDIAN or len(raw) < 16:
        return None
    length = _U32.unpack_from(raw, 12)[0]        # header.frame_id, with its NUL
    values = 4 + _align(12 + length, 8)          # the 7 doubles (payload aligned to 8)
    if length < 1 or len(raw) < values + 56:
        return None
    name = child.encode() + b'\0'
    if parent is None:
        head = _U32.pack(1) + raw[4:16 + length]     # one transform; stamp and frame_id
    else:
        frame = parent.encode() + b'\0'
        head = _U32.pack(1) + raw[4:12] + _U32.pack(len(frame)) + frame
    child_at = _align(len(head), 4)
    body = head.ljust(child_at, b'\0') + _U32.pack(len(name)) + name
    return b'\x00\x01\x00\x00' + body.ljust(_align(len(body), 8), b'\0') + \
        raw[values:values + 56]


def _pose_transform(pose: Any, child: str, parent: str | None = None) -> Any:
    """The TransformStamped ``parent → child`` (None: ``header.frame_id``) of a PoseStamped,
    values as they are."""
    p = pose.pose.position
    translation = _TYPES['geometry_msgs/msg/Vector3'](x=p.x, y=p.y, z=p.z)
    header = pose.header if parent is None else _TYPES['std_msgs/msg/Header'](
        stamp=pose.header.stamp, frame_id=parent)
    return _TYPES[TRANSFORM_STAMPED](
        header=header, child_frame_id=child,
        transform=_TYPES['geometry_msgs/msg/Transform'](translation=translation,
                                                         rotation=pose.pose.orientation))


def _transforms(stamp: Any, frames: list[tuple[str, str]], poses: FloatArray) -> list[Any]:
    """The TransformStamped ``parent → child`` of each ``(parent, child)`` frame pair, from
    the child's pose in the parent (rows ``[x, y, z, qx, qy, qz, qw]``)."""
    out = []
    for (parent, child), (x, y, z, qx, qy, qz, qw) in zip(frames, poses.tolist(), strict=True):
        transform = _TYPES['geometry_msgs/msg/Transform'](
            translation=_TYPES['geometry_msgs/msg/Vector3'](x=x, y=y, z=z),
            rotation=_TYPES['geometry_msgs/msg/Quaternion'](x=qx, y=qy, z=qz, w=qw))
        out.append(_TYPES[TRANSFORM_STAMPED](
            header=_TYPES['std_msgs/msg/Header'](stamp=stamp, frame_id=parent),
            child_frame_id=child, transform=transform))
    return out


def _frames(device: str, pairs: tuple[LinkPair, ...]) -> list[tuple[str, str]]:
    return [(robot_link_frame(device, p), robot_link_frame(device, c)) for p, c in pairs]


_STAMP_ZERO = _TYPES['builtin_interfaces/msg/Time'](sec=0, nanosec=0)
_IDENTITY7 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


class EpisodeTf:
    """Derives the TF messages of one episode's devices from the messages recorded
    (``devices`` ``(left, right)`` and ``rig``: a rig take's)."""

    def __init__(self, devices: Sequence[str], rig: str = '') -> None:
        self._devices = frozenset(devices)
        self._static: dict[str, Any] = {}     # child frame → transform, every device
        self._parents: dict[str, str] = {}    # device → its tcp's and robot base's parent
        self._alignment = ''
        if rig and len(devices) == 2:
            right = devices[1]
            self._parents[right] = device_world_frame(right)
            self._alignment = rig_topic(rig, RIG_RIGHT_IN_LEFT)
            self._static[device_world_frame(right)] = _transforms(
                _STAMP_ZERO, [(WORLD_FRAME, device_world_frame(right))],
                np.array([_IDENTITY7]))[0]
        self._urdf: str | None = None
        self._links: RobotLinks | None = None
        self._moving: dict[str, list[tuple[str, str]]] = {}   # device → moving frame pairs
        self._warned: set[str] = set()        # devices warned about their joint names

    def derive(self, topic: str, msgtype: str, data: bytes | memoryview) -> TfMessage | None:
        """The TF message a recorded message implies, or None; raises ``CdrError`` for
        bytes that are not the message they claim to be."""
        if topic == ROBOT_DESCRIPTION and msgtype == STRING:
            return self._describe(str(deserialize(data, msgtype).data))
        if topic == self._alignment and msgtype == TRANSFORM_STAMPED:
            value = deserialize(data, msgtype)       # <left>/world → <right>/world
            transform = _TYPES[TRANSFORM_STAMPED](
                header=_TYPES['std_msgs/msg/Header'](stamp=value.header.stamp,
                                                     frame_id=WORLD_FRAME),
                child_frame_id=value.child_frame_id, transform=value.transform)
            return self._add_static(transform)
        split = split_device_topic(topic)
        if split is None or split[0] not in self._devices:
            return None
        device, name = split
        parent = self._parents.get(device)
        if name == TCP_POSE and msgtype == POSE_STAMPED:
            fast = pose_tf_bytes(data, tcp_frame(device), parent)
            if fast is not None:
                return TfMessage(TF, fast, TF_QOS)
            pose = deserialize(data, msgtype)
            return TfMessage(TF, _tf_bytes([_pose_transform(pose, tcp_frame(device), parent)]),
                             TF_QOS)
        if name == JOINT_STATES and msgtype == JOINT_STATE:
            return self._links_tf(device, deserialize(data, msgtype))
        if name == ROBOT_BASE and msgtype == POSE_STAMPED:
            return self._add_static(_pose_transform(deserialize(data, msgtype),
                                                    robot_base_frame(device), parent))
        if name == CAMERA_EXTRINSIC and msgtype == TRANSFORM_STAMPED:
            return self._add_static(deserialize(data, msgtype))
        return None

    def _add_static(self, transform: Any) -> TfMessage | None:
        """``/tf_static`` with ``transform`` in it, None if it holds that already."""
        if self._static.get(transform.child_frame_id) == transform:
            return None
        self._static[transform.child_frame_id] = transform
        return self._static_message()

    def _static_message(self) -> TfMessage:
        return TfMessage(TF_STATIC, _tf_bytes(list(self._static.values())), LATCHED_QOS)

    def _describe(self, urdf: str) -> TfMessage | None:
        """A new robot description: its static transforms replace the previous robot's."""
        if urdf == self._urdf:
            return None
        self._urdf = urdf
        self._moving.clear()
        try:
            links = RobotLinks(urdf)
        except KinematicsError as exc:
            LOG.warning('%s: %s; no robot link TF is derived', ROBOT_DESCRIPTION, exc)
            links = None
        self._links = links
        robot = tuple(robot_link_frame(d, '') for d in self._devices)
        static = {k: v for k, v in self._static.items() if not k.startswith(robot)}
        if links is not None:
            poses = np.concatenate([[_IDENTITY7], links.fixed_poses])
            for device in sorted(self._devices):
                self._moving[device] = _frames(device, links.moving)
                frames = [(robot_base_frame(device), robot_link_frame(device, links.root)),
                          *_frames(device, links.fixed)]
                static.update((t.child_frame_id, t)
                              for t in _transforms(_STAMP_ZERO, frames, poses))
        if static == self._static:
            return None
        self._static = static
        return self._static_message()

    def _links_tf(self, device: str, joints: Any) -> TfMessage | None:
        """``/tf`` of the moving links at a JointState's positions (None without a URDF)."""
        links = self._links
        if links is None or not links.moving:
            return None
        try:
            poses = links.moving_poses(joints.name, np.asarray(joints.position).tolist())
        except KinematicsError as exc:
            if device not in self._warned:
                self._warned.add(device)
                LOG.warning('%s: %s; its robot link TF is not derived (warned once per '
                            'episode)', device, exc)
            return None
        transforms = _transforms(joints.header.stamp, self._moving[device], poses)
        return TfMessage(TF, _tf_bytes(transforms), TF_QOS)
