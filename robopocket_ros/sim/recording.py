"""Simulated episodes written straight into a data root, in the dataset writer's bag format.

Streaming demonstrations through the bridge happens in real time (the recorded stamps are
server time), so the demo synthesises the bulk of its expert demonstrations here instead:
the same topics, types and metadata the dataset writer records from the bridge and the
validator, serialised with rosbags' CDR serialiser, frames 100 ms apart: the latched
``/robot_description``, ``robot_base``, ``camera/camera_info`` and ``camera/tcp_to_camera``
at the start, then per frame ``tcp_pose``, ``gripper``, the extras, the validator's
``validity`` verdict and ``robot/joint_states`` (its IK solution, from
:func:`~robopocket_ros.validator.defaults.default_validator`: the validator node's
defaults; the kinematic and gripper checks only, the simulated pose being exact and the
tracking checks' thresholds made for a 30–60 Hz SLAM stream, not 10 Hz), the tracking
state (``normal``, 400 features) and the camera image when a renderer is given (rendering
and encoding every frame is what a state policy's synthesis saves). The extras streams are
the caller's choice (``sim_state`` unless told otherwise), computed as the simulated phone
computes them. The instant-PI corrections always go through the system.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt

from robopocket_ros.dataset import DataRoot, EpisodeMeta, EpisodeRecord
from robopocket_ros.dataset.cdr import TYPESTORE
from robopocket_ros.dataset.reading.replay import is_latched
from robopocket_ros.dataset.recording.tf import LATCHED_QOS, STRING, TRANSFORM_STAMPED
from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.domain.verdict import Verdict
from robopocket_ros.geometry import matrix_to_pose7
from robopocket_ros.kinematics import RobotModel
from robopocket_ros.sim.corrections import Segment
from robopocket_ros.sim.executor import SimSensors, sim_frame
from robopocket_ros.sim.extras import SIM_STATE_EXTRA
from robopocket_ros.sim.render import DEFAULT_CAMERA, CameraMount, Renderer
from robopocket_ros.sim.world import CONTROL_DT
from robopocket_ros.validator.defaults import default_robot_model, default_validator
from robopocket_ros.validator.device import DeviceValidator
from robopocket_ros.wire.encode import (
    StatusFields,
    camera_info_fields,
    tracking_fields,
    verdict_fields,
)
from robopocket_ros.wire.topics import (
    CAMERA_EXTRINSIC,
    CAMERA_INFO,
    EPISODE,
    EXTRAS_PREFIX,
    GRIPPER,
    GRIPPER_JOINT,
    IMAGE,
    JOINT_STATES,
    ROBOT_BASE,
    ROBOT_DESCRIPTION,
    TCP_POSE,
    TRACKING,
    VALIDITY,
    WORLD_FRAME,
    device_topic,
    optical_frame,
    tcp_frame,
)

Message = tuple[str, str, bytes, int]
"""``(topic, msgtype, CDR bytes, log time ns)``."""

_T = TYPESTORE.types
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
JOINT_STATE = 'sensor_msgs/msg/JointState'
COMPRESSED_IMAGE = 'sensor_msgs/msg/CompressedImage'
CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'
DIAGNOSTIC_STATUS = 'diagnostic_msgs/msg/DiagnosticStatus'
FEATURES = 400
"""The tracked feature count every simulated frame reports (as the simulated phone)."""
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


def _camera_info(camera: CameraModel, stamp_ns: int, device: str) -> bytes:
    f = camera_info_fields(camera)
    roi = _T['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0, width=0,
                                                 do_rectify=False)
    msg = _T[CAMERA_INFO_TYPE](header=_header(stamp_ns, optical_frame(device)),
                               height=f.height, width=f.width,
                               distortion_model=f.distortion_model,
                               d=np.asarray(f.d, np.float64), k=f.k, r=f.r, p=f.p,
                               binning_x=0, binning_y=0, roi=roi)
    return bytes(TYPESTORE.serialize_cdr(msg, CAMERA_INFO_TYPE))


def _tcp_to_camera(mount: CameraMount, stamp_ns: int, device: str) -> bytes:
    x, y, z, qx, qy, qz, qw = (float(v) for v in matrix_to_pose7(mount.optical_in_tcp))
    msg = _T[TRANSFORM_STAMPED](
        header=_header(stamp_ns, tcp_frame(device)), child_frame_id=optical_frame(device),
        transform=_T['geometry_msgs/msg/Transform'](
            translation=_T['geometry_msgs/msg/Vector3'](x=x, y=y, z=z),
            rotation=_T['geometry_msgs/msg/Quaternion'](x=qx, y=qy, z=qz, w=qw)))
    return bytes(TYPESTORE.serialize_cdr(msg, TRANSFORM_STAMPED))


def _status(f: StatusFields) -> Any:
    return _T[DIAGNOSTIC_STATUS](
        level=int(f.level), name=f.name, message=f.message, hardware_id=f.hardware_id,
        values=[_T['diagnostic_msgs/msg/KeyValue'](key=k, value=v) for k, v in f.values])


def _validity(verdict: Verdict) -> bytes:
    msg = _T[DIAGNOSTIC_ARRAY](header=_header(verdict.stamp_ns, ''),
                               status=[_status(verdict_fields(verdict))])
    return bytes(TYPESTORE.serialize_cdr(msg, DIAGNOSTIC_ARRAY))


def _tracking(device: str, stamp_ns: int) -> bytes:
    status = _status(tracking_fields(device, 'normal', FEATURES, stamp_ns))
    return bytes(TYPESTORE.serialize_cdr(status, DIAGNOSTIC_STATUS))


def event_message(event: EpisodeEvent) -> Message:
    """The bridge's ``episode`` event, logged at its stamp."""
    data = bytes(TYPESTORE.serialize_cdr(_T[STRING](data=event.to_json()), STRING))
    return device_topic(event.device, EPISODE), STRING, data, event.stamp_ns


def description_message(model: RobotModel, log_ns: int) -> Message:
    """``/robot_description``: the URDF the validator latches."""
    msg = _T[STRING](data=model.urdf_path.read_text('utf8'))
    return ROBOT_DESCRIPTION, STRING, bytes(TYPESTORE.serialize_cdr(msg, STRING)), log_ns


def frame_messages(frames: Iterable[TimedFrame], device: str, start_ns: int,
                   robot_base: npt.NDArray[np.float64],
                   validator: DeviceValidator | None = None,
                   camera: CameraModel = DEFAULT_CAMERA,
                   mount: CameraMount | None = None) -> Iterator[Message]:
    """The messages the bridge (and, given its ``validator``, the validator) would publish
    for ``device``'s ``frames``: the latched robot base, camera info and camera extrinsic,
    then frame k stamped ``start_ns + k`` control steps (its own stamp is ignored)."""
    yield device_topic(device, ROBOT_BASE), POSE_STAMPED, _pose_stamped(robot_base, start_ns), \
        start_ns
    yield device_topic(device, CAMERA_INFO), CAMERA_INFO_TYPE, _camera_info(
        camera, start_ns, device), start_ns
    yield device_topic(device, CAMERA_EXTRINSIC), TRANSFORM_STAMPED, _tcp_to_camera(
        mount or CameraMount(), start_ns, device), start_ns
    for k, frame in enumerate(frames):
        stamp = start_ns + k * STEP_NS
        if frame.jpeg is not None:
            yield device_topic(device, IMAGE), COMPRESSED_IMAGE, _image(
                frame.jpeg, stamp, device), stamp
        yield device_topic(device, TCP_POSE), POSE_STAMPED, _pose_stamped(
            frame.tcp_pose, stamp), stamp
        yield device_topic(device, TRACKING), DIAGNOSTIC_STATUS, _tracking(device, stamp), stamp
        yield device_topic(device, GRIPPER), JOINT_STATE, _gripper(frame.gripper_width,
                                                                   stamp), stamp
        for name, values in frame.extras.items():
            yield device_topic(device, EXTRAS_PREFIX + name), JOINT_STATE, _extras(
                name, values, stamp), stamp
        if validator is not None:
            verdict = validator.check(frame.tcp_pose, stamp, gripper_width=frame.gripper_width)
            yield device_topic(device, VALIDITY), DIAGNOSTIC_ARRAY, _validity(verdict), stamp
            if verdict.joints is not None:
                yield device_topic(device, JOINT_STATES), JOINT_STATE, _joint_state(
                    list(validator.model.joint_names), verdict.joints, stamp), stamp


def segment_messages(segment: Segment, meta: EpisodeMeta,
                     robot_base: npt.NDArray[np.float64],
                     renderer: Renderer | None = None,
                     extras: Sequence[str] = (SIM_STATE_EXTRA,),
                     model: RobotModel | None = None) -> Iterator[Message]:
    """The messages the bridge and the validator (checking with ``model``, default the
    default robot) would publish for ``segment`` recorded as ``meta``: the start event, one
    frame per control step with the simulated ``extras`` streams (``executor.SimSensors``)
    of its layout seed, their memory warmed on the segment's ``context``, and the stop
    event."""
    robot = model or default_robot_model()
    sensors = SimSensors(extras, segment.seed)
    for scene in segment.context:
        sensors.note(scene)
    frames = (sim_frame(scene, renderer, seq=k, sensors=sensors)
              for k, scene in enumerate(segment.states))
    event = EpisodeEvent('start', meta.client_episode, meta.device, meta.start_ns,
                         meta.kind, meta.task, meta.scene, meta.user)
    yield event_message(event)
    yield description_message(robot, meta.start_ns)
    camera, mount = (DEFAULT_CAMERA, None) if renderer is None else (renderer.camera,
                                                                     renderer.mount)
    validator = default_validator(meta.device, robot_base, robot, check_tracking=False)
    yield from frame_messages(frames, meta.device, meta.start_ns, robot_base, validator,
                              camera, mount)
    count = len(segment.states)
    yield event_message(replace(event, action='stop', frames=count,
                                stamp_ns=meta.start_ns + (count - 1) * STEP_NS))


def write_episode(root: DataRoot, meta: EpisodeMeta,
                  messages: Iterable[Message]) -> EpisodeRecord:
    """Write ``messages`` as one finished (``complete``) episode of ``meta``, stopped at the
    last message (``root`` must hold the writer lock)."""
    writer = root.begin(meta)
    last = meta.start_ns
    for topic, msgtype, data, log in messages:
        latched = is_latched(topic) or topic == ROBOT_DESCRIPTION
        writer.write(topic, msgtype, data, log, (LATCHED_QOS,) if latched else ())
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
    model = default_robot_model()
    for i, segment in enumerate(segments):
        meta = EpisodeMeta(episode_id=f'{prefix}-{i:04d}', device=device, start_ns=stamp,
                           client_episode=f'{prefix}-{i:04d}', user=user, task=task,
                           scene=f'seed-{segment.seed}', kind=segment.kind)
        record = write_episode(root, meta, segment_messages(
            segment, meta, robot_base, renderer, extras, model))
        records.append(record)
        stamp = record.meta.stop_ns + round(gap_s * 1e9)
    return records
