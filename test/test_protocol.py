"""Protocol v1 codec: every message round-trips; every bad field gets its error code."""

from __future__ import annotations

import math
from dataclasses import replace

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.observation import encode_jpeg
from robopocket_ros.protocol import (
    Episode,
    EpisodeAck,
    Error,
    Feedback,
    Foresight,
    Frame,
    FrameOrder,
    Hello,
    Intervene,
    Model,
    Ping,
    Pong,
    ProtocolError,
    Replay,
    RobotBase,
    TokenBucket,
    Welcome,
    decode_client,
    decode_server,
    encode,
    to_wire,
)
from robopocket_ros.protocol import errors as codes
from robopocket_ros.protocol.errors import JpegError
from robopocket_ros.protocol.jpeg import jpeg_size

CAMERA = CameraModel('pinhole', 640, 480, 500.0, 500.0, 320.0, 240.0, (0.1, 0.0, 0.0, 0.0))
POSE = (0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0)
JPEG = encode_jpeg(np.full((8, 8, 3), 60, np.uint8))
FRAME = Frame(3, 1_000, POSE, 'normal', 120, 0.05, JPEG, {'force': (1.0, 2.0)})

CLIENT = [
    Hello(1, 'tok', 'pocket_left', CAMERA, POSE, rig='bench', arm='left', user='ana'),
    Pong(1, 10, 20, 30), FRAME, Frame(4, 2_000, POSE, 'not_available', 0, 0.0),
    Episode('start', 'a1b2', 'correction', 'sort', 'table', 5), Intervene(9),
    RobotBase(POSE, 3),
]
SERVER = [
    Welcome('s1', 5, 16, 8, 0.1, None), Ping(4, 99),
    Foresight(1, 3, 'v1', (POSE, POSE), (0.01, 0.02), 0.1, 8, 80.5),
    Feedback(3, False, ('unreachable',), (0.1, 0.2)), Feedback(4, True),
    EpisodeAck('a1b2', 'stop', 'saved', 10, 1, ''), Replay('a1b2', (POSE,), (0.0,), (True,), 0.1),
    Model('v2'), Model(None), Error('bad_pose', 'quaternion', 3),
]
OTHER = (0.1, 0.25, 0.3, 0.0, 0.6, 0.0, 0.8)
UNSURE = replace(SERVER[2], spread=(0.0, 0.05), gripper_disagreement=(0.0, 1.0),
                 samples=((POSE, POSE), (OTHER, OTHER)))
SERVER.append(UNSURE)


@pytest.mark.parametrize('message', CLIENT, ids=lambda m: m.type)
def test_client_messages_round_trip(message):
    assert decode_client(encode(message)) == message


@pytest.mark.parametrize('message', SERVER, ids=lambda m: m.type)
def test_server_messages_round_trip(message):
    assert decode_server(encode(message)) == message


def test_a_real_jpeg_passes_the_structural_check_and_a_fake_says_why() -> None:
    assert jpeg_size(JPEG, 16384) == (8, 8)
    big = encode_jpeg(np.zeros((480, 640, 3), np.uint8))
    assert jpeg_size(big, 16384) == (640, 480)
    with pytest.raises(JpegError, match='not within'):
        jpeg_size(big, 320)
    with pytest.raises(JpegError, match='does not end with EOI'):
        jpeg_size(big + b'\x00', 16384)


def _frame(**changes):
    raw = to_wire(FRAME)
    raw.update(changes)
    return msgpack.packb(raw, use_bin_type=True)


@pytest.mark.parametrize(('changes', 'code'), [
    ({'camera_pose': [0, 0, 0, 0, 0, 0, 0.9]}, codes.BAD_POSE),
    ({'camera_pose': [math.nan, 0, 0, 0, 0, 0, 1]}, codes.BAD_POSE),
    ({'camera_pose': [0, 0, 0, 0, 0, 1]}, codes.BAD_POSE),
    ({'camera_pose': [1e6, 0, 0, 0, 0, 0, 1]}, codes.BAD_POSE),
    ({'image': b'\x89PNG'}, codes.BAD_IMAGE),
    ({'image': 'ffd8ff'}, codes.BAD_IMAGE),
    ({'image': b'\xff\xd8\xff'}, codes.BAD_IMAGE),                     # three bytes
    ({'image': b'\xff\xd8\xff' + bytes(range(256)) * 4}, codes.BAD_IMAGE),  # random bytes
    ({'image': b'\xff\xd8\xff<html>a page</html>\xff\xd9'}, codes.BAD_IMAGE),
    ({'image': JPEG[:len(JPEG) // 2]}, codes.BAD_IMAGE),                # cut short
    ({'image': JPEG[:2] + JPEG[24:]}, codes.BAD_IMAGE),                 # headers cut
    ({'seq': -1}, codes.MALFORMED),
    ({'seq': True}, codes.MALFORMED),
    ({'stamp_ns': 1.5}, codes.MALFORMED),
    ({'tracking': 'great'}, codes.MALFORMED),
    ({'gripper_width': math.inf}, codes.MALFORMED),
    ({'gripper_width': -0.01}, codes.MALFORMED),
    ({'extras': {'Force': [1.0]}}, codes.MALFORMED),
    ({'extras': {'../pocket_right/tcp_pose': [1.0]}}, codes.MALFORMED),
    ({'extras': {'force': [1.0, math.nan]}}, codes.MALFORMED),
    ({'extras': {'force': 'x'}}, codes.MALFORMED),
    ({'type': 'teleport'}, codes.UNKNOWN_TYPE),
])
def test_bad_frame_fields_get_their_error_code(changes, code):
    with pytest.raises(ProtocolError) as err:
        decode_client(_frame(**changes))
    assert err.value.code == code


def test_error_carries_the_frame_seq():
    with pytest.raises(ProtocolError) as err:
        decode_client(_frame(camera_pose=[0, 0, 0, 0, 0, 0, 2]))
    assert err.value.seq == 3


@pytest.mark.parametrize('data', [b'', b'\xc1', msgpack.packb([1, 2]), msgpack.packb({'a': 1}),
                                  msgpack.packb({'type': 3}), msgpack.packb({1: 'x'}),
                                  msgpack.packb({'type': 'frame'}) + b'\x00'])
def test_undecodable_bytes_are_malformed(data):
    with pytest.raises(ProtocolError) as err:
        decode_client(data)
    assert err.value.code == codes.MALFORMED


@pytest.mark.parametrize(('changes', 'code'), [
    ({'device': 'Pocket'}, codes.MALFORMED), ({'device': '../x'}, codes.MALFORMED),
    ({'device': ''}, codes.MALFORMED), ({'arm': 'middle'}, codes.MALFORMED),
    ({'camera': {'model': 'fisheye', 'width': 640}}, codes.MALFORMED),
    ({'camera': {**to_wire(CLIENT[0])['camera'], 'distortion': [0.1]}}, codes.MALFORMED),
    ({'tcp_in_camera': [0, 0, 0]}, codes.BAD_POSE), ({'rig': 'Rig 1'}, codes.MALFORMED),
    ({'token': 5}, codes.MALFORMED),
])
def test_bad_hello_fields_get_their_error_code(changes, code):
    raw = to_wire(CLIENT[0])
    raw.update(changes)
    with pytest.raises(ProtocolError) as err:
        decode_client(msgpack.packb(raw))
    assert err.value.code == code


def test_episode_ids_cannot_escape_a_directory():
    raw = to_wire(CLIENT[4])
    raw['episode'] = '../../etc'
    with pytest.raises(ProtocolError, match='episode'):
        decode_client(msgpack.packb(raw))


STOP = Episode('stop', 'a1b2', 'demo', stamp_ns=7, outcome='failure', tags=('slip', 'cup:red'))


def test_a_stop_carries_its_labels_and_an_old_style_stop_still_decodes():
    assert decode_client(encode(STOP)) == STOP
    old = {'type': 'episode', 'action': 'stop', 'episode': 'a1b2', 'stamp_ns': 7}
    assert decode_client(msgpack.packb(old)) == Episode('stop', 'a1b2', stamp_ns=7)
    assert 'tags' not in to_wire(CLIENT[4]) and 'outcome' not in to_wire(CLIENT[4])
    repeated = decode_client(msgpack.packb({**old, 'tags': ['a', 'b', 'a']}))
    assert repeated.tags == ('a', 'b')


@pytest.mark.parametrize('changes', [
    {'outcome': 'meh'}, {'outcome': 1}, {'tags': 'slip'}, {'tags': ['']}, {'tags': ['-x']},
    {'tags': ['has space']}, {'tags': ['x' * 65]}, {'tags': [3]},
    {'tags': [f't{i}' for i in range(17)]}, {'action': 'start'},
])
def test_bad_labels_are_malformed(changes):
    raw = {**to_wire(STOP), **changes}
    with pytest.raises(ProtocolError) as err:
        decode_client(msgpack.packb(raw))
    assert err.value.code == codes.MALFORMED
    assert 'episode.outcome' in err.value.message or 'episode.tags' in err.value.message


def test_frame_order_refuses_repeated_seq_and_backward_stamp_without_moving():
    order = FrameOrder()
    order.check(FRAME)
    for bad in (Frame(3, 5_000, POSE, 'normal', 0, 0.0), Frame(9, 999, POSE, 'normal', 0, 0.0)):
        with pytest.raises(ProtocolError) as err:
            order.check(bad)
        assert err.value.code == codes.STALE_FRAME
    order.check(Frame(4, 1_000, POSE, 'normal', 0, 0.0))
    assert (order.last_seq, order.last_stamp_ns) == (4, 1_000)


def test_token_bucket_allows_burst_then_rate():
    bucket = TokenBucket(rate=10.0, burst=2.0)
    assert [bucket.take(0), bucket.take(0), bucket.take(0)] == [True, True, False]
    assert bucket.take(100_000_000)


_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**64, 2**64) | st.floats() | st.text(max_size=8)
    | st.binary(max_size=8),
    lambda inner: st.lists(inner, max_size=8) | st.dictionaries(st.text(max_size=12), inner,
                                                                max_size=8),
    max_leaves=24)
_keys = st.sampled_from(sorted(to_wire(FRAME)) + sorted(to_wire(CLIENT[0])) + ['x'])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(CLIENT), st.dictionaries(_keys, _values, max_size=4))
def test_mutated_messages_decode_or_raise_protocol_error(message, changes):
    raw = to_wire(message)
    raw.update(changes)
    try:
        data = msgpack.packb(raw, use_bin_type=True)
    except (OverflowError, ValueError):
        return
    try:
        decode_client(data)
    except ProtocolError as exc:
        assert exc.code in codes.ERROR_CODES


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=64))
def test_random_bytes_decode_or_raise_protocol_error(data):
    try:
        decode_client(data)
    except ProtocolError as exc:
        assert exc.code in codes.ERROR_CODES


def test_a_foresight_packs_its_uncertainty_only_when_it_has_some():
    plain = SERVER[2]
    assert not {'spread', 'gripper_disagreement', 'samples'} & set(to_wire(plain))
    assert to_wire(UNSURE)['samples'] == [[list(POSE)] * 2, [list(OTHER)] * 2]
    nulls = {**to_wire(plain), 'spread': None, 'gripper_disagreement': None, 'samples': None}
    assert decode_server(msgpack.packb(nulls)) == plain


def test_a_hello_says_want_samples_only_when_it_wants_them():
    plain = CLIENT[0]
    wants = replace(plain, want_samples=True)
    assert 'want_samples' not in to_wire(plain) and to_wire(wants)['want_samples'] is True
    assert decode_client(encode(wants)) == wants
    with pytest.raises(ProtocolError, match=r'hello\.want_samples: must be true or false'):
        decode_client(msgpack.packb({**to_wire(plain), 'want_samples': 1}))


@pytest.mark.parametrize(('changes', 'code', 'match'), [
    ({'spread': [0.01]}, codes.MALFORMED,
     'foresight.spread: has 1 values for 2 poses: one per waypoint'),
    ({'spread': [0.0, -0.01]}, codes.MALFORMED, r'foresight.spread: -0.01 is outside \[0.0, '),
    ({'spread': [0.0, 2000.0]}, codes.MALFORMED, 'foresight.spread: 2000.0 is outside'),
    ({'spread': [0.0, math.nan]}, codes.MALFORMED, 'foresight.spread: must be finite'),
    ({'spread': 'wide'}, codes.MALFORMED, 'foresight.spread: must be a list'),
    ({'gripper_disagreement': [0.0, 1.5]}, codes.MALFORMED,
     r'foresight.gripper_disagreement: 1.5 is outside \[0.0, 1.0\]'),
    ({'gripper_disagreement': [0.5] * 3}, codes.MALFORMED,
     'foresight.gripper_disagreement: has 3 values for 2 poses'),
    ({'samples': [[list(POSE)]]}, codes.MALFORMED,
     'foresight.samples: plan 0 has 1 poses, the foresight 2'),
    ({'samples': [[list(POSE)] * 2] * 65}, codes.MALFORMED,
     'foresight.samples: has 65 items, at most 64 allowed'),
    ({'samples': [[1.0, 2.0]]}, codes.BAD_POSE, 'foresight.samples: must be a list'),
    ({'samples': [[list(POSE), [0, 0, 0, 0, 0, 0, 2]]]}, codes.BAD_POSE,
     'foresight.samples: quaternion norm 2.000000 is not 1'),
])
def test_bad_uncertainty_is_refused_with_the_field_and_what_is_wrong(changes, code, match):
    with pytest.raises(ProtocolError, match=match) as err:
        decode_server(msgpack.packb({**to_wire(UNSURE), **changes}))
    assert err.value.code == code
