"""Bimanual expert episodes written as rig takes, in the dataset writer's bag format.

One bag per episode holds both arms' topics (``/<left device>/…`` and ``/<right device>/…``),
built per arm by :func:`~robopocket_ros.sim.recording.frame_messages`: each arm's robot base,
then one frame per control step (TCP pose, measured width, the ``bimanual_state`` extra),
both arms' frames of a step sharing one stamp. The metadata is a rig take's (docs/rigs.md,
*The bag*): ``rig``, ``devices`` [left, right], ``device`` and ``arm`` the left arm's.
State only: the wrist-camera renderer draws the block-sorting scene, not the bar and bag.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator, Sequence

from robopocket_ros.dataset import DataRoot, EpisodeMeta, EpisodeRecord
from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.sim.bimanual import BimanualConfig
from robopocket_ros.sim.bimanual_executor import arm_frame
from robopocket_ros.sim.bimanual_expert import BimanualSegment
from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.recording import (
    STEP_NS,
    Message,
    description_message,
    frame_messages,
    write_episode,
)
from robopocket_ros.validator.defaults import default_robot_model, default_validator


def arm_frames(segment: BimanualSegment, arm: int) -> Iterator[TimedFrame]:
    """Arm ``arm``'s frames of ``segment``, one per control step."""
    for k, state in enumerate(segment.states):
        yield arm_frame(state, arm, k * STEP_NS, k)


def bimanual_messages(segment: BimanualSegment, devices: tuple[str, str], start_ns: int,
                      config: BimanualConfig | None = None) -> Iterator[Message]:
    """Both arms' messages of ``segment`` in log-time order (the left arm's first per step)."""
    cfg = config or BimanualConfig()
    robot = default_robot_model()
    streams = [frame_messages(arm_frames(segment, arm), device, start_ns,
                              cfg.robot_base_pose(arm),
                              default_validator(device, cfg.robot_base_pose(arm), robot,
                                                check_tracking=False))
               for arm, device in enumerate(devices)]
    yield description_message(robot, start_ns)
    yield from heapq.merge(*streams, key=lambda message: message[3])


def record_bimanual(root: DataRoot, segments: Sequence[BimanualSegment], *, rig: str,
                    devices: tuple[str, str], user: str, task: str, start_ns: int,
                    prefix: str, config: BimanualConfig | None = None,
                    gap_s: float = 1.0) -> list[EpisodeRecord]:
    """Write each segment as one finished rig episode of ``devices`` (left, right).

    Episode ``i`` is ``<prefix>-<i>`` and starts ``gap_s`` after the previous one ended
    (``root`` must hold the writer lock).
    """
    if len(set(devices)) != 2:
        raise SimError(f'a rig take needs two different devices (left, right), got {devices}')
    records = []
    stamp = start_ns
    for i, segment in enumerate(segments):
        meta = EpisodeMeta(episode_id=f'{prefix}-{i:04d}', device=devices[0],
                           devices=devices, start_ns=stamp, client_episode=f'{prefix}-{i:04d}',
                           rig=rig, arm='left', user=user, task=task,
                           scene=f'seed-{segment.seed}', kind=segment.kind)
        record = write_episode(root, meta, bimanual_messages(segment, devices, stamp, config))
        records.append(record)
        stamp = record.meta.stop_ns + round(gap_s * 1e9)
    return records
