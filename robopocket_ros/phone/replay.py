"""Replaying a recorded episode as its phone streamed it (``robopocket phone --replay``).

The bag holds what the bridge published: TCP poses in ROS world, gripper widths, JPEGs,
extras, the latched CameraInfo and robot base. A replay turns each TCP pose back into the
ARKit camera pose a phone would send (``C⁻¹ · T_world_tcp · T_camera_tcp⁻¹``, with the
``tcp_in_camera`` the replaying phone announces), so the bridge republishes the recorded
TCP poses exactly, and it keeps the recorded timing.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robopocket_ros.dataset import DatasetError, EpisodeMeta, EpisodeReader
from robopocket_ros.dataset.cdr import deserialize
from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.geometry import invert, matrix_to_pose7, world_to_arkit
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.phone.client import PhoneClient
from robopocket_ros.protocol import Pose7, pose_matrix
from robopocket_ros.wire.decode import camera_of
from robopocket_ros.wire.errors import WireError
from robopocket_ros.wire.topics import CAMERA_INFO, device_topic

DEFAULT_CAMERA = CameraModel('fisheye', 640, 480, 300.0, 300.0, 320.0, 240.0,
                             (0.0, 0.0, 0.0, 0.0))
"""Used when the episode has no CameraInfo recorded."""


@dataclass(frozen=True)
class ReplayFrame:
    """One frame to send: its time after the first frame, and what the phone sent."""

    offset_ns: int
    camera_pose: Pose7
    gripper_width: float
    image: bytes | None
    extras: dict[str, list[float]] = field(default_factory=dict)


@dataclass(frozen=True)
class ReplayPlan:
    """A recorded episode, ready to stream from one phone."""

    meta: EpisodeMeta
    device: str
    camera: CameraModel
    tcp_in_camera: Pose7
    robot_base: Pose7 | None
    frames: tuple[ReplayFrame, ...]


def _pose7(matrix: FloatArray) -> Pose7:
    p = matrix_to_pose7(matrix)
    return (float(p[0]), float(p[1]), float(p[2]), float(p[3]), float(p[4]), float(p[5]),
            float(p[6]))


def _camera(reader: EpisodeReader, device: str) -> CameraModel:
    topic = device_topic(device, CAMERA_INFO)
    last = None
    for raw in reader.messages([topic]):
        last = deserialize(raw.data, raw.msgtype)
    if last is None:
        return DEFAULT_CAMERA
    try:
        return camera_of(last)
    except WireError as exc:
        raise DatasetError(f'recorded CameraInfo: {exc}') from exc


def load_replay(episode_dir: Path | str, device: str | None = None,
                tcp_in_camera: Pose7 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)) -> ReplayPlan:
    """Read an episode bag into a replay plan (raises DatasetError for a bad bag)."""
    with EpisodeReader(Path(episode_dir)) as reader:
        dev = device or reader.meta.device
        frames = reader.frames(dev, images=True)
        if not frames:
            raise DatasetError(f'episode {reader.meta.episode_id} has no frames of {dev!r}')
        camera = _camera(reader, dev)
        base = reader.robot_base(dev)
        meta = reader.meta
    camera_to_tcp_inv = invert(pose_matrix(tcp_in_camera))
    first = frames[0].stamp_ns
    out: list[ReplayFrame] = []
    last_jpeg: bytes | None = None
    for f in frames:
        camera_pose = world_to_arkit(f.tcp_pose) @ camera_to_tcp_inv
        image = f.jpeg if f.jpeg is not None and f.jpeg is not last_jpeg else None
        last_jpeg = f.jpeg
        out.append(ReplayFrame(
            offset_ns=f.stamp_ns - first, camera_pose=_pose7(camera_pose),
            gripper_width=min(max(float(f.gripper_width), 0.0), 1.0), image=image,
            extras={k: [float(x) for x in np.asarray(v).ravel()] for k, v in f.extras.items()}))
    return ReplayPlan(meta=meta, device=dev, camera=camera, tcp_in_camera=tcp_in_camera,
                      robot_base=None if base is None else _pose7(world_to_arkit(base)),
                      frames=tuple(out))


async def stream_replay(phone: PhoneClient, plan: ReplayPlan, speed: float = 1.0,
                        record: bool = True) -> int:
    """Send the plan's frames at the recorded pace (÷ speed); returns frames sent.

    With ``record`` the frames are wrapped in an episode start/stop of the recorded kind,
    task and scene, so the dataset writer records them again as a new episode.
    """
    if plan.robot_base is not None:
        await phone.send_robot_base(plan.robot_base)
    episode = None
    if record:
        episode = await phone.start_episode(kind=plan.meta.kind, task=plan.meta.task,
                                            scene=plan.meta.scene)
    start_phone = phone.now_ns()
    start = time.monotonic()
    for frame in plan.frames:
        due = start + frame.offset_ns / 1e9 / speed
        await asyncio.sleep(max(0.0, due - time.monotonic()))
        await phone.send_frame(frame.camera_pose, gripper_width=frame.gripper_width,
                               image=frame.image, extras=frame.extras,
                               stamp_ns=start_phone + int(frame.offset_ns / speed))
    if episode is not None:
        await phone.stop_episode(episode, kind=plan.meta.kind)
    return len(plan.frames)
