"""msg_adapters.gripper: gripper width and joint vectors ↔ JointState."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import JointState
from strategies import stamps

from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.gripper import GRIPPER_JOINT, gripper_to_msg, joints_to_msg
from robopocket_ros.wire.decode import gripper_of, joints_of
from robopocket_ros.wire.errors import WireError

SETTINGS = settings(deadline=None, max_examples=60)
positions = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)
names = st.lists(st.from_regex(r'[a-z][a-z0-9_]{0,8}', fullmatch=True), max_size=8, unique=True)


@SETTINGS
@given(st.floats(min_value=0.0, max_value=0.2), stamps)
def test_gripper_round_trips(width: float, stamp_ns: int) -> None:
    msg = gripper_to_msg(width, stamp_ns, 'pocket/tcp')
    assert list(msg.name) == [GRIPPER_JOINT] and msg.header.frame_id == 'pocket/tcp'
    assert gripper_of(msg) == (width, stamp_ns)


@SETTINGS
@given(names.flatmap(lambda n: st.tuples(st.just(n), st.lists(positions, min_size=len(n),
                                                               max_size=len(n)))),
       stamps)
def test_joints_round_trip(named: tuple[list[str], list[float]], stamp_ns: int) -> None:
    joint_names, values = named
    back_names, back_values, stamp = joints_of(joints_to_msg(joint_names, values,
                                                                   stamp_ns))
    assert back_names == joint_names and stamp == stamp_ns
    np.testing.assert_array_equal(back_values, values)


def test_gripper_found_among_other_joints() -> None:
    msg = joints_to_msg(['finger', GRIPPER_JOINT], [0.3, 0.042], 5)
    assert gripper_of(msg) == (0.042, 5)


def test_joint_state_without_gripper_rejected() -> None:
    with pytest.raises(WireError, match="no 'gripper_width' joint"):
        gripper_of(joints_to_msg(['j1'], [0.0], 0))


@pytest.mark.parametrize('width', [float('nan'), float('inf')])
def test_non_finite_gripper_width_rejected(width: float) -> None:
    with pytest.raises(AdapterError, match='finite number of metres'):
        gripper_to_msg(width, 0)


def test_names_and_positions_must_pair_up() -> None:
    with pytest.raises(AdapterError, match=r'2 joint names but positions of shape \(1,\)'):
        joints_to_msg(['a', 'b'], [0.0], 0)
    with pytest.raises(WireError, match='2 names but 1 positions'):
        joints_of(JointState(name=['a', 'b'], position=[0.0]))


def test_duplicate_joint_names_rejected() -> None:
    with pytest.raises(AdapterError, match='unique'):
        joints_to_msg(['a', 'a'], [0.0, 1.0], 0)
