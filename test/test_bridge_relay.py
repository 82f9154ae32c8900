"""What the bridge relays to phones: checked, converted, throttled, paired."""

from __future__ import annotations

import numpy as np
import pytest

from robopocket_ros.bridge.relay import (
    FeedbackThrottle,
    ForesightPairer,
    FrameIndex,
    RelayError,
    episode_ack_message,
    foresight_message,
    replay_message,
)
from robopocket_ros.geometry import matrix_from_pose7
from robopocket_ros.trajectory import ForesightMeta, Trajectory

PATH = Trajectory(np.stack([matrix_from_pose7([0.1 * i, 0, 0, 0, 0, 0, 1]) for i in range(3)]),
                  np.zeros(3), 0.1)


def _meta(widths: list[float]) -> ForesightMeta:
    return ForesightMeta(query=1, frame_seq=2, model_version=None, widths=widths, dt=0.1,
                         exec_horizon=8, server_latency_ms=50.0)


def test_feedback_throttle_passes_rate_and_every_change_of_valid():
    throttle = FeedbackThrottle(rate_hz=10.0)
    admitted = [throttle.admit(valid, t * 20_000_000) for t, valid in enumerate(
        [True, True, True, True, True, False, False, True])]
    # Frames 20 ms apart, at most one per 100 ms, plus each flip of valid.
    assert admitted == [True, False, False, False, False, True, False, True]


def test_pairer_pairs_the_next_path_with_the_next_meta_in_either_order():
    pairer = ForesightPairer()
    assert pairer.add_meta(_meta([0.0] * 3)) is None
    pair = pairer.add_path(PATH)
    assert pair is not None and pair[0] is PATH
    assert pairer.add_path(PATH) is None


def test_foresight_with_widths_not_matching_the_path_is_refused():
    with pytest.raises(RelayError, match='2 widths for a path of 3 poses'):
        foresight_message(PATH, _meta([0.0, 0.0]), 7)


def test_foresight_path_outside_world_is_refused():
    other = Trajectory(PATH.poses, PATH.widths, 0.1, frame_id='robot_base')
    with pytest.raises(RelayError, match="must be in 'world'"):
        foresight_message(other, _meta([0.0] * 3), 7)


def test_episode_ack_with_unknown_status_is_refused():
    with pytest.raises(RelayError, match='status'):
        episode_ack_message({'episode': 'e1', 'action': 'stop', 'status': 'lost'})


def test_replay_with_disagreeing_lengths_is_refused():
    with pytest.raises(RelayError, match='they must agree'):
        replay_message({'episode': 'e1', 'poses': [[0, 0, 0, 0, 0, 0, 1]] * 2,
                        'gripper': [0.0], 'valid': [True, True], 'dt': 0.1})


def test_replay_with_bad_poses_is_refused():
    with pytest.raises(RelayError, match='replay poses'):
        replay_message({'episode': 'e1', 'poses': [[0, 0, 0]], 'gripper': [0.0],
                        'valid': [True], 'dt': 0.1})


def test_phone_subcommand_is_registered():
    from robopocket_ros.cli import build_parser

    args = build_parser().parse_args(['phone', '--replay', 'ep', '--token', 't'])
    assert (args.command, args.replay, args.url, args.speed) == (
        'phone', 'ep', 'ws://127.0.0.1:8765/v1', 1.0)


def test_frame_index_maps_a_published_stamp_back_to_the_phone_seq():
    index = FrameIndex(capacity=2)
    index.add(1_000, 41)
    index.add(2_000, 42)
    index.add(3_000, 43)
    assert index.seq_of(3_000) == 43
    assert index.seq_of(2_000) == 42
    with pytest.raises(RelayError, match='no recent frame'):
        index.seq_of(1_000)


def test_foresight_carries_the_phone_frame_seq_it_is_given():
    assert foresight_message(PATH, _meta([0.0] * 3), 42).frame_seq == 42
