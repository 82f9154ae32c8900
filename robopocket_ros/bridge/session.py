"""One phone's session after its hello: what each message does, with no network code.

:class:`PhoneSession` takes the WebSocket messages of one phone with the time each arrived,
checks them (rates, clock sync, stamp window, frame order, extras names), maps stamps into
server time and poses into ROS world, and hands the result to a :class:`BridgeSink`. What it
answers (pings, errors) goes out through the ``reply`` callable, so the server's transport
and a test drive it alike (docs/phone-protocol.md).
"""

from __future__ import annotations

from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from robopocket_ros.bridge.devices import DeviceState
from robopocket_ros.bridge.poses import tcp_from_arkit_camera7
from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.events import Arm, EpisodeAction, EpisodeEvent
from robopocket_ros.geometry import arkit_to_world
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.protocol import (
    ClockError,
    ClockEstimator,
    ClockSample,
    Episode,
    EpisodeAck,
    Error,
    Frame,
    FrameOrder,
    Intervene,
    Ping,
    Pong,
    Pose7,
    ProtocolError,
    RobotBase,
    ServerMessage,
    TokenBucket,
    parse_client,
    pose_matrix,
    unpack,
)
from robopocket_ros.protocol import errors as codes
from robopocket_ros.protocol.errors import clip

MAX_PAST_S = 60.0
"""A frame stamp that maps further than this into the past is refused (stale_frame)."""
MAX_FUTURE_S = 0.5
"""A frame stamp that maps further than this (plus the clock estimate's error bound) into
the future is refused (stale_frame): a
frame is captured before it is sent, so only clock-estimate error (milliseconds on a lab
network) puts it ahead; an accepted future stamp would make every honest frame until then
``stale_frame`` (stamps never go back), so the window is kept short."""
GIVEN_UP_KEPT = 8
"""Given-up takes a session remembers, to keep the writer's late acks of them away."""
MAX_BEFORE_TAKE_S = 1.0
"""While a take is open, a frame stamped further than this before its start is refused
(stale_frame): it cannot belong to the take (a phone whose frames lag its events by 55 s
once made a 10 s take span 62 s)."""
MAX_EXTRAS_NAMES = 32
"""Distinct extras names one device may publish, all its sessions together (each one is a
topic; the names are forgotten with the device's topics, see ``idle_device_s``)."""
STARTS_PER_S = (1.0, 5.0)
"""Episode starts one session may send: rate per second, burst (more: rate_limited)."""
ERROR_REPLIES_PER_S = 20.0
"""Error replies per second and session; the errors beyond are dropped silently."""
MAX_PENDING_PINGS = 256
"""Pings remembered for their pongs; a pong to an older one is refused."""
INTERNAL_ERROR = ('the bridge failed on this message (a bug: it is logged); '
                  'the message was dropped')


@dataclass(frozen=True)
class SessionInfo:
    """One phone's session, as its hello described it."""

    device: str
    session: str
    camera: CameraModel
    tcp_in_camera: Pose7           # TCP in the ARKit camera frame
    rig: str
    arm: Arm
    user: str
    connected_ns: int
    want_samples: bool = False
    """The hello asked for every sampled plan of a foresight."""


@dataclass(frozen=True)
class WorldFrame:
    """A checked frame in server time and ROS world, ready to publish."""

    seq: int
    stamp_ns: int                  # capture time, server clock
    received_ns: int               # when the bridge received it, server clock
    tcp_pose: Pose7                # <device>/tcp in world
    camera_pose: Pose7             # ARKit camera pose in ARKit world (as sent)
    tracking: str
    features: int
    gripper_width: float
    image: bytes | None
    extras: dict[str, tuple[float, ...]]


@dataclass(frozen=True)
class HeldFrame:
    """A checked frame that names extras with no topic yet: the server has the sink create
    them (:meth:`BridgeSink.add_extras`, off its loop), then :meth:`PhoneSession.publish`."""

    names: frozenset[str]
    frame: WorldFrame


class BridgeSink(Protocol):
    """Where the bridge's checked input goes.

    ``session_started``, ``add_extras`` and ``device_idle`` create or destroy ROS entities
    and are called in the server's worker thread, one at a time and in the order the loop
    asked for them; the rest are called in the server's loop thread and must not block.
    """

    def session_started(self, info: SessionInfo) -> None:
        """A phone passed its hello (create its publishers, latch its CameraInfo)."""

    def add_extras(self, info: SessionInfo, names: frozenset[str]) -> None:
        """Create the topics of extras names the device has not used yet."""

    def device_idle(self, device: str) -> None:
        """The device had no session for ``idle_device_s``: destroy its entities."""

    def frame(self, info: SessionInfo, frame: WorldFrame) -> None:
        """One frame of a session."""

    def episode(self, info: SessionInfo, event: EpisodeEvent) -> None:
        """An episode transition (also ``abort`` when a phone drops mid-episode)."""

    def episode_writers(self, info: SessionInfo) -> int:
        """How many dataset writers acknowledge the device's episodes now (publishers of its
        ``episode_ack``, matched in the graph)."""

    def intervene(self, info: SessionInfo, stamp_ns: int) -> None:
        """The physical button, at a server-time stamp."""

    def robot_base(self, info: SessionInfo, pose_world: FloatArray, stamp_ns: int) -> None:
        """The virtual robot's base pose in world."""

    def session_ended(self, info: SessionInfo, reason: str) -> None:
        """The session is gone."""


@dataclass
class SessionStats:
    """What a session's phone sent: every message received is accepted or refused (a
    protocol error); a bug in the bridge counts as neither."""

    received: int = 0
    accepted: int = 0
    refused: int = 0
    frames: int = 0
    """Frames published (accepted frames, once their extras topics exist)."""
    images: int = 0
    """Published frames that carried a JPEG."""
    tracking: str | None = None
    """The tracking state of the last published frame."""
    clock_offset_ns: float | None = None
    """The phone's clock minus the server's (None before the first pong)."""
    clock_bound_ns: float | None = None
    """The true offset lies within ``clock_offset_ns`` ± this."""


@dataclass(frozen=True)
class SessionView:
    """One live session as the server shows it: who, what it sent, what it records."""

    info: SessionInfo
    stats: SessionStats
    recording: str | None
    """The episode being recorded (its phone id), if any."""


class PhoneSession:
    """The per-message rules of one phone's session (after the hello, before the close).

    ``reply`` queues a message for the phone; ``model_version`` says which model is in
    service when an episode event is made; ``partner`` finds the live session of the other
    arm of this phone's rig (None: no rig, or not connected), which takes part in every
    take either phone starts, stops or discards (docs/rigs.md). Not thread-safe: the
    server's loop owns it (and its partner).
    """

    def __init__(self, info: SessionInfo, sink: BridgeSink,
                 reply: Callable[[ServerMessage], None], *, max_frames_per_s: float,
                 max_messages_per_s: float, start_ack_timeout_s: float = 2.0,
                 start_ack_patience_s: float = 30.0,
                 model_version: Callable[[], str | None] = lambda: None,
                 device: DeviceState | None = None,
                 partner: Callable[[], PhoneSession | None] = lambda: None) -> None:
        self.info = info
        self.stats = SessionStats()
        self._sink = sink
        self._reply = reply
        self._model_version = model_version
        self._partner = partner
        self._frames = TokenBucket(max_frames_per_s, max(1.0, max_frames_per_s))
        self._messages = TokenBucket(max_messages_per_s, max(1.0, max_messages_per_s))
        self._error_replies = TokenBucket(ERROR_REPLIES_PER_S, ERROR_REPLIES_PER_S)
        self._starts = TokenBucket(*STARTS_PER_S)
        self._ack_timeout_ns = round(start_ack_timeout_s * 1e9)
        self._ack_patience_ns = round(max(start_ack_patience_s, start_ack_timeout_s) * 1e9)
        self._take_start_ns = 0
        """The open take's start, server time."""
        self._writer_heard = False
        """A writer answered this session before: it hears the device's episodes (a writer
        that only publishes the device's acks may not subscribe to its episodes yet)."""
        self._given_up: deque[str] = deque(maxlen=GIVEN_UP_KEPT)
        """The last takes whose start was given up (``not_ready``): their acks stay here."""
        self._unacked: tuple[str, int, int] | None = None
        """The last start published and not yet acknowledged: (episode, next check, the
        time it is given up even while a writer is there)."""
        self.clock = ClockEstimator()
        self._order = FrameOrder()
        self._pings: OrderedDict[int, int] = OrderedDict()
        self._next_ping = 1
        self.last_pong_ns = info.connected_ns
        """When the phone last answered a ping (the connect time before the first pong)."""
        self.active_episode: Episode | None = None
        self.take_frames = 0
        """Frames published since the active episode started (carried in its stop)."""
        self.device = device or DeviceState(info.device, live=True)
        """What the bridge keeps of this device across sessions (its extras names)."""

    # ---- to the phone --------------------------------------------------------------------

    def ping(self, now_ns: int) -> None:
        """Send the next clock ping, stamped ``now_ns``."""
        ping_id = self._next_ping
        self._next_ping += 1
        self._pings[ping_id] = now_ns
        while len(self._pings) > MAX_PENDING_PINGS:
            self._pings.popitem(last=False)
        self._reply(Ping(id=ping_id, server_ns=now_ns))

    def reply_error(self, code: str, message: str, seq: int | None, now_ns: int) -> None:
        """Answer with an ``error`` (at most ERROR_REPLIES_PER_S; the rest are dropped)."""
        if self._error_replies.take(now_ns):
            self._reply(Error(code=code, message=message, seq=seq))

    # ---- from the phone ------------------------------------------------------------------

    def receive(self, data: bytes | str, rx_ns: int) -> HeldFrame | None:
        """Apply one WebSocket message received at ``rx_ns``.

        A message that breaks the protocol is dropped and answered with an ``error``; the
        session lives on. Any other exception is a bug and propagates. A frame with new
        extras names comes back held: publish it once their topics exist.
        """
        self.stats.received += 1
        try:
            held = self._apply(data, rx_ns)
        except ProtocolError as exc:
            self.stats.refused += 1
            self.reply_error(exc.code, exc.message, exc.seq, rx_ns)
            return None
        self.stats.accepted += 1
        return held

    def publish(self, held: HeldFrame) -> None:
        """Hand a held frame to the sink (the topics of its new extras names exist now)."""
        self.device.extras |= held.names
        self._publish(held.frame)

    def episode_acked(self, ack: EpisodeAck) -> bool:
        """The dataset writer answered an episode action; whether the phone is to get it
        (not for a take the bridge gave up on: the phone was told ``not_ready``, and the
        writer's late answer to its abort would only confuse it)."""
        if ack.episode in self._given_up:
            return False
        self._writer_heard = True
        if (ack.action == 'start' and self._unacked is not None
                and self._unacked[0] == ack.episode):
            self._unacked = None
        return True

    def check_start(self, now_ns: int) -> None:
        """Give up on a start that no dataset writer acknowledged: after the timeout unless a
        writer that answered this session before is still there for the device (publishes
        its acks), after the patience when one is (alive and merely slow: the take stays
        open until then).
        Giving up tells the phone (``not_ready``), ends the episode here and publishes its
        abort (a writer that started it late drops it)."""
        if self._unacked is None or now_ns < self._unacked[1]:
            return
        episode, _, give_up_ns = self._unacked
        writers = self._sink.episode_writers(self.info) if self._writer_heard else 0
        if writers and now_ns < give_up_ns:
            self._unacked = (episode, min(now_ns + self._ack_timeout_ns, give_up_ns),
                             give_up_ns)
            return
        self._unacked = None
        self._given_up.append(episode)
        why = (f'the dataset writer did not acknowledge the start of episode {episode} within '
               f'{self._ack_patience_ns / 1e9:g} s' if writers else
               f'no dataset writer acknowledged the start of episode {episode} within '
               f'{self._ack_timeout_ns / 1e9:g} s (none has answered this session yet, or '
               'none is there now)')
        active = self.active_episode
        if active is not None and active.episode == episode:
            self.active_episode = None
            self._sink.episode(self.info, self._event(
                active, 'abort', now_ns, reason='no dataset writer acknowledged the start',
                frames=self.take_frames))
        self._reply(Error(code=codes.NOT_READY, message=clip(
            f'{why}: nothing is recorded; start it again')))

    def close(self, reason: str, now_ns: int) -> None:
        """The phone is gone: abort its open episode (if any), then end the session."""
        active = self.active_episode
        if active is not None:
            self.active_episode = None
            self._sink.episode(self.info, self._event(active, 'abort', now_ns,
                                                      reason='disconnected',
                                                      frames=self.take_frames))
        self._sink.session_ended(self.info, reason)

    def _event(self, episode: Episode, action: EpisodeAction, stamp_ns: int, *,
               reason: str = '', frames: int | None = None) -> EpisodeEvent:
        """The event of ``action`` on ``episode``. A rig arm's event names its partner; the
        start of a take makes the partner take part in it, any other action ends it for the
        partner too, whose frames of it the event carries."""
        info = self.info
        partner = self._partner()
        partner_frames = None
        if partner is not None and action == 'start':
            partner.active_episode, partner.take_frames = episode, 0
            partner._take_start_ns = stamp_ns
        elif (partner is not None and partner.active_episode is not None
              and partner.active_episode.episode == episode.episode):
            partner.active_episode, partner_frames = None, partner.take_frames
        return EpisodeEvent(
            action=action, episode=episode.episode, device=info.device, stamp_ns=stamp_ns,
            kind=episode.kind, task=episode.task, scene=episode.scene, user=info.user,
            rig=info.rig, arm=info.arm, model_version=self._model_version(), reason=reason,
            frames=frames, outcome=episode.outcome, tags=episode.tags,
            partner='' if partner is None else partner.info.device,
            partner_frames=partner_frames)

    def _apply(self, data: bytes | str, rx_ns: int) -> HeldFrame | None:
        if isinstance(data, str):
            raise ProtocolError(codes.MALFORMED, 'text frames are not part of protocol v1: '
                                'send one binary frame holding msgpack')
        self._messages.check(rx_ns, 'messages')
        message = parse_client(unpack(data))
        if isinstance(message, Frame):
            return self._frame(message, rx_ns)
        if isinstance(message, Pong):
            self._pong(message, rx_ns)
        elif isinstance(message, Episode):
            self._episode(message, rx_ns)
        elif isinstance(message, Intervene):
            self._sink.intervene(self.info, self._map_event(message.stamp_ns, rx_ns))
        elif isinstance(message, RobotBase):
            stamp = (rx_ns if message.stamp_ns is None
                     else self._map_event(message.stamp_ns, rx_ns))
            self._sink.robot_base(self.info, arkit_to_world(pose_matrix(message.pose)), stamp)
        else:
            raise ProtocolError(codes.MALFORMED, 'hello was already received in this session')
        return None

    def _frame(self, frame: Frame, rx_ns: int) -> HeldFrame | None:
        self._frames.check(rx_ns, 'frames', frame.seq)
        if self.clock.estimate is None:
            raise ProtocolError(codes.NOT_SYNCED, 'frame before the first pong: answer the '
                                'server pings before streaming', frame.seq)
        stamp = self.clock.to_server_ns(frame.stamp_ns)
        _check_fresh(stamp, rx_ns, frame.seq, self.clock.estimate.bound_ns)
        if (self.active_episode is not None
                and stamp < self._take_start_ns - round(MAX_BEFORE_TAKE_S * 1e9)):
            raise ProtocolError(codes.STALE_FRAME, f'frame stamped '
                                f'{(self._take_start_ns - stamp) / 1e9:.3f} s before its take '
                                f'started (at most {MAX_BEFORE_TAKE_S:g} s)', frame.seq)
        known = self.device.extras
        new_names = frozenset(frame.extras).difference(known)
        if new_names and len(known) + len(new_names) > MAX_EXTRAS_NAMES:
            raise ProtocolError(codes.MALFORMED, f'a device may use at most {MAX_EXTRAS_NAMES} '
                                f'extras names ({len(known)} used so far)', frame.seq)
        self._order.check(frame)
        world = WorldFrame(
            seq=frame.seq, stamp_ns=stamp, received_ns=rx_ns,
            tcp_pose=tcp_from_arkit_camera7(frame.camera_pose, self.info.tcp_in_camera),
            camera_pose=frame.camera_pose, tracking=frame.tracking, features=frame.features,
            gripper_width=frame.gripper_width, image=frame.image, extras=dict(frame.extras))
        if new_names:
            return HeldFrame(new_names, world)
        self._publish(world)
        return None

    def _publish(self, frame: WorldFrame) -> None:
        self._sink.frame(self.info, frame)
        self.stats.frames += 1
        self.stats.images += frame.image is not None
        self.stats.tracking = frame.tracking
        if self.active_episode is not None:
            self.take_frames += 1

    def _map_event(self, stamp_ns: int, rx_ns: int) -> int:
        """An event's phone stamp in server time (the receive time before the first pong)."""
        if self.clock.estimate is None:
            return rx_ns
        stamp = self.clock.to_server_ns(stamp_ns)
        _check_fresh(stamp, rx_ns, None, self.clock.estimate.bound_ns)
        return stamp

    def _pong(self, pong: Pong, rx_ns: int) -> None:
        sent = self._pings.pop(pong.id, None)
        if sent is None or sent != pong.server_ns:
            raise ProtocolError(codes.MALFORMED, f'pong {pong.id} answers no ping of this '
                                'session (id and server_ns must be echoed)')
        try:
            self.clock.add(ClockSample(sent, pong.client_rx_ns, pong.client_tx_ns, rx_ns))
        except ClockError as exc:
            raise ProtocolError(codes.MALFORMED, f'pong {pong.id}: {exc.message}') from exc
        self.last_pong_ns = rx_ns
        estimate = self.clock.estimate
        if estimate is not None:
            self.stats.clock_offset_ns = estimate.offset_at(rx_ns)
            self.stats.clock_bound_ns = estimate.bound_ns

    def _episode(self, episode: Episode, rx_ns: int) -> None:
        stamp = (rx_ns if episode.stamp_ns is None
                 else self._map_event(episode.stamp_ns, rx_ns))
        frames = None
        if episode.action == 'start':
            if not self._starts.take(rx_ns):
                raise ProtocolError(codes.RATE_LIMITED, f'more than {STARTS_PER_S[0]:g} '
                                    f'episode start per second: {episode.episode} dropped')
            self.active_episode, self.take_frames = episode, 0
            self._take_start_ns = stamp
            if episode.episode in self._given_up:     # started again: its acks count again
                self._given_up.remove(episode.episode)
            self._unacked = (episode.episode, rx_ns + self._ack_timeout_ns,
                             rx_ns + self._ack_patience_ns)
        elif (self.active_episode is not None
              and self.active_episode.episode == episode.episode):
            self.active_episode, frames = None, self.take_frames
        if (episode.action == 'discard' and self._unacked is not None
                and self._unacked[0] == episode.episode):
            self._unacked = None        # nothing of it is wanted: no not_ready for it
        self._sink.episode(self.info, self._event(episode, episode.action, stamp,
                                                  frames=frames))


def _check_fresh(stamp: int, rx_ns: int, seq: int | None, bound_ns: float = 0.0) -> None:
    """Refuse a stamp outside −MAX_PAST_S … +MAX_FUTURE_S (widened by the clock estimate's
    error bound ``bound_ns``) of the receive time."""
    ahead_s = MAX_FUTURE_S + bound_ns / 1e9
    if stamp < rx_ns - MAX_PAST_S * 1e9 or stamp > rx_ns + ahead_s * 1e9:
        raise ProtocolError(codes.STALE_FRAME, f'stamp maps to {(stamp - rx_ns) / 1e9:+.3f} '
                            f's from now; allowed -{MAX_PAST_S:g} s … +{ahead_s:.3g} s', seq)
