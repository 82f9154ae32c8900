"""Building real episode bags for the dataset tests: phone-frame messages as CDR bytes."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
from rclpy.serialization import serialize_message

from robopocket_ros.dataset import DataRoot, EpisodeMeta, EpisodeRecord
from robopocket_ros.domain.observation import encode_jpeg
from robopocket_ros.domain.verdict import Level, Verdict
from robopocket_ros.geometry import matrix_from_pose7
from robopocket_ros.msg_adapters.diagnostics import verdicts_to_array
from robopocket_ros.msg_adapters.extras import extras_to_msg
from robopocket_ros.msg_adapters.gripper import gripper_to_msg
from robopocket_ros.msg_adapters.image import compressed_to_msg
from robopocket_ros.msg_adapters.pose import pose_stamped_to_msg
from robopocket_ros.wire.topics import (
    GRIPPER,
    IMAGE,
    ROBOT_BASE,
    TCP_POSE,
    VALIDITY,
    device_topic,
    extras_topic,
)

POSE_T = 'geometry_msgs/msg/PoseStamped'
GRIPPER_T = 'sensor_msgs/msg/JointState'
IMAGE_T = 'sensor_msgs/msg/CompressedImage'
EXTRAS_T = 'sensor_msgs/msg/JointState'
VALIDITY_T = 'diagnostic_msgs/msg/DiagnosticArray'

Message = tuple[str, str, bytes, int]
"""``(topic, msgtype, cdr bytes, log time ns)``."""


def pose_at(x: float, y: float = 0.0, z: float = 0.3, yaw: float = 0.0) -> npt.NDArray[np.float64]:
    """A 4×4 TCP pose at (x, y, z) turned ``yaw`` about z."""
    return matrix_from_pose7([x, y, z, 0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])


def jpeg_of(value: int, size: tuple[int, int] = (48, 64)) -> bytes:
    """A small JPEG of one grey level."""
    return encode_jpeg(np.full((*size, 3), value, dtype=np.uint8))


def frame_messages(
    device: str,
    stamp_ns: int,
    pose: npt.NDArray[np.float64],
    width: float,
    jpeg: bytes | None = None,
    extras: Mapping[str, Sequence[float]] | None = None,
    log_ns: int | None = None,
) -> list[Message]:
    """What the bridge publishes for one phone frame (image, pose, gripper, extras)."""
    log = stamp_ns if log_ns is None else log_ns
    out: list[Message] = []
    if jpeg is not None:
        msg = compressed_to_msg(jpeg, stamp_ns, f'{device}/camera_optical')
        out.append((device_topic(device, IMAGE), IMAGE_T, serialize_message(msg), log))
    out.append((device_topic(device, TCP_POSE), POSE_T,
                serialize_message(pose_stamped_to_msg(pose, stamp_ns, 'world')), log))
    out.append((device_topic(device, GRIPPER), GRIPPER_T,
                serialize_message(gripper_to_msg(width, stamp_ns)), log))
    for name, values in (extras or {}).items():
        out.append((extras_topic(device, name), EXTRAS_T,
                    serialize_message(extras_to_msg(values, stamp_ns, name)), log + 1000))
    return out


def robot_base_message(device: str, pose: npt.NDArray[np.float64], log_ns: int) -> Message:
    """A latched robot_base pose."""
    return (device_topic(device, ROBOT_BASE), POSE_T,
            serialize_message(pose_stamped_to_msg(pose, log_ns, 'world')), log_ns)


def validity_message(device: str, verdicts: Sequence[tuple[int, int, bool]],
                     log_ns: int) -> Message:
    """A validity array of ``(seq, stamp_ns, valid)`` verdicts."""
    vs = [Verdict(device=device, seq=seq, stamp_ns=stamp, valid=valid,
                  level=Level.OK if valid else Level.ERROR,
                  reasons=() if valid else ('unreachable',)) for seq, stamp, valid in verdicts]
    return (device_topic(device, VALIDITY), VALIDITY_T,
            serialize_message(verdicts_to_array(vs, log_ns)), log_ns)


def make_meta(episode_id: str, device: str = 'pocket_left', start_ns: int = 10**18,
              **kw: object) -> EpisodeMeta:
    """Start metadata of a test episode."""
    return EpisodeMeta(episode_id=episode_id, device=device, start_ns=start_ns,
                       client_episode=f'client-{episode_id}', **kw)  # type: ignore[arg-type]


def write_episode(root: DataRoot, meta: EpisodeMeta, messages: Sequence[Message],
                  status: str = 'complete') -> EpisodeRecord:
    """Record ``messages`` as one finished episode (the root must be acquired)."""
    writer = root.begin(meta)
    for topic, msgtype, data, log in messages:
        writer.write(topic, msgtype, data, log)
    stop = max((m[3] for m in messages), default=meta.start_ns)
    return writer.finish(status, stop)


def line_episode(device: str, start_ns: int, n: int, period_ns: int = 33_333_333,
                 images: bool = True) -> list[Message]:
    """``n`` frames moving 1 cm per frame along x, gripper width = 0.001 × frame index."""
    out: list[Message] = []
    for i in range(n):
        stamp = start_ns + i * period_ns
        out += frame_messages(device, stamp, pose_at(0.01 * i), 0.001 * i,
                              jpeg_of(i % 256) if images else None)
    return out


def bag_dirs(root: Path) -> list[str]:
    """Names of the episode directories under a data root."""
    episodes = root / 'episodes'
    return sorted(p.name for p in episodes.iterdir()) if episodes.is_dir() else []


def assert_index_rebuilds_identically(data: Path) -> None:
    """Rebuilding the data root's index from the bags alone gives the same file."""
    root = DataRoot(data)
    written = root.index_path.read_text()
    root.acquire()
    try:
        root.index_path.unlink()
        root.rebuild_index()
        assert root.index_path.read_text() == written
    finally:
        root.release()
