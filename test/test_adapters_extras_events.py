"""msg_adapters.extras (stamped JointState) and msg_adapters.events (JSON in String)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from robopocket_ros.domain.errors import EventError
from robopocket_ros.domain.events import ACTIONS, KINDS, EpisodeEvent
from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.events import (
    event_from_msg,
    event_to_msg,
    json_from_msg,
    json_to_msg,
)
from robopocket_ros.msg_adapters.extras import extras_to_msg
from robopocket_ros.wire.decode import extras_of
from robopocket_ros.wire.errors import WireError

SETTINGS = settings(deadline=None, max_examples=60)
float32s = st.floats(width=32, allow_nan=False, allow_infinity=False)
texts = st.text(max_size=12)
events = st.builds(
    EpisodeEvent, action=st.sampled_from(ACTIONS), episode=texts,
    device=st.from_regex(r'[a-z][a-z0-9_]{0,8}', fullmatch=True),
    stamp_ns=st.integers(0, 2**63 - 1), kind=st.sampled_from(KINDS), task=texts,
    scene=texts, user=texts, rig=texts, arm=st.sampled_from(['single', 'left', 'right']),
    model_version=st.none() | texts, reason=texts)
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False,
                                                          allow_infinity=False) | texts,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(texts, inner, max_size=4),
    max_leaves=12)


@SETTINGS
@given(st.lists(float32s, max_size=32), st.integers(0, (2**31 - 1) * 10**9))
def test_extras_round_trip(values: list[float], stamp_ns: int) -> None:
    msg = extras_to_msg(values, stamp_ns, 'sim_state')
    assert list(msg.name) == [f'sim_state.{i}' for i in range(len(values))]
    assert list(msg.velocity) == [] and list(msg.effort) == []
    assert msg.header.frame_id == ''
    back, stamp = extras_of(msg)
    assert stamp == stamp_ns
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, np.asarray(values, dtype=np.float32))


def test_extras_message_is_stamped_joint_state() -> None:
    msg = extras_to_msg([0.5, -1.0], 1_700_000_000_250_000_000, 'force')
    assert isinstance(msg, JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_700_000_000, 250_000_000)
    assert list(msg.name) == ['force.0', 'force.1']
    assert list(msg.position) == [0.5, -1.0]


@pytest.mark.parametrize(('values', 'match'), [
    ([[1.0, 2.0]], 'flat list'),
    ([1.0, float('nan')], 'finite'),
])
def test_bad_extras_rejected(values: list[object], match: str) -> None:
    with pytest.raises(AdapterError, match=match):
        extras_to_msg(values, 1, 'force')


def test_empty_extras_name_rejected() -> None:
    with pytest.raises(AdapterError, match='name must not be empty'):
        extras_to_msg([1.0], 1, '')


def test_non_finite_extras_message_rejected() -> None:
    msg = JointState(name=['force.0'], position=[float('inf')])
    with pytest.raises(WireError, match='finite'):
        extras_of(msg)


def test_extras_names_positions_mismatch_rejected() -> None:
    msg = JointState(name=['force.0', 'force.1'], position=[1.0])
    with pytest.raises(WireError, match='bad extras message: JointState has 2 names but 1'):
        extras_of(msg)


def test_extras_overflowing_float32_rejected() -> None:
    msg = JointState(name=['force.0'], position=[1e300])
    with pytest.raises(WireError, match='finite as float32'):
        extras_of(msg)


@SETTINGS
@given(events)
def test_episode_event_round_trips(event: EpisodeEvent) -> None:
    assert event_from_msg(event_to_msg(event)) == event


def test_episode_event_with_unknown_action_rejected() -> None:
    text = json.dumps({'action': 'pause', 'episode': 'e', 'device': 'd', 'stamp_ns': 1})
    with pytest.raises(EventError, match="'pause' not in"):
        event_from_msg(String(data=text))


@SETTINGS
@given(json_values)
def test_json_round_trips(value: object) -> None:
    assert json_from_msg(json_to_msg(value)) == value


def test_nan_cannot_travel_as_json() -> None:
    with pytest.raises(AdapterError, match='cannot travel as JSON'):
        json_to_msg({'loss': float('nan')})


def test_non_json_string_rejected() -> None:
    with pytest.raises(AdapterError, match='not JSON'):
        json_from_msg(String(data='{oops'))
