"""msg_adapters.diagnostics: Verdict ↔ DiagnosticStatus/Array and the tracking status."""

from __future__ import annotations

import pytest
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import stamps

from robopocket_ros.domain.verdict import Level, Verdict
from robopocket_ros.msg_adapters.diagnostics import (
    tracking_to_status,
    verdict_to_status,
    verdicts_to_array,
)
from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.time import from_time_msg
from robopocket_ros.wire.decode import tracking_of, verdict_of, verdicts_of
from robopocket_ros.wire.errors import WireError
from robopocket_ros.wire.topics import TRACKING_STATES

SETTINGS = settings(deadline=None, max_examples=60)
devices = st.from_regex(r'[a-z][a-z0-9_]{0,8}', fullmatch=True)
names = st.from_regex(r'[a-z][a-z0-9_]{0,12}', fullmatch=True)
numbers = st.floats(allow_nan=False, allow_infinity=False)
verdicts = st.builds(
    Verdict, device=devices, seq=st.integers(-1, 2**40), stamp_ns=st.integers(0, 2**62),
    valid=st.booleans(), level=st.sampled_from(list(Level)),
    reasons=st.lists(names, max_size=4).map(tuple),
    metrics=st.dictionaries(names, numbers, max_size=4),
    joints=st.none() | st.lists(numbers, max_size=7).map(tuple))


@SETTINGS
@given(verdicts)
def test_verdict_round_trips(verdict: Verdict) -> None:
    assert verdict_of(verdict_to_status(verdict)) == verdict


@SETTINGS
@given(st.lists(verdicts, max_size=5), stamps)
def test_verdict_array_round_trips(items: list[Verdict], stamp_ns: int) -> None:
    arr = verdicts_to_array(items, stamp_ns)
    assert from_time_msg(arr.header.stamp) == stamp_ns
    assert verdicts_of(arr) == items


def test_verdict_status_fields() -> None:
    verdict = Verdict('pocket_left', 42, 1_000, False, Level.ERROR,
                      ('unreachable', 'singular'), {'kappa': 31.5}, (0.0, -0.7))
    status = verdict_to_status(verdict)
    assert (status.name, status.hardware_id) == ('pocket_left/frame', 'pocket_left')
    assert status.level == DiagnosticStatus.ERROR
    assert status.message == 'unreachable,singular'
    assert {kv.key: kv.value for kv in status.values} == {
        'seq': '42', 'stamp_ns': '1000', 'valid': 'false', 'reasons': 'unreachable,singular',
        'metric.kappa': '31.5', 'joints': '0.0,-0.7'}


def test_valid_verdict_says_ok_and_has_no_joints_key_when_unsolved() -> None:
    status = verdict_to_status(Verdict('p', 1, 2, True, Level.OK))
    assert status.message == 'ok' and status.level == DiagnosticStatus.OK
    assert 'joints' not in {kv.key for kv in status.values}


@pytest.mark.parametrize('reason', ['', 'a,b'])
def test_reason_that_cannot_be_joined_rejected(reason: str) -> None:
    with pytest.raises(AdapterError, match='non-empty and comma-free'):
        verdict_to_status(Verdict('p', 1, 2, False, Level.ERROR, (reason,)))


def test_status_of_another_kind_is_not_a_verdict() -> None:
    with pytest.raises(WireError, match='is not a frame verdict'):
        verdict_of(tracking_to_status('p', 'normal', 3, 7))


def test_verdict_status_missing_a_key_rejected() -> None:
    status = verdict_to_status(Verdict('p', 1, 2, True, Level.OK))
    status.values = [kv for kv in status.values if kv.key != 'stamp_ns']
    with pytest.raises(WireError, match="lacks the key 'stamp_ns'"):
        verdict_of(status)


def test_verdict_status_with_bad_number_rejected() -> None:
    status = verdict_to_status(Verdict('p', 1, 2, True, Level.OK))
    status.values = [KeyValue(key=kv.key, value='x' if kv.key == 'seq' else kv.value)
                     for kv in status.values]
    with pytest.raises(WireError, match='malformed number'):
        verdict_of(status)


@pytest.mark.parametrize(('state', 'level'), [
    ('normal', DiagnosticStatus.OK),
    ('limited_initializing', DiagnosticStatus.WARN),
    ('limited_relocalizing', DiagnosticStatus.WARN),
    ('limited_excessive_motion', DiagnosticStatus.WARN),
    ('limited_insufficient_features', DiagnosticStatus.WARN),
    ('not_available', DiagnosticStatus.ERROR),
])
def test_tracking_level_follows_state(state: str, level: bytes) -> None:
    status = tracking_to_status('pocket', state, 120, 5_000)
    assert (status.level, status.name, status.hardware_id) == (level, 'pocket/tracking',
                                                               'pocket')
    assert status.message == state
    assert [(kv.key, kv.value) for kv in status.values] == [('features', '120'),
                                                            ('stamp_ns', '5000')]


@SETTINGS
@given(devices, st.sampled_from(TRACKING_STATES), st.integers(0, 10**6),
       st.integers(0, 2**31 * 10**9 - 1))
def test_tracking_round_trips(device: str, state: str, features: int, stamp: int) -> None:
    assert tracking_of(tracking_to_status(device, state, features, stamp)) == (
        state, features, stamp)


def test_tracking_status_without_its_stamp_is_refused() -> None:
    status = tracking_to_status('p', 'normal', 3, 7)
    status.values = status.values[:1]
    with pytest.raises(WireError, match="lacks the key 'stamp_ns'"):
        tracking_of(status)


def test_unknown_tracking_state_rejected() -> None:
    with pytest.raises(AdapterError, match="'lost' is not one of"):
        tracking_to_status('p', 'lost', 0, 0)


@pytest.mark.parametrize('features', [-1, 2.5, True])
def test_bad_feature_count_rejected(features: object) -> None:
    with pytest.raises(AdapterError, match='non-negative integer'):
        tracking_to_status('p', 'normal', features, 0)  # type: ignore[arg-type]


def test_infinite_metric_survives_the_round_trip() -> None:
    verdict = Verdict('p', 1, 2, False, Level.ERROR, ('singular',), {'kappa': float('inf')})
    assert verdict_of(verdict_to_status(verdict)).metrics == {'kappa': float('inf')}
