"""What the bridge relays to phones: checked, converted, throttled, paired."""

from __future__ import annotations

from dataclasses import replace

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
from robopocket_ros.domain.trajectory import ForesightMeta, ForesightPath
from robopocket_ros.geometry import matrix_from_pose7
from robopocket_ros.geometry.frames import world_to_arkit

S = 1_000_000_000
PATH = ForesightPath(0, np.stack([matrix_from_pose7([0.1 * i, 0, 0, 0, 0, 0, 1])
                                  for i in range(3)]), np.arange(1, 4) * S // 10)


def _meta(widths: list[float], query: int = 1, stamp_ns: int = 0) -> ForesightMeta:
    return ForesightMeta(query=query, stamp_ns=stamp_ns, model_version=None, widths=widths,
                         dt=0.1, exec_horizon=8, server_latency_ms=50.0)


def _halves(query: int) -> tuple[ForesightPath, ForesightMeta]:
    """Query ``query``'s foresight, predicted from the frame at ``query`` s: its poses (x)
    and widths both say which query they belong to."""
    stamp = query * S
    poses = np.stack([matrix_from_pose7([query, 0.01 * i, 0, 0, 0, 0, 1]) for i in range(4)])
    path = ForesightPath(stamp, poses, stamp + np.arange(1, 5) * S // 10)
    return path, _meta([query / 1000] * 4, query, stamp)


def test_feedback_throttle_passes_rate_and_every_change_of_valid():
    throttle = FeedbackThrottle(rate_hz=10.0)
    admitted = [throttle.admit(valid, t * 20_000_000) for t, valid in enumerate(
        [True, True, True, True, True, False, False, True])]
    # Frames 20 ms apart, at most one per 100 ms, plus each flip of valid.
    assert admitted == [True, False, False, False, False, True, False, True]


def test_pairer_pairs_the_halves_of_one_key_in_either_order():
    pairer = ForesightPairer()
    (path1, meta1), (path2, meta2) = _halves(1), _halves(2)
    assert pairer.add_meta(meta1) is None
    assert pairer.add_path(path2) is None
    assert pairer.add_path(path1) == (path1, meta1)
    assert pairer.add_meta(meta2) == (path2, meta2)
    assert pairer.dropped == 0


def test_one_lost_meta_costs_its_own_foresight_only():
    frames, pairer, sent = FrameIndex(), ForesightPairer(), []
    for query in range(1, 21):
        frames.add(query * S, 100 + query)
        path, meta = _halves(query)
        if query == 4:
            arrivals: list = [path]                   # its meta is lost (then 5's comes first)
        elif query % 2:
            arrivals = [meta, path]
        else:
            arrivals = [path, meta]
        for half in arrivals:
            pair = (pairer.add_path(half) if isinstance(half, ForesightPath)
                    else pairer.add_meta(half))
            if pair is not None:
                sent.append(foresight_message(*pair, frames.seq_of(pair[0].stamp_ns)))
    assert [f.query for f in sent] == [q for q in range(1, 21) if q != 4]
    for f in sent:
        path, meta = _halves(f.query)
        assert f.frame_seq == 100 + f.query
        assert f.gripper == tuple(meta.widths)
        np.testing.assert_allclose(matrix_from_pose7(np.array(f.poses)),
                                   world_to_arkit(path.poses), atol=1e-9)
    assert (pairer.dropped, pairer.last_dropped) == (
        1, 'the path of stamp 4000000000: the foresight of stamp 5000000000 came whole after it')


def test_two_queries_of_one_frame_pair_query_by_query_not_crosswise():
    pairer = ForesightPairer()
    path5, meta5 = _halves(5)
    poses6 = np.stack([matrix_from_pose7([6, 0.01 * i, 0, 0, 0, 0, 1]) for i in range(4)])
    path6 = ForesightPath(path5.stamp_ns, poses6, path5.stamps_ns)  # re-queried, same frame
    meta6 = replace(meta5, query=6, widths=[0.006] * 4)
    assert pairer.add_meta(meta5) is None
    assert pairer.add_meta(meta6) is None
    assert pairer.add_path(path5) == (path5, meta5)
    assert pairer.add_path(path6) == (path6, meta6)
    assert pairer.add_path(path5) is None   # and paths first: the oldest query's meta
    assert pairer.add_path(path6) is None
    assert pairer.add_meta(meta5) == (path5, meta5)
    assert pairer.add_meta(meta6) == (path6, meta6)
    assert pairer.dropped == 0


def test_pairer_keeps_at_most_capacity_unmatched_keys():
    pairer = ForesightPairer(capacity=2)
    for query in (3, 1, 2):     # (keys out of order: only the capacity drops one)
        assert pairer.add_meta(_halves(query)[1]) is None
    assert (pairer.dropped, pairer.last_dropped) == (
        1, 'the meta of query 3 of stamp 3000000000: more than 2 foresights are incomplete')
    assert pairer.add_path(_halves(2)[0]) is not None   # whole: meta 1 is older, dropped
    assert (pairer.dropped, pairer.last_dropped) == (
        2, 'the meta of query 1 of stamp 1000000000: the foresight of stamp 2000000000 came '
        'whole after it')


def test_foresight_of_halves_with_different_keys_is_refused():
    with pytest.raises(RelayError, match='are not one foresight'):
        foresight_message(PATH, _meta([0.0] * 3, stamp_ns=5), 7)


def test_foresight_with_widths_not_matching_the_path_is_refused():
    with pytest.raises(RelayError, match='query 1 has 2 widths for a path of 3 poses'):
        foresight_message(PATH, _meta([0.0, 0.0]), 7)


def test_foresight_path_outside_world_is_refused():
    other = ForesightPath(0, PATH.poses, PATH.stamps_ns, frame_id='robot_base')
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



def _unsure(**changes: object) -> ForesightMeta:
    """A meta for PATH with its spread, gripper disagreement and two sampled plans, the
    second 5 cm above the first (world)."""
    plans = [[[0.1 * i, 0, 0.05 * k, 0, 0, 0, 1] for i in range(3)] for k in range(2)]
    fields = {'spread': [0.0, 0.01, 0.05], 'gripper_disagreement': [0.0, 0.5, 1.0],
              'samples': plans, **changes}
    return replace(_meta([0.0] * 3), **fields)


def test_foresight_carries_spread_disagreement_and_the_samples_in_arkit_world():
    meta = _unsure()
    f = foresight_message(PATH, meta, 7)
    assert (f.spread, f.gripper_disagreement) == ((0.0, 0.01, 0.05), (0.0, 0.5, 1.0))
    assert f.samples is not None and [len(plan) for plan in f.samples] == [3, 3]
    world = matrix_from_pose7(np.array(meta.samples).reshape(-1, 7))
    np.testing.assert_allclose(matrix_from_pose7(np.array(f.samples).reshape(-1, 7)),
                               world_to_arkit(world), atol=1e-9)
    np.testing.assert_allclose(f.samples[0], f.poses, atol=1e-12)    # plan 0 is PATH
    plain = foresight_message(PATH, _meta([0.0] * 3), 7)
    assert (plain.spread, plain.gripper_disagreement, plain.samples) == (None, None, None)


@pytest.mark.parametrize(('changes', 'match'), [
    ({'gripper_disagreement': [0.0, 0.5, 1.5]},
     r'foresight cannot go to a phone: foresight.gripper_disagreement: 1.5 is outside'),
    ({'spread': [0.0, 0.0, 5000.0]}, 'foresight.spread: 5000.0 is outside'),
    ({'samples': [[[0.1 * i, 0, 0, 0, 0, 0, 1] for i in range(3)]] * 65},
     'foresight.samples: has 65 items, at most 64 allowed'),
    ({'samples': [[[0, 0, 0, 0, 0, 0, 0]] * 3]}, 'foresight samples must be plans of'),
])
def test_uncertainty_a_phone_would_refuse_is_not_relayed(changes, match):
    meta = _unsure(**changes)
    meta.check_uncertainty()            # what the meta's own validation lets through
    with pytest.raises(RelayError, match=match):
        foresight_message(PATH, meta, 7)
