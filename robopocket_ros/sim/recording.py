"""Simulated episodes written straight into a data root, in the dataset writer's bag format.

Streaming demonstrations through the bridge happens in real time (the recorded stamps are
server time), so the demo synthesises the bulk of its expert demonstrations here instead:
the same topics, types and metadata the dataset writer records from the bridge (tcp_pose,
gripper, extras, robot_base, optionally the camera image), serialised with rosbags' CDR
serialiser, frames 100 ms apart. The extras streams are the caller's choice (``sim_state``
unless told otherwise), computed as the simulated phone computes them. The instant-PI
corrections always go through the system.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from robopocket_ros.dataset import DataRoot, EpisodeMeta, EpisodeRecord
from robopocket_ros.dataset.cdr import TYPESTORE
from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.geometry import matrix_to_pose7
from robopocket_ros.sim.corrections import Segment
from robopocket_ros.sim.executor import SimSensors, sim_frame
from robopocket_ros.sim.extras import SIM_STATE_EXTRA
from robopocket_ros.sim.render import Renderer
from robopocket_ros.sim.world import CONTROL_DT
from robopocket_ros.wire.topics import (
    EXTRAS_PREFIX,
    GRIPPER,
    GRIPPER_JOINT,
    IMAGE,
    ROBOT_BASE,
    TCP_POSE,
    WORLD_FRAME,
    device_topic,
    optical_frame,
)

Message = tuple[str, str, bytes, int]
"""``(topic, msgtype, CDR bytes, log time ns)``."""

_T = TYPESTORE.types
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
JOINT_STATE = 'sensor_msgs/msg/JointState'
COMPRESSED_IMAGE = 'sensor_msgs/msg/CompressedImage'
STEP_NS = round(CONTROL_DT * 1e9)


def _header(stamp_ns: int, frame_id: str) -> Any:
    stamp = _T['builtin_interfaces/msg/Time'](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return _T['std_msgs/msg/Header'](stamp=stamp, frame_id=frame_id)


def _pose_stamped(pose: npt.NDArray[np.float64], stamp_ns: int) -> bytes:
    x, y, z, qx, qy, qz, qw = (float(v) for v in matrix_to_pose7(pose))
    msg = _T[POSE_STAMPED](
        header=_header(stamp_ns, WORLD_FRAME),
        pose=_T['geometry_msgs/msg/Pose'](
            position=_T['geometry_msgs/msg/Point'](x=x, y=y, z=z),
            orientation=_T['geometry_msgs/msg/Quaternion'](x=qx, y=qy, z=qz, w=qw)))
    return bytes(TYPESTORE.serialize_cdr(msg, POSE_STAMPED))


def _joint_state(names: list[str], positions: npt.ArrayLike, stamp_ns: int) -> bytes:
    empty = np.zeros(0, np.float64)
    msg = _T[JOINT_STATE](header=_header(stamp_ns, ''), name=names,
                          position=np.asarray(positions, np.float64), velocity=empty,
                          effort=empty)
    return bytes(TYPESTORE.serialize_cdr(msg, JOINT_STATE))


def _gripper(width: float, stamp_ns: int) -> bytes:
    return _joint_state([GRIPPER_JOINT], [width], stamp_ns)


def _extras(name: str, values: npt.NDArray[np.float32], stamp_ns: int) -> bytes:
    """A stamped extras JointState, as msg_adapters.extras builds it (``name.i`` joints)."""
    return _joint_state([f'{name}.{i}' for i in range(values.size)], values, stamp_ns)


def _image(jpeg: bytes, stamp_ns: int, device: str) -> bytes:
    msg = _T[COMPRESSED_IMAGE](header=_header(stamp_ns, optical_frame(device)),
                               format='jpeg', data=np.frombuffer(jpeg, np.uint8))
    return bytes(TYPESTORE.serialize_cdr(msg, COMPRESSED_IMAGE))


def frame_messages(frames: Iterable[TimedFrame], device: str, start_ns: int,
                   robot_base: npt.NDArray[np.float64]) -> Iterator[Message]:
    """The messages the bridge would publish for ``device``'s ``frames``: the robot base,
    then frame k stamped ``start_ns + k`` control steps (its own stamp is ignored)."""
    yield device_topic(device, ROBOT_BASE), POSE_STAMPED, _pose_stamped(robot_base, start_ns), \
        start_ns
    for k, frame in enumerate(frames):
        stamp = start_ns + k * STEP_NS
        if frame.jpeg is not None:
            yield device_topic(device, IMAGE), COMPRESSED_IMAGE, _image(
                frame.jpeg, stamp, device), stamp
        yield device_topic(device, TCP_POSE), POSE_STAMPED, _pose_stamped(
            frame.tcp_pose, stamp), stamp
        yield device_topic(device, GRIPPER), JOINT_STATE, _gripper(frame.gripper_width,
                                                                   stamp), stamp
        for name, values in frame.extras.items():
            yield device_topic(device, EXTRAS_PREFIX + name), JOINT_STATE, _extras(
                name, values, stamp), stamp


def segment_messages(segment: Segment, device: str, start_ns: int,
                     robot_base: npt.NDArray[np.float64],
                     renderer: Renderer | None = None,
                     extras: Sequence[str] = (SIM_STATE_EXTRA,)) -> Iterator[Message]:
    """The messages the bridge would publish for ``segment``: one frame per control step,
    with the simulated ``extras`` streams (``executor.SimSensors``) of its layout seed, their
    memory warmed on the segment's ``context``."""
    sensors = SimSensors(extras, segment.seed)
    for scene in segment.context:
        sensors.note(scene)
    frames = (sim_frame(scene, renderer, seq=k, sensors=sensors)
              for k, scene in enumerate(segment.states))
    return frame_messages(frames, device, start_ns, robot_base)


def write_episode(root: DataRoot, meta: EpisodeMeta,
                  messages: Iterable[Message]) -> EpisodeRecord:
    """Write ``messages`` as one finished (``complete``) episode of ``meta``, stopped at the
    last message (``root`` must hold the writer lock)."""
    writer = root.begin(meta)
    last = meta.start_ns
    for topic, msgtype, data, log in messages:
        writer.write(topic, msgtype, data, log)
        last = log
    return writer.finish('complete', last)


def record_segments(root: DataRoot, segments: Sequence[Segment], *, device: str,
                    user: str, task: str, robot_base: npt.NDArray[np.float64],
                    start_ns: int, prefix: str, renderer: Renderer | None = None,
                    gap_s: float = 1.0, extras: Sequence[str] = (SIM_STATE_EXTRA,)
                    ) -> list[EpisodeRecord]:
    """Write each segment as one finished episode (``root`` must hold the writer lock).

    Episode ``i`` is ``<prefix>-<i>`` and starts ``gap_s`` after the previous one ended;
    every frame carries the simulated ``extras`` streams (``sim_state`` by default).
    """
    records = []
    stamp = start_ns
    for i, segment in enumerate(segments):
        meta = EpisodeMeta(episode_id=f'{prefix}-{i:04d}', device=device, start_ns=stamp,
                           client_episode=f'{prefix}-{i:04d}', user=user, task=task,
                           scene=f'seed-{segment.seed}', kind=segment.kind)
        record = write_episode(root, meta, segment_messages(segment, device, stamp,
                                                            robot_base, renderer, extras))
        records.append(record)
        stamp = record.meta.stop_ns + round(gap_s * 1e9)
    return records
