"""Synthesised sim episodes read back as the dataset writer's bags would: same samples."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robopocket_ros.dataset import DataRoot, EpisodeReader
from robopocket_ros.dataset.reading.samples import SampleDataset
from robopocket_ros.domain.actions import encode_actions
from robopocket_ros.sim import SIM_STATE_EXTRA, SIM_STATE_SPEC, SimConfig, expert_demo
from robopocket_ros.sim.extras import encode_sim_state
from robopocket_ros.sim.recording import record_segments

START = 1_700_000_000 * 10**9


def test_recorded_expert_demo_gives_the_expert_actions_as_labels(tmp_path: Path) -> None:
    root = DataRoot(tmp_path)
    root.acquire()
    segment = expert_demo(3)
    base = SimConfig().robot_base_pose()
    [record] = record_segments(root, [segment], device='sim_a', user='expert', task='sort',
                               robot_base=base, start_ns=START, prefix='demo')
    assert record.meta.kind == 'demo' and record.meta.frames == len(segment.states)
    with EpisodeReader(record) as reader:
        frames = reader.frames(images=False)
        assert np.allclose(reader.robot_base(), base)
    assert [f.stamp_ns - START for f in frames[:3]] == [0, 100_000_000, 200_000_000]
    np.testing.assert_allclose(frames[5].extras[SIM_STATE_EXTRA],
                               encode_sim_state(segment.states[5]), atol=1e-6)
    dataset = SampleDataset([record], SIM_STATE_SPEC)
    first = dataset[0]
    states = segment.states
    expected = encode_actions(states[0].tcp, np.stack([s.tcp for s in states[1:17]]),
                              np.array([s.width for s in states[1:17]]))
    np.testing.assert_allclose(first['action'].numpy(), expected, atol=1e-5)
    assert bool(first['action_mask'].all())
    assert len(dataset) == len(states) - 1
    assert dataset.action_mask.sum(axis=1)[-3:].tolist() == [3, 2, 1]


def test_recorded_extras_are_the_stamped_joint_states_the_bridge_publishes(
        tmp_path: Path) -> None:
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from robopocket_ros.msg_adapters.extras import extras_to_msg
    from robopocket_ros.wire.decode import extras_of
    from robopocket_ros.wire.topics import extras_topic

    root = DataRoot(tmp_path)
    root.acquire()
    segment = expert_demo(3)
    [record] = record_segments(root, [segment], device='sim_a', user='expert', task='sort',
                               robot_base=SimConfig().robot_base_pose(), start_ns=START,
                               prefix='demo')
    topic = extras_topic('sim_a', SIM_STATE_EXTRA)
    with EpisodeReader(record) as reader:
        assert reader.topics()[topic] == ('sensor_msgs/msg/JointState', len(segment.states))
        recorded = [deserialize_message(m.data, JointState) for m in reader.messages([topic])]
    for k, (msg, state) in enumerate(zip(recorded, segment.states, strict=True)):
        want = extras_to_msg(encode_sim_state(state), START + k * 100_000_000,
                             SIM_STATE_EXTRA)
        assert msg == want
        values, stamp = extras_of(msg)
        assert stamp == START + k * 100_000_000
        np.testing.assert_array_equal(values, encode_sim_state(state))
