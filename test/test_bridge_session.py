"""The bridge's per-message rules (PhoneSession) driven directly, without any socket."""

from __future__ import annotations

from dataclasses import dataclass, field

import msgpack
import numpy as np

from robopocket_ros.bridge import PhoneSession, SessionInfo, WorldFrame
from robopocket_ros.bridge.devices import DeviceState
from robopocket_ros.bridge.session import (
    ERROR_REPLIES_PER_S,
    MAX_EXTRAS_NAMES,
    STARTS_PER_S,
    HeldFrame,
)
from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.protocol import (
    Episode,
    EpisodeAck,
    Error,
    Frame,
    Hello,
    Ping,
    Pong,
    Pose7,
    RobotBase,
    ServerMessage,
    encode,
    to_wire,
)
from robopocket_ros.protocol import errors as codes

CAMERA = CameraModel('fisheye', 640, 480, 300.0, 300.0, 320.0, 240.0, (0.1, 0.01, 0.0, 0.0))
POSE: Pose7 = (0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0)
T0 = 1_800_000_000_000_000_000
OFFSET_NS = 3_700_000_000
"""The phone's clock runs this far ahead of the server's."""
INFO = SessionInfo(device='pocket_left', session='s1', camera=CAMERA,
                   tcp_in_camera=(0.0, -0.05, -0.12, 0.0, 0.0, 0.0, 1.0), rig='',
                   arm='single', user='ana', connected_ns=T0)


@dataclass
class Sink:
    """Records what the session hands on."""

    frames: list[WorldFrame] = field(default_factory=list)
    episodes: list[EpisodeEvent] = field(default_factory=list)
    interventions: list[int] = field(default_factory=list)
    bases: list[tuple[FloatArray, int]] = field(default_factory=list)
    ended: list[str] = field(default_factory=list)
    writers: int = 0
    """Dataset writers there for the device (episode_writers)."""

    def session_started(self, info: SessionInfo) -> None:
        raise AssertionError('the server, not the session, starts a session')

    def add_extras(self, info: SessionInfo, names: frozenset[str]) -> None:
        raise AssertionError('the server, not the session, creates extras topics')

    def device_idle(self, device: str) -> None:
        raise AssertionError('the server, not the session, ends a device')

    def frame(self, info: SessionInfo, frame: WorldFrame) -> None:
        self.frames.append(frame)

    def episode(self, info: SessionInfo, event: EpisodeEvent) -> None:
        self.episodes.append(event)

    def episode_writers(self, info: SessionInfo) -> int:
        return self.writers

    def intervene(self, info: SessionInfo, stamp_ns: int) -> None:
        self.interventions.append(stamp_ns)

    def robot_base(self, info: SessionInfo, pose_world: FloatArray, stamp_ns: int) -> None:
        self.bases.append((pose_world, stamp_ns))

    def session_ended(self, info: SessionInfo, reason: str) -> None:
        self.ended.append(reason)


def _session(device: DeviceState | None = None
             ) -> tuple[PhoneSession, Sink, list[ServerMessage]]:
    sink, replies = Sink(), list[ServerMessage]()
    session = PhoneSession(INFO, sink, replies.append, max_frames_per_s=120.0,
                           max_messages_per_s=400.0, model_version=lambda: 'v7',
                           device=device)
    return session, sink, replies


def _receive(session: PhoneSession, data: bytes, rx_ns: int) -> None:
    """Receive a message as the server does: a held frame is published (its extras topics
    'created')."""
    held = session.receive(data, rx_ns)
    if held is not None:
        session.publish(held)


def _sync(session: PhoneSession, replies: list[ServerMessage], now_ns: int) -> None:
    """One ping/pong round trip of 2 ms with the phone's clock OFFSET_NS ahead."""
    session.ping(now_ns)
    ping = replies.pop()
    assert isinstance(ping, Ping)
    phone_ns = ping.server_ns + 1_000_000 + OFFSET_NS
    session.receive(encode(Pong(id=ping.id, server_ns=ping.server_ns, client_rx_ns=phone_ns,
                                client_tx_ns=phone_ns)), now_ns + 2_000_000)


def _frame(seq: int, server_ns: int,
           extras: dict[str, tuple[float, ...]] | None = None) -> bytes:
    return encode(Frame(seq=seq, stamp_ns=server_ns + OFFSET_NS, camera_pose=POSE,
                        tracking='normal', features=300, gripper_width=0.04,
                        extras=extras or {}))


def _errors(replies: list[ServerMessage]) -> list[str]:
    return [r.code for r in replies if isinstance(r, Error)]


def test_a_frame_before_the_first_pong_is_refused_as_not_synced() -> None:
    session, sink, replies = _session()
    session.receive(_frame(1, T0), T0)
    assert _errors(replies) == [codes.NOT_SYNCED]
    assert sink.frames == []


def test_a_synced_frame_reaches_the_sink_in_server_time_and_world() -> None:
    session, sink, replies = _session()
    _sync(session, replies, T0)
    rx = T0 + 10_000_000
    held = session.receive(_frame(1, T0 + 5_000_000, extras={'force': (1.0, 2.0)}), rx)
    assert isinstance(held, HeldFrame) and held.names == {'force'}
    assert sink.frames == []                       # held until its extras topic exists
    session.publish(held)
    assert session.receive(_frame(2, T0 + 6_000_000, extras={'force': (1.0, 2.0)}), rx) is None
    assert replies == []
    frame, _ = sink.frames
    assert (frame.seq, frame.received_ns) == (1, rx)
    assert abs(frame.stamp_ns - (T0 + 5_000_000)) < 1_000  # float64 clock maths at 1.8e18
    assert frame.camera_pose == POSE and frame.extras == {'force': (1.0, 2.0)}
    assert session.last_pong_ns == T0 + 2_000_000


def test_frame_order_stamp_window_and_extras_names_are_enforced() -> None:
    session, sink, replies = _session()
    _sync(session, replies, T0)
    rx = T0 + 10_000_000
    session.receive(_frame(5, rx), rx)
    session.receive(_frame(5, rx), rx)                       # seq not above the last
    session.receive(_frame(6, rx + 600_000_000), rx)         # 0.6 s in the future
    names = {f'x{i}': (0.0,) for i in range(MAX_EXTRAS_NAMES + 1)}
    _receive(session, _frame(7, rx, extras=dict(list(names.items())[:MAX_EXTRAS_NAMES])), rx)
    _receive(session, _frame(8, rx, extras={f'x{MAX_EXTRAS_NAMES}': (0.0,)}), rx)
    assert _errors(replies) == [codes.STALE_FRAME, codes.STALE_FRAME, codes.MALFORMED]
    assert [f.seq for f in sink.frames] == [5, 7]


def test_one_frame_stamped_seconds_ahead_does_not_stall_the_honest_frames_after_it() -> None:
    session, sink, replies = _session()
    _sync(session, replies, T0)
    rx = T0 + 10_000_000
    session.receive(_frame(1, rx + 4_500_000_000), rx)       # a bad clock: 4.5 s ahead
    for k in range(2, 6):                                    # then honest frames at 30 Hz
        now = rx + k * 33_000_000
        session.receive(_frame(k, now), now)
    assert _errors(replies) == [codes.STALE_FRAME]
    assert [f.seq for f in sink.frames] == [2, 3, 4, 5]


def test_a_frame_stamped_long_before_its_take_started_is_refused() -> None:
    session, sink, replies = _session()
    _sync(session, replies, T0)
    rx = T0 + 30_000_000_000
    session.receive(encode(Episode(action='start', episode='e1', stamp_ns=rx)), rx)
    session.receive(_frame(1, rx - 20_000_000_000), rx + 1_000)     # 20 s before the start
    session.receive(_frame(2, rx - 500_000_000), rx + 2_000)        # the pre-roll: kept
    session.receive(_frame(3, rx + 10_000_000), rx + 10_000_000)
    assert _errors(replies) == [codes.STALE_FRAME]
    assert [f.seq for f in sink.frames] == [2, 3] and session.take_frames == 2


def test_a_pong_must_echo_a_ping_of_this_session() -> None:
    session, _, replies = _session()
    session.receive(encode(Pong(id=9, server_ns=T0, client_rx_ns=T0, client_tx_ns=T0)), T0)
    session.ping(T0)
    ping = replies.pop()
    assert isinstance(ping, Ping)
    session.receive(encode(Pong(id=ping.id, server_ns=ping.server_ns + 1, client_rx_ns=T0,
                                client_tx_ns=T0)), T0 + 1)
    assert _errors(replies) == [codes.MALFORMED, codes.MALFORMED]
    assert session.clock.estimate is None


def test_text_frames_and_a_second_hello_are_malformed_and_the_session_lives_on() -> None:
    session, sink, replies = _session()
    hello = Hello(protocol=1, token='t', device='pocket_left', camera=CAMERA,
                  tcp_in_camera=POSE)
    session.receive('{"type": "frame"}', T0)
    session.receive(encode(hello), T0)
    session.receive(b'\xc1', T0)
    assert _errors(replies) == [codes.MALFORMED] * 3
    _sync(session, replies, T0)
    session.receive(_frame(1, T0), T0 + 3_000_000)
    assert len(sink.frames) == 1


def test_error_replies_are_rate_limited() -> None:
    session, _, replies = _session()
    for _ in range(3 * int(ERROR_REPLIES_PER_S)):
        session.receive(b'\xc1', T0)
    assert len(replies) == int(ERROR_REPLIES_PER_S)


def test_an_open_episode_is_aborted_when_the_phone_goes() -> None:
    session, sink, replies = _session()
    session.receive(encode(Episode(action='start', episode='e1', kind='correction',
                                   task='sort')), T0)
    session.close('disconnected', T0 + 1)
    assert replies == []
    start, abort = sink.episodes
    assert (start.action, start.stamp_ns, start.model_version) == ('start', T0, 'v7')
    assert (abort.action, abort.episode, abort.kind, abort.task, abort.reason) == (
        'abort', 'e1', 'correction', 'sort', 'disconnected')
    assert sink.ended == ['disconnected']


def test_a_stopped_episode_is_not_aborted() -> None:
    session, sink, _ = _session()
    for action in ('start', 'stop'):
        session.receive(encode(Episode(action=action, episode='e1')), T0 + 5_000_000)
    session.close('closed', T0 + 6_000_000)
    assert [e.action for e in sink.episodes] == ['start', 'stop']
    assert sink.ended == ['closed']


def test_a_stop_hands_its_labels_on_and_bad_labels_leave_the_take_open() -> None:
    session, sink, replies = _session()
    session.receive(encode(Episode(action='start', episode='e1')), T0)
    bad = to_wire(Episode(action='stop', episode='e1'))
    session.receive(msgpack.packb({**bad, 'outcome': 'great'}), T0 + 1)
    session.receive(msgpack.packb({**bad, 'tags': ['no spaces']}), T0 + 2)
    assert _errors(replies) == [codes.MALFORMED, codes.MALFORMED]
    assert session.active_episode is not None
    session.receive(encode(Episode(action='stop', episode='e1', outcome='success',
                                   tags=('clean',))), T0 + 3)
    start, stop = sink.episodes
    assert (start.outcome, start.tags) == (None, ())
    assert (stop.action, stop.outcome, stop.tags) == ('stop', 'success', ('clean',))
    assert EpisodeEvent.from_json(stop.to_json()) == stop


def test_robot_base_is_converted_to_world_and_stamped_on_receipt_before_sync() -> None:
    session, sink, _ = _session()
    session.receive(encode(RobotBase(pose=(1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0),
                                     stamp_ns=T0 - 10**12)), T0)
    ((pose, stamp),) = sink.bases
    assert stamp == T0
    # ARKit (x right, y up, z back) → ROS world (x forward, y left, z up)
    np.testing.assert_allclose(pose[:3, 3], [-3.0, -1.0, 2.0])


def test_the_extras_cap_follows_the_device_across_sessions() -> None:
    device = DeviceState(INFO.device)
    half = MAX_EXTRAS_NAMES // 2
    for first, names in enumerate((range(half), range(half, MAX_EXTRAS_NAMES + 1))):
        session, sink, replies = _session(device)
        _sync(session, replies, T0)
        for i in names:
            _receive(session, _frame(i + 1, T0 + 10_000_000, extras={f'x{i}': (0.0,)}),
                     T0 + 10_000_000)
        session.close('closed', T0 + 20_000_000)
        if first == 0:
            assert _errors(replies) == [] and len(sink.frames) == half
    assert _errors(replies) == [codes.MALFORMED]          # name 33 of the device
    assert len(device.extras) == MAX_EXTRAS_NAMES


def test_starts_are_rate_limited_and_the_rest_are_not_published() -> None:
    session, sink, replies = _session()
    rate, burst = STARTS_PER_S
    for i in range(50):                                   # 50 starts within 0.5 s
        session.receive(encode(Episode(action='start', episode=f'e{i}')), T0 + i * 10_000_000)
    session.receive(encode(Episode(action='stop', episode='e1')), T0 + 500_000_000)
    starts = [e for e in sink.episodes if e.action == 'start']
    assert 1 <= len(starts) <= burst + rate * 0.5
    assert set(_errors(replies)) == {codes.RATE_LIMITED}    # (error replies are limited too)
    assert sink.episodes[-1].action == 'stop'             # stops are not limited
    session.receive(encode(Episode(action='start', episode='late')), T0 + 3_000_000_000)
    assert sink.episodes[-1].episode == 'late'            # the bucket refills


def test_a_start_nobody_acknowledged_gets_not_ready_and_ends_the_take() -> None:
    session, sink, replies = _session()
    _sync(session, replies, T0)
    session.receive(encode(Episode(action='start', episode='e1', task='sort')), T0 + 3_000_000)
    _receive(session, _frame(1, T0 + 4_000_000), T0 + 5_000_000)
    session.check_start(T0 + 1_000_000_000)               # within the 2 s: nothing yet
    assert replies == [] and session.active_episode is not None
    session.check_start(T0 + 2_100_000_000)
    (error,) = replies
    assert isinstance(error, Error) and error.code == codes.NOT_READY and 'e1' in error.message
    assert session.active_episode is None
    abort = sink.episodes[-1]
    assert (abort.action, abort.episode, abort.task, abort.frames) == ('abort', 'e1', 'sort', 1)
    _receive(session, _frame(2, T0 + 2_200_000_000), T0 + 2_200_000_000)
    assert session.take_frames == 1                       # no longer counted for e1
    session.close('closed', T0 + 2_300_000_000)
    assert [e.action for e in sink.episodes] == ['start', 'abort']


def test_a_start_stays_open_while_a_writer_hears_it_until_acked_or_out_of_patience() -> None:
    session, sink, replies = _session()
    sink.writers = 1              # publishes the device's acks, but has answered nothing yet
    session.receive(encode(Episode(action='start', episode='e0')), T0)
    session.check_start(T0 + 2_100_000_000)                 # it may not hear episodes yet
    assert [r.code for r in replies] == [codes.NOT_READY]
    replies.clear()
    session.receive(encode(Episode(action='start', episode='e1')), T0 + 3_000_000_000)
    session.episode_acked(EpisodeAck(episode='e1', action='start', status='recording'))
    session.receive(encode(Episode(action='stop', episode='e1')), T0 + 4_000_000_000)
    session.receive(encode(Episode(action='start', episode='e2')), T0 + 5_000_000_000)
    session.check_start(T0 + 7_100_000_000)                 # it answered before: patience
    session.check_start(T0 + 20_000_000_000)
    assert replies == [] and session.active_episode is not None
    session.episode_acked(EpisodeAck(episode='e2', action='start', status='recording'))
    session.check_start(T0 + 40_000_000_000)
    assert replies == [] and session.active_episode is not None
    session.receive(encode(Episode(action='stop', episode='e2')), T0 + 41_000_000_000)
    session.receive(encode(Episode(action='start', episode='e3')), T0 + 42_000_000_000)
    session.check_start(T0 + 71_000_000_000)                # 29 s: still patient
    assert replies == []
    session.check_start(T0 + 72_100_000_000)                # past the 30 s patience
    (error,) = replies
    assert error.code == codes.NOT_READY and 'within 30 s' in error.message
    sink.writers = 0
    session.receive(encode(Episode(action='start', episode='e4')), T0 + 80_000_000_000)
    session.check_start(T0 + 82_100_000_000)                # gone: given up at the timeout
    assert replies[-1].code == codes.NOT_READY and 'none is there now' in replies[-1].message


def test_the_writers_late_acks_of_a_given_up_take_stay_with_the_bridge() -> None:
    session, _, _ = _session()
    session.receive(encode(Episode(action='start', episode='e1')), T0)
    session.check_start(T0 + 2_100_000_000)                 # not_ready: e1 given up
    late = [EpisodeAck(episode='e1', action='start', status='recording'),
            EpisodeAck(episode='e1', action='abort', status='rejected')]
    assert [session.episode_acked(a) for a in late] == [False, False]
    assert session.episode_acked(EpisodeAck(episode='e2', action='start',
                                            status='recording'))
    session.receive(encode(Episode(action='start', episode='e1')), T0 + 3_000_000_000)
    assert session.episode_acked(late[0])                   # the phone started it again


def test_an_acknowledged_start_is_not_given_up() -> None:
    session, _, replies = _session()
    session.receive(encode(Episode(action='start', episode='e1')), T0)
    session.episode_acked(EpisodeAck(episode='other', action='start', status='recording'))
    session.episode_acked(EpisodeAck(episode='e1', action='start', status='recording'))
    session.check_start(T0 + 10_000_000_000)
    assert replies == [] and session.active_episode is not None


def test_a_discarded_start_needs_no_acknowledgement() -> None:
    session, _, replies = _session()
    session.receive(encode(Episode(action='start', episode='e1')), T0)
    session.receive(encode(Episode(action='discard', episode='e1')), T0 + 1_000)
    session.check_start(T0 + 10_000_000_000)
    assert replies == []
